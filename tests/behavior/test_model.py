"""The behaviour model end to end on a handful of synthetic windows: it overfits them, a fixed goal
steers the path, guidance 0 is the unconditional model, checkpoints resume and load without data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from a2s_behavior import datasets
from a2s_behavior.adapters import eth_ucy
from a2s_behavior.adapters.synthetic import simulate_world
from a2s_behavior.baselines import LocationPrior
from a2s_behavior.config import BehaviorConfig, variant
from a2s_behavior.encode import make_windows
from a2s_behavior.evaluate import evaluate
from a2s_behavior.model import _best_of, _best_path
from a2s_behavior.nets import MLP, GoalDenoiser
from a2s_behavior.train import (
    Batches,
    _trained_as,
    augment,
    clutter,
    data_digest,
    load,
    optimizer,
    train,
    training_hash,
)
from a2s_slam.errors import A2SError

TINY = {"data": {"past": 4, "future": 12, "crop_cells": [16, 16, 4], "crop_voxel": 0.2},
        "model": {"code_dim": 16, "goal_hidden": 64, "unet_base": 16},
        "diffusion": {"steps": 20, "cond_drop": 0.0},
        "train": {"steps": 400, "batch": 8, "lr": 3e-3, "checkpoint_every": 200}}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    torch.set_num_threads(2)
    cfg = BehaviorConfig.model_validate(TINY)
    motions = simulate_world(2, 80, seed=5, days=1)
    w = make_windows(motions, cfg.data.spec())
    w = w.take(np.linspace(0, len(w) - 1, 4).round().astype(int))  # four windows, far apart
    out = tmp_path_factory.mktemp("tiny")
    model = train(cfg, w, out)
    return cfg, w, model, out


def test_overfits_a_handful_of_windows(setup):
    cfg, w, model, _ = setup
    b = Batches(w, cfg.data.spec(), True)
    r = evaluate(model, w, b, k=4, trials=1)
    spread = np.linalg.norm(w.goal - w.goal.mean(0), axis=1).mean()  # what a constant prediction would miss
    assert spread > 0.3
    assert r["goal"]["mean"] < 0.25 * spread and r["path"]["mean"] < 0.25 * spread
    mean_body = evaluate(LocationPrior.fit(w), w, b, k=4, trials=1)["body"]["mean"]  # the training mean body
    assert r["body"]["mean"] < 0.6 * mean_body


def test_subset_errors_are_of_the_same_samples(setup):
    cfg, w, _, _ = setup
    a = np.array([True, False, True, False])
    r = evaluate(LocationPrior.fit(w), w, Batches(w, cfg.data.spec(), True), k=3, trials=1,
                 subsets={"a": a, "b": ~a, "all": np.ones(4, bool)})
    assert r["subset_windows"] == {"a": 2, "b": 2, "all": 4}
    for m in ("path", "final"):
        assert r[f"all/{m}"]["mean"] == pytest.approx(r[m]["mean"])
        assert (r[f"a/{m}"]["mean"] + r[f"b/{m}"]["mean"]) / 2 == pytest.approx(r[m]["mean"])
        assert r[f"a/{m}"]["mean"] != pytest.approx(r[f"b/{m}"]["mean"])


def test_fixed_goal_steers_the_path(setup):
    cfg, w, model, _ = setup
    b = Batches(w, cfg.data.spec(), True)(np.arange(4))
    goal = b["goal"][[1, 2, 3, 0]]  # each window gets another window's goal
    s = model.sample(b, 4, torch.Generator().manual_seed(0), goal=goal)
    end = s["path"][:, :, -1, :3]
    assert torch.allclose(s["goal"], goal[:, None].expand(-1, 4, -1))
    to_given = (end - goal[:, None]).norm(dim=-1).mean()
    to_own = (end - b["goal"][:, None]).norm(dim=-1).mean()
    assert to_given < 0.5 * to_own


def test_guidance_zero_is_the_unconditional_model(setup):
    cfg, w, model, _ = setup
    b = Batches(w, cfg.data.spec(), True)(np.arange(4))
    g0 = model.sample(b, 2, torch.Generator().manual_seed(1), guidance=0.0)
    b_other = dict(b, past=b["past"].flip(0), observer=b["observer"].flip(0), scene=b["scene"].flip(0))
    g0_other = model.sample(b_other, 2, torch.Generator().manual_seed(1), guidance=0.0)
    assert torch.allclose(g0["goal"], g0_other["goal"])  # the condition is ignored entirely
    g1 = model.sample(b, 2, torch.Generator().manual_seed(1), guidance=1.0)
    assert not torch.allclose(g0["goal"], g1["goal"])


def test_checkpoint_loads_without_data_and_is_reused(setup, tmp_path):
    cfg, w, model, out = setup
    again = load(out)
    b = Batches(w, cfg.data.spec(), True)(np.arange(2))
    a = model.sample(b, 2, torch.Generator().manual_seed(2))
    c = again.sample(b, 2, torch.Generator().manual_seed(2))
    assert torch.allclose(a["path"], c["path"])
    assert "steps: 400" in (out / "config.yaml").read_text()
    # only how it samples changes: the finished checkpoint is reused, not retrained
    resampled = BehaviorConfig.model_validate({**TINY, "diffusion": {**TINY["diffusion"], "guidance": 2.0}})
    reused = train(resampled, w, out)
    assert all(torch.equal(x, y) for x, y in zip(reused.state_dict().values(), model.state_dict().values()))
    # the hash stored beside it is from an older list of sampling-only keys: its config decides
    ck = torch.load(out / "checkpoint.pt", weights_only=False)
    torch.save({**ck, "config_hash": "0123456789abcdef"}, out / "checkpoint.pt")
    reused = train(resampled, w, out)
    assert all(torch.equal(x, y) for x, y in zip(reused.state_dict().values(), model.state_dict().values()))
    # a training key changes: it starts again rather than mixing two configs
    short = {**TINY, "train": {**TINY["train"], "steps": 3}}
    first = train(BehaviorConfig.model_validate(short), w, tmp_path).state_dict()
    second = train(BehaviorConfig.model_validate({**short, "train": {**short["train"], "lr": 1e-4}}), w, tmp_path)
    assert not all(torch.equal(x, y) for x, y in zip(second.state_dict().values(), first.values()))


def test_checkpoint_of_other_windows_is_not_reused(setup, tmp_path):
    cfg, w, _, _ = setup
    short = BehaviorConfig.model_validate({**TINY, "train": {**TINY["train"], "steps": 3}})
    other = make_windows(simulate_world(2, 80, seed=6, days=1), cfg.data.spec())
    other = other.take(np.linspace(0, len(other) - 1, 4).round().astype(int))  # as many windows, other data
    assert other.past.shape == w.past.shape
    first = {k: v.clone() for k, v in train(short, w, tmp_path).state_dict().items()}
    again = train(short, w, tmp_path).state_dict()  # the same windows: the finished checkpoint is reused
    assert all(torch.equal(x, y) for x, y in zip(again.values(), first.values()))
    fresh = train(short, other, tmp_path / "fresh").state_dict()
    retrained = train(short, other, tmp_path).state_dict()  # other windows in the same folder: trained anew
    assert all(torch.equal(x, y) for x, y in zip(retrained.values(), fresh.values()))
    assert not all(torch.equal(x, y) for x, y in zip(retrained.values(), first.values()))
    from dataclasses import replace
    rescened = replace(w, scenes=[replace(s, occupancy=1 - s.occupancy) for s in w.scenes])  # the same tracks
    assert data_digest(rescened) != data_digest(w) and data_digest(replace(w)) == data_digest(w)


def test_checkpoint_of_an_older_adapter_is_not_reused(setup, monkeypatch):
    cfg, _, _, out = setup
    ck = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ck["data_version"] == 1 and _trained_as(ck) == training_hash(cfg)
    monkeypatch.setitem(datasets.DATA_VERSION, cfg.data.dataset, 2)  # the adapter's output changed since
    assert _trained_as(ck) is None
    with pytest.raises(A2SError, match="older adapter"):  # nor is it sampled from
        load(out)


def test_goal_pool_gives_k_distinct_goals_that_the_paths_follow(setup):
    cfg, w, model, _ = setup
    b = Batches(w, cfg.data.spec(), True)(np.arange(4))
    plain = model.sample(b, 3, torch.Generator().manual_seed(4))
    try:
        model.cfg.diffusion.goal_pool = 3  # a pool no larger than K: the goals as sampled
        assert torch.equal(model.sample(b, 3, torch.Generator().manual_seed(4))["goal"], plain["goal"])
        model.cfg.diffusion.goal_pool = 40
        pooled = model.sample(b, 3, torch.Generator().manual_seed(4))
    finally:
        model.cfg.diffusion.goal_pool = 0
    g = pooled["goal"]
    assert g.shape == (4, 3, 3) and torch.isfinite(g).all()
    assert torch.cdist(g, g)[:, [0, 0, 1], [1, 2, 2]].min() > 1e-4  # three centres per window, not copies
    end = pooled["path"][:, :, -1, :3]
    assert (end - g).norm(dim=-1).mean() < 0.5 * (end - g.flip(1)).norm(dim=-1).mean() + 0.05
    pooled_cfg = BehaviorConfig.model_validate({**TINY, "diffusion": {**TINY["diffusion"], "goal_pool": 40}})
    assert training_hash(pooled_cfg) == training_hash(cfg)  # the trained model is reused


def test_location_prior_goal_pool_gives_distinct_visited_places(setup):
    _cfg, w, _, _ = setup
    plain, pooled = LocationPrior.fit(w), LocationPrior.fit(w, goal_pool=50)
    idx = np.arange(4)
    distinct = lambda g: torch.cdist(g, g)[:, [0, 0, 1], [1, 2, 2]].min(1).values > 1e-6
    draws = [plain.sample(w, idx, 3, w.path.shape[1], torch.Generator().manual_seed(s))["goal"] for s in range(5)]
    assert not all(distinct(g).all() for g in draws)  # 3 draws of 4 visited places repeat one
    for s in range(5):
        g = pooled.sample(w, idx, 3, w.path.shape[1], torch.Generator().manual_seed(s))["goal"]
        assert distinct(g).all()  # three centres, never one place twice
    given = plain.sample(w, idx, 3, w.path.shape[1], torch.Generator().manual_seed(0), path=w.path[idx])
    assert torch.allclose(given["goal"], torch.as_tensor(w.goal[idx])[:, None].expand(-1, 3, -1))  # the path's end


def test_relaxed_winner_takes_all_covers_both_modes():
    """Goals at y = +1 or -1 whatever the input: two hypotheses trained by the best-of loss go one to
    each mode, where a regression to the mean would sit at 0 between them."""
    torch.manual_seed(0)
    head = MLP(4, 2 * 3, hidden=32)
    opt = torch.optim.Adam(head.parameters(), 1e-2)
    for _ in range(300):
        x = torch.randn(64, 4)
        goal = torch.zeros(64, 3)
        goal[:, 1] = torch.where(torch.rand(64) < 0.5, 1.0, -1.0)
        loss = _best_of(head(x).view(64, 2, 3), goal)
        opt.zero_grad()
        loss.backward()
        opt.step()
    h = head(torch.randn(256, 4)).view(256, 2, 3).detach()
    y = h[..., 1].sort(1).values
    assert (y[:, 0] + 1).abs().mean() < 0.15 and (y[:, 1] - 1).abs().mean() < 0.15
    assert h[..., [0, 2]].abs().mean() < 0.15


def test_goal_hypotheses_head_covers_both_goals_of_a_window_and_the_paths_follow(setup, tmp_path):
    """Each of the four windows twice, the second time with its future moved 1.5 m to the agent's left:
    one past, two goals. The head's hypotheses cover both (a single regression would sit between them)."""
    _cfg, w, _, _ = setup
    two = w.take(np.r_[0:4, 0:4])  # a copy: its paths can be changed
    two.path[4:, :, 1] += 1.5  # ego frame: y is the agent's left
    c = BehaviorConfig.model_validate({**TINY, "model": {**TINY["model"], "goal_stage": "hypotheses",
                                                         "goal_hypotheses": 4}})
    model = train(c, two, tmp_path)
    assert not isinstance(model.goal_net, GoalDenoiser)
    b = Batches(two, c.data.spec(), True)(np.arange(4))
    s = model.sample(b, 4, torch.Generator().manual_seed(1))
    again = model.sample(b, 4, torch.Generator().manual_seed(2))
    assert torch.equal(s["goal"], again["goal"])  # the head is deterministic; the paths are sampled
    assert not torch.equal(s["path"], again["path"])
    g = s["goal"]  # (4 windows, 4 hypotheses, 3)
    for truth in (two.goal[:4], two.goal[4:]):
        assert (g - torch.from_numpy(truth)[:, None]).norm(dim=-1).min(1).values.max() < 0.4
    end = s["path"][:, :, -1, :3]
    assert (end - g).norm(dim=-1).mean() < 0.5 * (end - g.flip(1)).norm(dim=-1).mean() + 0.05
    k2 = model.sample(b, 2, torch.Generator().manual_seed(1))["goal"]  # fewer: k-means centres of the four
    assert k2.shape == (4, 2, 3) and (k2[:, 0] - k2[:, 1]).norm(dim=-1).min() > 0.75  # one near each goal
    with pytest.raises(A2SError, match="goal_hypotheses = 4"):
        model.sample(b, 5)
    assert training_hash(c) != training_hash(BehaviorConfig.model_validate(TINY))
    more = c.model_copy(update={"model": c.model.model_copy(update={"goal_hypotheses": 6})})
    assert training_hash(more) != training_hash(c)  # the head's size is trained
    tiny = BehaviorConfig.model_validate(TINY)  # a goal denoiser does not read it: its model is reused
    for unread in ({"goal_hypotheses": 6}, {"path_final_weight": 3.0}, {"path_best_of": "separate"}):
        assert training_hash(tiny.model_copy(update={"model": tiny.model.model_copy(update=unread)})) \
            == training_hash(tiny)


