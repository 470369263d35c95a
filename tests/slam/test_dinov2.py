"""The DINOv2 dense backend: it says clearly where its checkpoint is missing (and a2s-register says so
before any step runs); a checkpoint in the released ViT-S/14 layout loads strictly; its blocks compute
what torch's own pre-norm transformer layer computes; the localizer and featuremetric refinement run
on its features. No real weights exist on these machines, so nothing here measures their quality."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from support import assert_same_localizer

from a2s_slam.dinov2 import Block, DinoV2, default_checkpoint, load_dinov2, resolve_checkpoint
from a2s_slam.errors import ConfigError
from a2s_slam.featuremetric import FeaturemetricConfig, cache_tag, dense_features, refine
from a2s_slam.features import dense_maps
from a2s_slam.localizer import Localizer, LocalizerConfig, train_localizer
from a2s_slam.pipeline import RegisterConfig, check_dense_backends


def released_vits14_layout(registers: int = 0) -> dict[str, tuple[int, ...]]:
    """Parameter names and shapes of DINOv2's released dinov2_vits14[_reg4]_pretrain.pth, written out
    from the published model code's structure (vit_small: 384 wide, 12 blocks of 6 heads, patch 14,
    LayerScale, unchunked blocks; a 37 x 37 position grid for 518-px images), not from our module."""
    d, shapes = 384, {"cls_token": (1, 1, 384), "pos_embed": (1, 1370, 384), "mask_token": (1, 384),
                      "patch_embed.proj.weight": (384, 3, 14, 14), "patch_embed.proj.bias": (384,),
                      "norm.weight": (384,), "norm.bias": (384,)}
    if registers:
        shapes["register_tokens"] = (1, registers, d)
    for i in range(12):
        b = f"blocks.{i}."
        shapes |= {b + "norm1.weight": (d,), b + "norm1.bias": (d,), b + "attn.qkv.weight": (3 * d, d),
                   b + "attn.qkv.bias": (3 * d,), b + "attn.proj.weight": (d, d), b + "attn.proj.bias": (d,),
                   b + "ls1.gamma": (d,), b + "norm2.weight": (d,), b + "norm2.bias": (d,),
                   b + "mlp.fc1.weight": (4 * d, d), b + "mlp.fc1.bias": (4 * d,), b + "mlp.fc2.weight": (d, 4 * d),
                   b + "mlp.fc2.bias": (d,), b + "ls2.gamma": (d,)}
    return shapes


def random_weights(shapes: dict, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    out = {}
    for k, s in shapes.items():
        if k.endswith(("norm1.weight", "norm2.weight")) or k == "norm.weight":
            out[k] = torch.ones(s)
        else:
            out[k] = 0.02 * torch.randn(s, generator=g) if not k.endswith("gamma") else torch.full(s, 0.1)
    return out


def small_checkpoint(path, dim=128, depth=2, grid=6):
    """A small ViT in the released layout (random weights), for running the pipeline's code paths."""
    net = DinoV2(dim, depth, grid)
    torch.manual_seed(0)
    for p in net.parameters():
        torch.nn.init.normal_(p, std=0.05)
    torch.save(net.state_dict(), path)
    return str(path)


def test_a_missing_checkpoint_says_where_it_looked_and_what_to_do(tmp_path, monkeypatch):
    missing = tmp_path / "weights" / "vits14.pth"
    with pytest.raises(ConfigError, match="never downloads") as e:
        dense_features(np.zeros((48, 64, 3), np.uint8), FeaturemetricConfig(backend="dinov2",
                                                                           dinov2_checkpoint=str(missing)))
    assert str(missing) in str(e.value) and "dinov2_checkpoint" in str(e.value) and "xfeat" in str(e.value)
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch-home"))  # no checkpoint in this hub cache
    assert default_checkpoint() == tmp_path / "torch-home" / "hub" / "checkpoints" / "dinov2_vits14_pretrain.pth"
    with pytest.raises(ConfigError, match="torch hub cache"):
        resolve_checkpoint(None)
    # a2s-register checks before any step runs; an unused backend is not checked
    config = RegisterConfig.model_validate({"localizer": {"enabled": True, "backend": "dinov2"}})
    with pytest.raises(ConfigError, match=str(default_checkpoint())):
        check_dense_backends(config)
    check_dense_backends(RegisterConfig.model_validate({"featuremetric": {"backend": "dinov2"}}))
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="not a readable torch checkpoint"):
        load_dinov2(resolve_checkpoint(str(bad)))


