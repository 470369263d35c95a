"""a2s-behavior end to end on motion files: train, eval (a table), sample (world frame), and the
errors a user sees for bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from support import DATA, need

from a2s_behavior.adapters.synthetic import simulate_world
from a2s_behavior.cli import main
from a2s_behavior.data import save_motion

TINY = ["--set", "data.past=4", "--set", "data.future=12", "--set", "data.crop_cells=[8,8,4]",
        "--set", "model.code_dim=8", "--set", "model.goal_hidden=32", "--set", "model.unet_base=8",
        "--set", "diffusion.steps=10", "--set", "train.steps=3", "--set", "train.batch=4",
        "--set", "eval.trials=2", "--set", "eval.k=2", "--set", "eval.max_windows=3"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("motions")
    ms = simulate_world(2, 40, seed=2, days=1)
    return [str(save_motion(m, d / f"{m.name}.npz")) for m in ms]


def run(argv):
    with pytest.raises(SystemExit) as e:
        main(argv)
    return e.value.code


def data_args(files):
    return ["--set", "data.dataset=motion", "--set", f"data.train_files=[{files[0]}]",
            "--set", f"data.test_files=[{files[1]}]"]


def test_train_sample_eval(tmp_path, files):
    assert run(["train", "--out", str(tmp_path / "m"), *data_args(files), *TINY]) == 0
    assert ((tmp_path / "m" / "checkpoint.pt").exists()
            and "dataset: motion" in (tmp_path / "m" / "config.yaml").read_text())
    out = tmp_path / "s.npz"
    assert run(["sample", "--checkpoint", str(tmp_path / "m"), "--motion", files[1], "--frame", "30",
                "--k", "3", "--goal", "2.0", "2.5", "0.2", "--out", str(out)]) == 0
    s = np.load(out)
    assert s["path"].shape == (3, 12, 3) and s["body"].shape == (3, 12, 225)
    assert np.allclose(s["goal"], [2.0, 2.5, 0.2], atol=1e-5)  # the fixed goal, back in the world frame
    assert run(["eval", "--out", str(tmp_path / "e"), "--methods", "ours,location_prior", *data_args(files),
                *TINY]) == 0
    res = json.loads((tmp_path / "e" / "eval.json").read_text())["methods"]
    assert set(res) == {"ours", "location_prior"} and res["ours"]["free"]["trials"] == 2
    # another row of the same config joins them; a row of another config replaces them all
    assert run(["eval", "--out", str(tmp_path / "e"), "--methods", "location_prior", *data_args(files), *TINY]) == 0
    assert set(json.loads((tmp_path / "e" / "eval.json").read_text())["methods"]) == {"ours", "location_prior"}
    assert run(["eval", "--out", str(tmp_path / "e"), "--methods", "location_prior", *data_args(files), *TINY,
                "--set", "eval.trials=1"]) == 0
    res = json.loads((tmp_path / "e" / "eval.json").read_text())["methods"]
    assert set(res) == {"location_prior"} and res["location_prior"]["free"]["trials"] == 1


def test_bad_input_is_one_clear_error(tmp_path, files, capsys):
    assert run(["train", "--out", str(tmp_path), "--set", "model.colour=red"]) == 2
    assert "unknown key 'model.colour'" in capsys.readouterr().err
    assert run(["train", "--out", str(tmp_path), *data_args(files), *TINY, "--set", "data.fps=5"]) == 2
    err = capsys.readouterr().err
    assert files[0] in err.replace("\n", "") and "does not match the config's 5 Hz" in err
    assert run(["sample", "--checkpoint", str(tmp_path / "none"), "--motion", files[0], "--frame", "3",
                "--out", str(tmp_path / "x.npz")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert run(["train", "--out", str(tmp_path), *data_args(files)]) == 2  # 40 frames, windows of 64
    assert "shorter than one window" in capsys.readouterr().err
    assert run(["eval", "--out", str(tmp_path / "e"), "--set", "data.dataset=motion",
                "--set", f"data.train_files=[{files[0]}]", *TINY]) == 2
    assert "data.test_files is empty" in capsys.readouterr().err.replace("\n", "")
    assert not (tmp_path / "e" / "ours").exists()  # stopped before training
    sample = ["--motion", files[1], "--frame", "30", "--k", "2", "--out", str(tmp_path / "x.npz")]
    for method, message in (("location_prior", "a location prior has no config"),
                            ("one_stage", "cannot be given a goal or a path")):
        assert run(["train", "--out", str(tmp_path / method), "--method", method, *data_args(files), *TINY]) == 0
        capsys.readouterr()
        assert run(["sample", "--checkpoint", str(tmp_path / method), *sample, "--goal", "1", "1", "0"]) == 2
        assert message in capsys.readouterr().err.replace("\n", "")


def test_shipped_configs_are_valid_and_behavior_yaml_is_the_defaults():
    from pathlib import Path

    from a2s_behavior.config import BehaviorConfig
    from a2s_slam.config import load_config

    configs = Path(__file__).resolve().parents[2] / "configs"
    assert load_config(BehaviorConfig, configs / "behavior.yaml") == BehaviorConfig()
    written = yaml.safe_load((configs / "behavior.yaml").read_text())
    for section, model in BehaviorConfig.model_fields.items():  # every key is written, none left to defaults
        assert sorted(written[section]) == sorted(model.annotation.model_fields), section
    for name in ("behavior-eth-ucy.yaml", "behavior-dog.yaml", "behavior-demo.yaml"):
        load_config(BehaviorConfig, configs / name)  # unknown keys or bad values would raise


ETH_TINY = ["--set", "model.code_dim=8", "--set", "model.goal_hidden=32", "--set", "model.unet_base=8",
            "--set", "diffusion.steps=10", "--set", "train.steps=3", "--set", "train.batch=4"]


def test_predict_writes_every_standard_window_and_samples_as_told(tmp_path, capsys):
    """ETH/UCY hotel (1,197 test windows); a given checkpoint samples with the config's
    sampling keys (the goal pool here, of a goal denoiser), not with those it was trained beside."""
    root = need(DATA / "eth-ucy")
    # without the history maps (the config's), whose building for every file would be most of this test's time;
    # tests/behavior/test_adapters.py tests them
    common = ["--set", "data.scene=hotel", "--set", f"data.root={root}", "--set", "data.history=false",
              "--set", "train.clutter=0", *ETH_TINY]
    assert run(["train", "--out", str(tmp_path / "m"), "--config", "configs/behavior-eth-ucy.yaml", *common,
                "--set", "diffusion.goal_pool=0", "--set", "model.goal_stage=diffusion",
                "--set", "model.path_stage=diffusion"]) == 0  # pools need a goal denoiser
    outs = {}
    for pool in (0, 12):
        f = tmp_path / f"p{pool}.npz"
        assert run(["predict", "--scene", "hotel", "--k", "3", "--checkpoint", str(tmp_path / "m"), "--out", str(f),
                    *common, "--set", f"diffusion.goal_pool={pool}"]) == 0
        outs[pool] = np.load(f)
    z = outs[0]
    n = len(z["frame_id"])
    assert n == 1197 and z["past"].shape == (n, 8, 2) and z["future"].shape == (n, 12, 2)
    assert z["samples"].shape == (n, 3, 12, 2) and np.isfinite(z["samples"]).all()
    assert len(set(zip(z["source_file"], z["agent_id"], z["frame_id"]))) == n  # one row per window
    # the printed best-of-K ADE is the one the file gives
    ade = np.linalg.norm(z["samples"] - z["future"][:, None], axis=-1).mean(-1).min(1).mean()
    assert f"ADE {ade:.3f}" in capsys.readouterr().out
    assert not np.allclose(outs[12]["samples"], z["samples"])  # the pool was used
    # the config as shipped: 20 path hypotheses; K of them, never more
    assert run(["train", "--out", str(tmp_path / "h"), "--config", "configs/behavior-eth-ucy.yaml", *common]) == 0
    f = tmp_path / "h.npz"
    assert run(["predict", "--scene", "hotel", "--k", "3", "--checkpoint", str(tmp_path / "h"), "--out", str(f),
                *common]) == 0
    assert np.load(f)["samples"].shape == (n, 3, 12, 2)
    capsys.readouterr()
    assert run(["predict", "--scene", "hotel", "--k", "21", "--checkpoint", str(tmp_path / "h"),
                "--out", str(tmp_path / "h21.npz"), *common]) == 2
    assert "goal_hypotheses = 20" in capsys.readouterr().err.replace("\n", "")
    # a model that held out hotel is not scored on eth, whose windows it trained on
    assert run(["predict", "--scene", "eth", "--checkpoint", str(tmp_path / "m"), "--out", str(tmp_path / "e.npz"),
                *common]) == 2
    assert "trained with 'hotel' held out" in capsys.readouterr().err.replace("\n", "")