def test_best_path_picks_the_nearest_path_by_position_and_teaches_it_its_heading():
    """Two hypotheses, one on the true path with the wrong heading, one 1 m off with the right heading:
    the first wins (position decides), and the loss's gradient turns its heading, not the other's."""
    F = 6
    truth = torch.zeros(1, F, 5)
    truth[..., 0] = torch.linspace(0.2, 1.2, F)
    truth[..., 3] = 1.0  # facing +x
    near, far = truth.clone(), truth.clone()
    near[..., 3:] = torch.tensor([0.0, 1.0])  # facing +y: 90° off
    far[..., 1] += 1.0
    paths = torch.stack([near, far], 1).requires_grad_()
    loss = _best_path(paths, truth, relax=0.0)
    assert loss.item() == pytest.approx(2 ** 0.5)  # the winner's heading chord; its positions are exact
    loss.backward()
    assert paths.grad[0, 0, :, 3:].abs().sum() > 0 and paths.grad[0, 1].abs().sum() == 0
    # ``final`` weighs the end: one hypothesis 0.2 m off throughout (ADE = FDE = 0.2), one exact but
    # for its end, 0.3 m off (ADE 0.05, FDE 0.3); ADE + FDE prefers the second, ADE + 3 FDE the first
    side, end = truth.clone(), truth.clone()
    side[..., 1] += 0.2
    end[:, -1, 1] += 0.3
    both = torch.stack([side, end], 1)
    assert _best_path(both, truth, relax=0.0).item() == pytest.approx(0.35, abs=1e-5)
    assert _best_path(both, truth, relax=0.0, final=3.0).item() == pytest.approx(0.8, abs=1e-5)
    # separate winners: the least ADE (the second, 0.05) plus the least FDE (the first, 0.2)
    assert _best_path(both, truth, relax=0.0, separate=True).item() == pytest.approx(0.25, abs=1e-5)
    assert _best_path(both, truth, relax=0.0, final=3.0, separate=True).item() == pytest.approx(0.65, abs=1e-5)