@pytest.mark.parametrize("registers", [0, 4])
def test_a_checkpoint_in_the_released_layout_loads_strictly(tmp_path, registers):
    f = tmp_path / "dinov2_vits14_pretrain.pth"
    torch.save(random_weights(released_vits14_layout(registers)), f)
    net = load_dinov2(f)
    assert net.channels == 384 and len(net.blocks) == 12 and net.registers == registers
    maps = dense_maps(torch.rand(2, 3, 48, 64), "dinov2", str(f))
    assert maps.shape == (2, 384, 6, 8)  # one 14-px patch per 8-px cell of the image
    np.testing.assert_allclose(maps.norm(dim=1).numpy(), 1.0, atol=1e-5)
    # a training checkpoint wraps the weights and prefixes them; it loads the same
    wrapped = tmp_path / "teacher.pth"
    torch.save({"teacher": {"backbone." + k: v for k, v in torch.load(f).items()}}, wrapped)
    torch.testing.assert_close(dense_maps(torch.ones(1, 3, 48, 64) / 2, "dinov2", str(wrapped)),
                               dense_maps(torch.ones(1, 3, 48, 64) / 2, "dinov2", str(f)))
    extra = tmp_path / "extra.pth"
    torch.save(torch.load(f) | {"head.weight": torch.zeros(3)}, extra)
    with pytest.raises(ConfigError, match="do not match"):
        load_dinov2(extra)


def test_a_block_is_torchs_pre_norm_transformer_layer():
    """With LayerScale 1, Block = nn.TransformerEncoderLayer(norm_first, GELU, eps 1e-6) given the same
    weights: an independent implementation of the same attention and MLP."""
    torch.manual_seed(0)
    dim, heads = 64, 4
    ours = Block(dim, heads)
    for p in ours.parameters():
        torch.nn.init.normal_(p, std=0.1)
    with torch.no_grad():
        ours.ls1.gamma.fill_(1.0)
        ours.ls2.gamma.fill_(1.0)
    ref = torch.nn.TransformerEncoderLayer(dim, heads, 4 * dim, dropout=0.0, activation="gelu", layer_norm_eps=1e-6,
                                           batch_first=True, norm_first=True)
    with torch.no_grad():
        ref.self_attn.in_proj_weight.copy_(ours.attn.qkv.weight)
        ref.self_attn.in_proj_bias.copy_(ours.attn.qkv.bias)
        ref.self_attn.out_proj.weight.copy_(ours.attn.proj.weight)
        ref.self_attn.out_proj.bias.copy_(ours.attn.proj.bias)
        for a, b in ((ref.linear1, ours.mlp.fc1), (ref.linear2, ours.mlp.fc2), (ref.norm1, ours.norm1),
                     (ref.norm2, ours.norm2)):
            a.weight.copy_(b.weight)
            a.bias.copy_(b.bias)
    x = torch.randn(2, 10, dim)
    torch.testing.assert_close(ours(x), ref.eval()(x), atol=1e-5, rtol=1e-5)


def test_the_localizer_and_featuremetric_run_on_dinov2_features(tmp_path):
    ckpt = small_checkpoint(tmp_path / "small-vit.pth")
    rng = np.random.default_rng(0)
    K = np.array([[60.0, 0, 32], [0, 60, 24], [0, 0, 1]])
    frames = []
    for i in range(6):
        T = np.eye(4)
        T[:3, 3] = [0.1 * i, 0, 0]
        rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
        frames.append((rgb, T, np.full((48, 64), 2.0, np.float32), K, K))
    # a wall 2 m ahead of every camera: enough scan for a few renders
    config = LocalizerConfig(backend="dinov2", dinov2_checkpoint=ckpt, width=64, renders=8, calibration_renders=4,
                             epochs=1, copies=1, min_coverage=0.3, tsdf_voxel=0.05, torch_threads=1)
    assert config.training_hash() != config.model_copy(update={"backend": "xfeat"}).training_hash()
    loc = train_localizer(frames, np.array([0.0, -1.0, 0.0]), config)
    assert loc.channels == 128 and loc.stats["held_renders"] == 4  # calibrated on them (both ways)
    again = Localizer.from_bytes(loc.to_bytes())
    assert again.channels == 128
    assert_same_localizer(again, loc)
    rgbs, Ks = [f[0] for f in frames[:2]], [f[3] for f in frames[:2]]
    np.testing.assert_allclose(np.nan_to_num(again.predict(rgbs, Ks).T_world_cam),
                               np.nan_to_num(loc.predict(rgbs, Ks).T_world_cam), atol=1e-9)
    fm = FeaturemetricConfig(backend="dinov2", dinov2_checkpoint=ckpt, width=64, iterations=3)
    assert cache_tag(fm) == "w64-dinov2-small-vit" and cache_tag(FeaturemetricConfig()) == "w640"
    fi, fj = dense_features(frames[0][0], fm), dense_features(frames[1][0], fm)
    assert fi.map.shape == (128, 8, 8)  # the image resized to 64 x 64 (heights are multiples of 32), cells of 8 px
    result = refine(fi, fj, frames[0][2], K, K, np.linalg.inv(frames[0][1]) @ frames[1][1], fm, K)
    assert np.isfinite(result.T_ij).all() and result.points > 0
