"""Procedural solid textures: albedo as a function of the point in the shape's own frame.

Value noise on a hashed integer lattice, summed over octaves, shaped into wood, weave, checks,
paint, fur and the room's floor planks and wallpaper: enough texture for feature matching."""

import numpy as np

_M1, _M2, _M3 = np.uint32(0x8DA6B343), np.uint32(0xD8163841), np.uint32(0xCB1AB31F)


def lattice_hash(ix, iy, iz, seed) -> np.ndarray:
    """Deterministic pseudo-random values in [0, 1) for integer lattice points (seed: int or array)."""
    h = (ix.astype(np.uint32) * _M1) ^ (iy.astype(np.uint32) * _M2) ^ (iz.astype(np.uint32) * _M3)
    h ^= (np.asarray(seed, dtype=np.uint64) * np.uint64(0x9E3779B1) & np.uint64(0xFFFFFFFF)).astype(np.uint32)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return h.astype(np.float32) * np.float32(1.0 / 2**32)


def value_noise(p: np.ndarray, seed) -> np.ndarray:
    """Smoothly interpolated lattice noise in [0, 1) at points (n, 3)."""
    p = np.asarray(p, dtype=np.float32)
    i = np.floor(p)
    f = p - i
    u = f * f * (3 - 2 * f)
    i = i.astype(np.int64)
    ix, iy, iz = i[:, 0], i[:, 1], i[:, 2]
    wx, wy, wz = (u[:, 0], 1 - u[:, 0]), (u[:, 1], 1 - u[:, 1]), (u[:, 2], 1 - u[:, 2])
    out = np.zeros(len(p), np.float32)
    for dx in (0, 1):
        for dy in (0, 1):
            wxy = wx[1 - dx] * wy[1 - dy]
            for dz in (0, 1):
                out += wxy * wz[1 - dz] * lattice_hash(ix + dx, iy + dy, iz + dz, seed)
    return out


def fbm(p: np.ndarray, seed, octaves: int = 3) -> np.ndarray:
    """Fractal sum of value noise, normalised to [0, 1)."""
    total, amp, norm = 0.0, 1.0, 0.0
    for o in range(octaves):
        total = total + amp * value_noise(p * (2.0 ** o), seed + 17 * o)
        norm += amp
        amp *= 0.5
    return total / norm


def _planks(p, seed, width, along):
    """Wood: planks of ``width`` side by side, running along axis ``along`` (per point), each its
    own tone, with grain."""
    rows = np.arange(len(p))
    across = (along + 1) % 3
    q = p[rows, across] / width
    plank = np.floor(q)
    zero = np.zeros(len(p), np.int64)
    tone = lattice_hash(plank.astype(np.int64), zero, zero, seed)
    stretch = np.full((len(p), 3), 40.0, np.float32)
    stretch[rows, along] = 3.0
    grain = fbm(p * stretch + tone[:, None] * 11.0, seed + 3, 2)
    seam = (np.abs(q - plank - 0.5) > 0.46).astype(np.float32)
    return (0.65 + 0.5 * tone) * (0.7 + 0.6 * grain) * (1 - 0.5 * seam)


def _wallpaper(p_world, seed):
    """Walls: a lattice of diamonds, each a colour of its own, over a mottled ground."""
    u, v = p_world[:, 0] + p_world[:, 1], p_world[:, 2]
    cu, cv = np.floor(u / 0.3), np.floor(v / 0.3)
    fu, fv = u / 0.3 - cu - 0.5, v / 0.3 - cv - 0.5
    motif = (np.abs(fu) + np.abs(fv) < 0.28).astype(np.float32)
    zero = np.zeros_like(cu, dtype=np.int64)
    tint = np.stack([lattice_hash(cu.astype(np.int64), cv.astype(np.int64), zero + k, seed) for k in range(3)], 1)
    ground = np.array([0.85, 0.8, 0.7], np.float32) * (0.75 + 0.4 * fbm(p_world * 5.0, seed, 3))[:, None]
    return ground * (1 - motif[:, None]) + (0.25 + 0.6 * tint) * motif[:, None]


def room_albedo(p_world: np.ndarray, n_local: np.ndarray, seed: int) -> np.ndarray:
    """The room: plank floor, wallpapered walls, a plain mottled ceiling."""
    p_world = p_world.astype(np.float32)
    out = _wallpaper(p_world, seed)
    floor = n_local[:, 2] > 0.5
    if floor.any():
        pf = p_world[floor]
        planks = _planks(pf, seed + 1, 0.16, np.zeros(len(pf), int))
        out[floor] = np.array([0.62, 0.45, 0.3], np.float32) * planks[:, None]
    ceiling = n_local[:, 2] < -0.5
    if ceiling.any():
        out[ceiling] = 0.9 * (0.85 + 0.3 * fbm(p_world[ceiling] * 3.0, seed + 2, 2))[:, None]
    return np.clip(out, 0, 1)


def albedo(pattern: str, p: np.ndarray, base: np.ndarray, scale: np.ndarray, seed: np.ndarray,
           along: np.ndarray) -> np.ndarray:
    """(n, 3) albedo in [0, 1] at local points p (n, 3) of shapes sharing one pattern; base colour
    (n, 3), texture frequency (n,), seed (n,) and longest axis (n,) are per point (per shape)."""
    p = p.astype(np.float32)
    base = base.astype(np.float32)
    s = scale.astype(np.float32)[:, None]
    if pattern == "wood":
        shade = _planks(p, seed, 0.07, along)
    elif pattern == "checker":
        c = np.floor(p * s).sum(axis=1) % 2
        shade = (0.6 + 0.5 * c) * (0.8 + 0.4 * fbm(p * s * 4, seed, 2))
    elif pattern == "paint":
        f = fbm(p * s, seed, 3)
        hue = 0.5 + 0.5 * np.sin(2 * np.pi * (3 * f[:, None] + np.array([0.0, 0.33, 0.67], np.float32)))
        return np.clip(0.3 * base + 0.7 * hue * (0.7 + 0.5 * value_noise(p * s * 6, seed + 5))[:, None], 0, 1)
    elif pattern == "fur":
        stripes = 0.5 + 0.5 * np.sin(p[:, 0] * 70.0 + 5.0 * fbm(p * 8, seed, 2))
        shade = (0.55 + 0.45 * stripes) * (0.85 + 0.3 * value_noise(p * 60, seed + 1))
    elif pattern == "cloth":
        ps = p * s * 6
        weave = np.sin(ps[:, 0]) * np.sin(ps[:, 1] + ps[:, 2])
        shade = (0.8 + 0.15 * weave) * (0.6 + 0.7 * fbm(p * s, seed, 3))
    elif pattern == "sky":
        shade = 0.85 + 0.3 * fbm(p * s, seed, 3)
    else:  # noise
        shade = 0.45 + 0.9 * (fbm(p * s, seed, 3) - 0.25)
        tint = 1 + 0.3 * (value_noise(p * s * 0.5, seed + 9) - 0.5)[:, None] * np.array([1, -1, 0.5], np.float32)
        return np.clip(base * shade[:, None] * tint, 0, 1)
    return np.clip(base * shade[:, None], 0, 1)