def test_path_hypotheses_head_covers_both_paths_of_a_window(setup, tmp_path):
    """One past, two futures (the second moved 1.5 m to the agent's left): with path_stage hypotheses
    the head's paths cover both, whole paths and goals alike; it has no path denoiser, so a path to a
    given goal is refused, and fewer than H paths are hypotheses it predicted (medoids)."""
    _cfg, w, _, _ = setup
    two = w.take(np.r_[0:4, 0:4])
    two.path[4:, :, 1] += 1.5
    with pytest.raises(ValueError, match="needs model.goal_stage hypotheses"):
        BehaviorConfig.model_validate({**TINY, "model": {**TINY["model"], "path_stage": "hypotheses"}})
    c = BehaviorConfig.model_validate({**TINY, "model": {**TINY["model"], "goal_stage": "hypotheses",
                                                         "path_stage": "hypotheses", "goal_hypotheses": 4}})
    model = train(c, two, tmp_path)
    assert model.path_net is None
    b = Batches(two, c.data.spec(), True)(np.arange(4))
    s = model.sample(b, 4, torch.Generator().manual_seed(1))
    assert torch.equal(s["path"][..., -1, :3], s["goal"])  # the goal is where the path ends
    for truth in (two.path[:4], two.path[4:]):
        err = (s["path"][..., :3] - torch.from_numpy(truth[:, None, :, :3])).norm(dim=-1).mean(-1)  # (4, 4) ADE
        assert err.min(1).values.max() < 0.4
    k2 = model.sample(b, 2, torch.Generator().manual_seed(1))["path"]
    assert all(any(torch.equal(k2[i, j], s["path"][i, h]) for h in range(4)) for i in range(4) for j in range(2))
    with pytest.raises(A2SError, match="cannot sample a path to a given goal"):
        model.sample(b, 2, goal=torch.from_numpy(two.goal[:4]))
    given = model.sample(b, 2, path=torch.from_numpy(two.path[:4]))["path"]  # a given path is kept
    assert torch.allclose(given, torch.from_numpy(two.path[:4])[:, None].expand_as(given), atol=1e-5)
    heavier = c.model_copy(update={"model": c.model.model_copy(update={"path_final_weight": 3.0})})
    assert training_hash(heavier) != training_hash(c)  # the path head reads it


