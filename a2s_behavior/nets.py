"""The networks of the behaviour model: encoders of the context and the two denoisers.

- ``MLP``: a generic encoder of a flattened past (ω_o: the observer's, ω_p: the agent's).
- ``SceneEncoder``: a small strided 3-D CNN over the ego-centric voxel crop (ω_s).
- ``MapEncoder``: its 2-D sibling over an ego-centric map (ω_h: ETH/UCY's history map).
- ``GoalDenoiser``: ε-prediction for a goal vector, a residual MLP conditioned on the embedding.
- ``ControlUNet1D``: ε-prediction for a sequence (a path, or a body motion), a 1-D temporal UNet,
  optionally with a ControlNet-style branch that reads a control sequence (the goal broadcast
  along time, or the path).

Both denoisers take ``drop`` [B] bool: rows where it is True see a learned null vector instead of
their condition (classifier-free guidance). The control input is never dropped.
"""

from __future__ import annotations

import copy
import itertools
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def timestep_embedding(t: Tensor, dim: int) -> Tensor:
    """Sinusoidal embedding [B, dim] of the (integer or real) diffusion steps ``t`` [B]."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half, 1))
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=1)
    return F.pad(emb, (0, dim - 2 * half))


def _drop_cond(cond: Tensor, null: Tensor, drop: Tensor | None) -> Tensor:
    """``cond`` with the rows where ``drop`` is True replaced by the learned ``null`` vector."""
    if drop is None:
        return cond
    return torch.where(drop.to(torch.bool)[:, None], null[None].to(cond.dtype), cond)


class MLP(nn.Module):
    """``layers`` hidden Linear+SiLU layers of width ``hidden``, then a Linear to ``out_dim``.
    The input is flattened from dimension 1 on, so a past [B, T, D] can be given as is."""

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 128, layers: int = 2):
        super().__init__()
        dims = [in_dim] + [hidden] * layers
        mods: list[nn.Module] = []
        for a, b in itertools.pairwise(dims):
            mods += [nn.Linear(a, b), nn.SiLU()]
        mods.append(nn.Linear(dims[-1], out_dim))
        self.net = nn.Sequential(*mods)

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x.flatten(1))


class _StridedEncoder(nn.Module):
    """Stride-2 convolutions (3 × 3, SiLU) of ``channels``, an adaptive average pooling to ``pooled``
    cells, then a Linear to ``out_dim``."""

    def __init__(self, conv, pool, pooled: tuple[int, ...], in_channels: int, out_dim: int, channels: tuple[int, ...]):
        super().__init__()
        mods: list[nn.Module] = []
        c = in_channels
        for c_out in channels:
            mods += [conv(c, c_out, 3, stride=2, padding=1), nn.SiLU()]
            c = c_out
        mods.append(pool(pooled))
        self.conv = nn.Sequential(*mods)
        self.out = nn.Linear(c * math.prod(pooled), out_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.out(self.conv(x).flatten(1))


class SceneEncoder(_StridedEncoder):
    """Voxel crop (B, C, X, Y, Z) → (B, out_dim): three stride-2 Conv3d (8-16-32 channels, SiLU),
    an adaptive average pooling to a fixed 4 × 4 × 1 grid (any input size works; a coarse layout of
    where the obstacles are around the agent survives, which a single global average would lose),
    then a Linear."""

    def __init__(self, in_channels: int, out_dim: int = 64, channels: tuple[int, ...] = (8, 16, 32)):
        super().__init__(nn.Conv3d, nn.AdaptiveAvgPool3d, (4, 4, 1), in_channels, out_dim, channels)


class MapEncoder(_StridedEncoder):
    """Ego-centric map (B, C, H, W) → (B, out_dim): two stride-2 Conv2d (16-32 channels, SiLU), an
    adaptive average pooling to 4 × 4, then a Linear."""

    def __init__(self, in_channels: int, out_dim: int = 64, channels: tuple[int, ...] = (16, 32)):
        super().__init__(nn.Conv2d, nn.AdaptiveAvgPool2d, (4, 4), in_channels, out_dim, channels)


class GoalDenoiser(nn.Module):
    """ε [B, x_dim] from x_t [B, x_dim], t [B], cond [B, cond_dim]: a residual MLP. The input layer
    reads [x_t, emb(t), cond']; every block also adds a projection of [emb(t), cond']. No layer
    norm: in a few dimensions it would discard |x_t|, which ε ≈ x_t at high noise needs (with it,
    samples from the first, noisiest steps diverge)."""

    def __init__(self, x_dim: int, cond_dim: int, hidden: int = 256, layers: int = 4):
        super().__init__()
        self.t_dim = min(hidden, 128)
        self.null = nn.Parameter(torch.zeros(cond_dim))
        ctx = self.t_dim + cond_dim
        self.inp = nn.Linear(x_dim + ctx, hidden)
        self.ctx = nn.Sequential(nn.Linear(ctx, hidden), nn.SiLU())
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, hidden))
            for _ in range(layers))
        self.out = nn.Sequential(nn.SiLU(), nn.Linear(hidden, x_dim))

    def forward(self, x_t: Tensor, t: Tensor, cond: Tensor, drop: Tensor | None = None) -> Tensor:
        c = torch.cat([timestep_embedding(t, self.t_dim), _drop_cond(cond, self.null, drop)], dim=1)
        h = self.inp(torch.cat([x_t, c], dim=1))
        e = self.ctx(c)
        for block in self.blocks:
            h = h + block(h + e)
        return self.out(h)


def _gn(ch: int) -> nn.GroupNorm:
    return nn.GroupNorm(8 if ch % 8 == 0 else 1, ch)


class _ResBlock1D(nn.Module):
    """GroupNorm-SiLU-Conv1d twice, FiLM (scale, shift) from the embedding after the second norm."""

    def __init__(self, c_in: int, c_out: int, emb_dim: int):
        super().__init__()
        self.norm1, self.conv1 = _gn(c_in), nn.Conv1d(c_in, c_out, 3, padding=1)
        self.film = nn.Linear(emb_dim, 2 * c_out)
        self.norm2, self.conv2 = _gn(c_out), nn.Conv1d(c_out, c_out, 3, padding=1)
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor, emb: Tensor) -> Tensor:
        h = self.conv1(F.silu(self.norm1(x)))
        scale, shift = self.film(F.silu(emb))[:, :, None].chunk(2, dim=1)
        h = self.conv2(F.silu(self.norm2(h) * (1 + scale) + shift))
        return self.skip(x) + h


class _Encoder1D(nn.Module):
    """The down path of the UNet: input conv, per level one residual block (its output is the skip)
    then a stride-2 conv; the middle block at the coarsest resolution."""

    def __init__(self, c_in: int, widths: list[int], emb_dim: int):
        super().__init__()
        self.inp = nn.Conv1d(c_in, widths[0], 3, padding=1)
        ins = [widths[0]] + widths[:-1]
        self.blocks = nn.ModuleList(_ResBlock1D(a, b, emb_dim) for a, b in zip(ins, widths))
        self.downs = nn.ModuleList(nn.Conv1d(w, w, 3, stride=2, padding=1) for w in widths)
        self.mid = _ResBlock1D(widths[-1], widths[-1], emb_dim)

    def forward(self, x: Tensor, emb: Tensor, extra: Tensor | None = None) -> tuple[list[Tensor], Tensor]:
        h = self.inp(x)
        if extra is not None:
            h = h + extra
        skips = []
        for block, down in zip(self.blocks, self.downs):
            h = block(h, emb)
            skips.append(h)
            h = down(h)
        return skips, self.mid(h, emb)


def _zero_conv(ch: int) -> nn.Conv1d:
    conv = nn.Conv1d(ch, ch, 1)
    nn.init.zeros_(conv.weight)
    nn.init.zeros_(conv.bias)
    return conv


class ControlUNet1D(nn.Module):
    """ε [B, L, x_channels] from x_t [B, L, x_channels], t [B], cond [B, cond_dim] and, when built
    with ``control_channels``, control [B, L, control_channels] (or [B, control_channels], which is
    broadcast along L). Level i has ``base * (i + 1)`` channels; [emb(t), cond'] is mapped to an
    ``emb_dim`` vector (default max(base, 64)) that every residual block reads (FiLM). L is padded
    (replicating the last frame) to a multiple of ``2 ** levels`` and cropped back. The output adds
    a learned per-step, per-channel multiple of x_t (zero at initialisation), so x_channels may
    exceed the widths.

    The control branch is a copy of the encoder (initialised with the main encoder's weights, then
    trained on its own) reading the input plus a projection of the control; each of its outputs
    (skips and middle) is added to the main one through a zero-initialised 1 × 1 conv, so a fresh
    branch contributes exactly nothing. ``copy_encoder_to_control()`` re-copies the main encoder,
    e.g. after loading main weights that were trained without control. Passing a control to a net
    built without the branch is an error; ``control=None`` to one with it skips the branch."""

    def __init__(self, x_channels: int, cond_dim: int, control_channels: int | None,
                 base: int = 64, levels: int = 2, emb_dim: int | None = None):
        super().__init__()
        self.levels = levels
        widths = [base * (i + 1) for i in range(levels)]
        emb_dim = emb_dim or max(base, 64)
        self.t_dim = base
        self.null = nn.Parameter(torch.zeros(cond_dim))
        self.emb = nn.Sequential(nn.Linear(base + cond_dim, emb_dim), nn.SiLU(), nn.Linear(emb_dim, emb_dim))
        self.enc = _Encoder1D(x_channels, widths, emb_dim)
        outs = [widths[-1]] + widths[::-1][:-1]
        self.dec = nn.ModuleList(_ResBlock1D(c + w, w, emb_dim) for c, w in zip(outs, widths[::-1]))
        # no norm before the output conv: it would discard |x_t| (which ε ≈ x_t at high noise needs)
        self.out = nn.Sequential(nn.SiLU(), nn.Conv1d(widths[0], x_channels, 3, padding=1))
        # ε = x_t / √(1 − ᾱ) − (√ᾱ / √(1 − ᾱ)) x0: a per-step, per-channel scale of x_t added to the
        # output carries the first term, which a UNet narrower than x_channels could not pass
        self.x_skip = nn.Linear(base, x_channels)
        nn.init.zeros_(self.x_skip.weight)
        nn.init.zeros_(self.x_skip.bias)
        self.control_channels = control_channels
        if control_channels is not None:
            self.control_enc = copy.deepcopy(self.enc)
            self.control_in = nn.Conv1d(control_channels, widths[0], 3, padding=1)
            self.control_zero = nn.ModuleList(_zero_conv(w) for w in widths + widths[-1:])

    def copy_encoder_to_control(self) -> None:
        self.control_enc.load_state_dict(self.enc.state_dict())

    def forward(self, x_t: Tensor, t: Tensor, cond: Tensor, control: Tensor | None = None,
                drop: Tensor | None = None) -> Tensor:
        length = x_t.shape[1]
        pad = -length % (2 ** self.levels)
        x = F.pad(x_t.transpose(1, 2), (0, pad), mode="replicate") if pad else x_t.transpose(1, 2)
        t_emb = timestep_embedding(t, self.t_dim)
        emb = self.emb(torch.cat([t_emb, _drop_cond(cond, self.null, drop)], dim=1))
        skips, h = self.enc(x, emb)
        if control is not None and self.control_channels is None:
            raise ValueError("this ControlUNet1D was built without a control branch (control_channels=None)")
        if control is not None:
            if control.dim() == 2:
                control = control[:, None].expand(-1, length, -1)
            c = control.transpose(1, 2).to(x.dtype)
            c = F.pad(c, (0, pad), mode="replicate") if pad else c
            c_skips, c_mid = self.control_enc(x, emb, self.control_in(c))
            zs = self.control_zero
            skips = [s + z(cs) for s, z, cs in zip(skips, zs, c_skips)]
            h = h + zs[-1](c_mid)
        for block, skip in zip(self.dec, skips[::-1]):
            h = F.interpolate(h, scale_factor=2.0, mode="nearest")
            h = block(torch.cat([h, skip], dim=1), emb)
        return self.out(h)[:, :, :length].transpose(1, 2) + self.x_skip(t_emb)[:, None] * x_t