@pytest.mark.parametrize("name", ["gaussian", "one_stage", "location_prior", "no_scene", "world_frame"])
def test_every_table_row_trains_and_samples(setup, tmp_path, name):
    _cfg, w, _, _ = setup
    c = variant(BehaviorConfig.model_validate({**TINY, "train": {**TINY["train"], "steps": 5}}), name)
    m = train(c, w, tmp_path)
    spec = c.data.spec(ego=c.model.frame == "ego")
    r = evaluate(m, w, Batches(w, spec, c.model.use_scene), k=2, trials=2)
    assert all(np.isfinite(r[k]["mean"]) for k in ("goal", "path", "orientation", "body"))


@pytest.mark.parametrize("method", ["hierarchical", "gaussian", "one_stage"])
def test_per_stage_codes_are_separate_encoders(setup, tmp_path, method):
    _cfg, w, _, _ = setup
    tiny = {**TINY, "train": {**TINY["train"], "steps": 5}}
    own = train(BehaviorConfig.model_validate({**tiny, "model": {**tiny["model"], "method": method,
                                                                    "shared_codes": False}}), w, tmp_path / "own")
    shared = train(BehaviorConfig.model_validate({**tiny, "model": {**tiny["model"], "method": method}}), w,
                   tmp_path / "shared")
    stages = {"one_stage": ["joint"]}.get(method, ["goal", "path", "body"])
    assert shared.stage_codes is None and own.codes is None and sorted(own.stage_codes) == sorted(stages)
    n = lambda m: sum(p.numel() for p in m.parameters())
    codes = sum(p.numel() for p in shared.codes.parameters())
    assert n(own) == n(shared) + (len(stages) - 1) * codes
    spec = own.cfg.data.spec()
    r = evaluate(load(tmp_path / "own" / "checkpoint.pt"), w, Batches(w, spec, True), k=2, trials=1)
    assert all(np.isfinite(r[k]["mean"]) for k in ("goal", "path", "orientation", "body"))


@pytest.mark.parametrize("steps", [1, 2, 3, 19, 20, 21, 39, 40, 400])
def test_learning_rate_schedule_runs_for_any_step_count(steps):
    """20 steps once crashed inside torch (a one-step warm-up divides by zero); from 40 steps the
    warm-up is 5 %, so the schedules of the benchmarks are unchanged."""
    cfg = BehaviorConfig.model_validate({**TINY, "train": {**TINY["train"], "steps": steps, "lr": 1e-3}})
    opt, sched = optimizer([torch.nn.Parameter(torch.zeros(1))], cfg)
    lrs = []
    for _ in range(steps):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    if steps < 3:
        return  # no warm-up to check: running at all is the test (1 step runs at the final, ~0 rate)
    assert max(lrs) == pytest.approx(1e-3, rel=0.05)
    assert lrs[-1] < 1e-3
    if steps >= 40:
        assert int(np.argmax(lrs)) == round(0.05 * steps) - 1


def test_augmentation_mirrors_and_scales_each_window_in_the_ego_frame(setup, tmp_path):
    _, w, _, _ = setup
    c = BehaviorConfig.model_validate({**TINY, "train": {**TINY["train"], "mirror": True, "speed_scale": 2.0}})
    rng = np.random.default_rng(0)
    b = {"past": torch.randn(64, 4, 5), "path": torch.randn(64, 12, 5), "observer": torch.randn(64, 4, 1, 4),
         "context": torch.rand(64, 9, 16, 16)}
    a = augment(b, c, rng)
    scale = a["path"][:, :, 0] / b["path"][:, :, 0]  # x keeps its sign: the factor itself
    s = scale[:, :1]
    assert torch.allclose(scale, s.expand_as(scale), rtol=1e-5)
    assert s.min() >= 0.5 and s.max() <= 2.0 and s.min() < 0.7 and s.max() > 1.4
    flip = torch.sign(a["path"][:, 0, 1] / b["path"][:, 0, 1] / s[:, 0])
    assert (flip == 1).any() and (flip == -1).any()
    for key in ("past", "path"):
        assert torch.allclose(a[key][..., 1], b[key][..., 1] * s[:, :1] * flip[:, None], atol=1e-5)
        assert torch.allclose(a[key][..., 3], b[key][..., 3])  # cos of the heading unchanged
        assert torch.allclose(a[key][..., 4], b[key][..., 4] * flip[:, None])  # sin mirrored
    assert torch.allclose(a["observer"][..., 1], b["observer"][..., 1] * (s * flip[:, None])[:, :, None], atol=1e-5)
    assert torch.equal(a["observer"][..., 3], b["observer"][..., 3])  # presence flags untouched
    assert torch.equal(a["goal"], a["path"][:, -1, :3])
    # the history maps with the same flip and scale as the window (their geometry: test_adapters.py)
    torch.testing.assert_close(a["context"], eth_ucy.mirror_and_scale_maps(b["context"], flip, s[:, 0]))
    with pytest.raises(A2SError, match="train.mirror"):  # the synthetic world has a scene
        train(c, w, tmp_path)
    world = c.model_copy(update={"model": c.model.model_copy(update={"use_scene": False, "frame": "world"})})
    with pytest.raises(A2SError, match=r"model\.frame=world, a body in the data"):  # flips about the world origin
        train(world, w, tmp_path)


def test_cached_scene_crops_keep_feature_values():
    """Occupancy is cached as uint8; feature channels of any value come back as they were cropped."""
    from dataclasses import replace

    spec = BehaviorConfig.model_validate(TINY).data.spec()
    motions = simulate_world(2, 40, seed=3, days=1)
    rng = np.random.default_rng(0)
    for m in motions:
        occ = m.scene.occupancy
        m.scene = replace(m.scene, features=rng.normal(0, 3, (2, *occ.shape)).astype(np.float32))
    w = make_windows(motions, spec)
    idx = np.arange(min(6, len(w)))
    cached, direct = Batches(w, spec, True), Batches(w, spec, True, cache_limit_bytes=0)
    assert cached.cache is not None and direct.cache is None
    a, b = cached(idx)["scene"], direct(idx)["scene"]
    assert a.shape[1] == 3 and b.abs().max() > 1.5  # features outside [0, 1]
    torch.testing.assert_close(a, b, atol=0.02, rtol=0.005)  # float16


def test_place_code_tells_apart_two_places_with_the_same_ego_past(setup, tmp_path):
    """The same ego past at two places 5 m apart in the world, each with its own future (the second
    1.5 m to the agent's left): a one-hypothesis head from the past alone can only split the
    difference; with ω_w (``model.use_place``) it predicts each place's own path. (No body: the test
    is about the path head, and the body stage would be most of its time.)"""
    _cfg, w, _, _ = setup
    two = w.take(np.r_[0:4, 0:4])
    two.body = two.body[..., :0]
    two.path[4:, :, 1] += 1.5
    two.T_world_now[4:, 0, 3] += 5.0
    errors = {}
    for use_place in (False, True):
        c = BehaviorConfig.model_validate({**TINY, "model": {**TINY["model"], "goal_stage": "hypotheses",
                                                             "path_stage": "hypotheses", "goal_hypotheses": 1,
                                                             "use_scene": False, "use_observer": False,
                                                             "use_place": use_place}})
        model = train(c, two, tmp_path / str(use_place))
        assert ("place" in model.norm) == use_place  # without it, the checkpoints of before load as they were
        b = Batches(two, c.data.spec(), False)(np.arange(8))
        path = model.sample(b, 1, torch.Generator().manual_seed(1))["path"][:, 0, :, :3]
        errors[use_place] = (path - torch.from_numpy(two.path[..., :3])).norm(dim=-1).mean().item()
    assert errors[False] > 0.6  # about half of the 1.5 m for every window
    assert errors[True] < 0.25


def test_history_map_tells_apart_two_ego_pasts_with_other_histories(setup, tmp_path):
    """The same ego past twice, each with its own future (the second 1.5 m to the agent's left) and its
    own history map (others seen ahead-left in the second): from the past alone a one-hypothesis head
    splits the difference; with ω_h (``data.history``) it predicts each one's path. Without maps in the
    windows, data.history is refused with a message."""
    _cfg, w, _, _ = setup
    two = w.take(np.r_[0:4, 0:4])
    two.body = two.body[..., :0]
    two.path[4:, :, 1] += 1.5
    two.context = np.zeros((8, 9, 16, 16), np.float16)
    two.context[4:, 0, 8:, 10:] = 1.0
    errors = {}
    for history in (False, True):
        c = BehaviorConfig.model_validate({**TINY, "data": {**TINY["data"], "history": history},
                                           "model": {**TINY["model"], "goal_stage": "hypotheses",
                                                     "path_stage": "hypotheses", "goal_hypotheses": 1,
                                                     "use_scene": False, "use_observer": False}})
        model = train(c, two, tmp_path / str(history))
        assert (model.codes.history is not None) == history
        b = Batches(two, c.data.spec(), False)(np.arange(8))
        path = model.sample(b, 1, torch.Generator().manual_seed(1))["path"][:, 0, :, :3]
        errors[history] = (path - torch.from_numpy(two.path[..., :3])).norm(dim=-1).mean().item()
    assert errors[False] > 0.6  # about half of the 1.5 m for every window
    assert errors[True] < 0.25
    with pytest.raises(A2SError, match="no history map"):
        train(c, w, tmp_path / "none")


def test_augmentation_refuses_maps_it_cannot_mirror(setup, tmp_path):
    """train.mirror and train.speed_scale know only the eth-ucy adapter's map layout: windows whose
    'context' maps (a motion file's own) have another shape are refused before any training."""
    _cfg, w, _, _ = setup
    w = w.take(np.arange(4))
    w.body = w.body[..., :0]
    w.context = np.zeros((4, 3, 16, 16), np.float16)
    c = BehaviorConfig.model_validate({**TINY, "data": {**TINY["data"], "history": True},
                                       "model": {**TINY["model"], "use_scene": False},
                                       "train": {**TINY["train"], "mirror": True}})
    with pytest.raises(A2SError, match="these windows' maps are 3 x 16 x 16"):
        train(c, w, tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["config.yaml"]  # the resolved config; no training


def test_clutter_overlays_another_windows_map(setup, tmp_path):
    """train.clutter: a window's map becomes its cellwise maximum with another training window's, as
    often as asked; never without data.history."""
    cfg, w, _, _ = setup
    w = w.take(np.arange(4))
    w.context = np.zeros((4, 9, 16, 16), np.float16)
    for i in range(4):
        w.context[i, 0, i] = 1.0  # window i: row i of its map
    b = Batches(w, cfg.data.spec(), False)
    batch = b(np.arange(4))
    rows = {}
    for p in (0.0, 1.0):
        c = BehaviorConfig.model_validate({**TINY, "data": {**TINY["data"], "history": True},
                                           "train": {**TINY["train"], "clutter": p}})
        out = clutter(batch, w, c, np.random.default_rng(0))["context"]
        assert (out >= batch["context"]).all() and out.max() == 1  # its own map stays, nothing is added
        rows[p] = (out[:, 0, :4].amax(-1) > 0).sum().item()  # the rows set, over the four maps
    assert rows[0.0] == 4 and rows[1.0] > 4  # untouched; each overlaid with a random window's (some with another's)
    with pytest.raises(A2SError, match="data.history is off"):
        train(BehaviorConfig.model_validate({**TINY, "train": {**TINY["train"], "clutter": 0.5}}), w, tmp_path)
