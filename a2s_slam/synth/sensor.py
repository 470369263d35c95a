"""What a phone adds to a perfect view: depth noise growing with distance, holes at depth edges
and beyond range, a confidence map, and RGB sensor noise."""

import numpy as np

MAX_RANGE = 6.5  # metres; farther surfaces read as holes
NOISE_CLIP = 4.0  # depth noise is a Gaussian truncated at this many sigmas


def depth_sigma(z):
    """Standard deviation (metres) of the depth noise at depth z: 2 mm + 2.5 mm per m^2."""
    return 0.002 + 0.0025 * np.asarray(z) ** 2


def depth_edges(z: np.ndarray) -> np.ndarray:
    """Pixels whose depth jumps against a 4-neighbour by more than 4 cm + 3 % of depth."""
    jump = np.zeros_like(z)
    for axis in (0, 1):
        d = np.abs(np.diff(z, axis=axis))
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        jump[tuple(lo)] = np.maximum(jump[tuple(lo)], d)
        jump[tuple(hi)] = np.maximum(jump[tuple(hi)], d)
    return jump > 0.04 + 0.03 * z


def phone_depth(z: np.ndarray, cos_incidence: np.ndarray, rng: np.random.Generator):
    """Noisy depth (float32 metres, 0 = invalid) and confidence (uint8 0 low / 1 medium / 2 high)."""
    edge = depth_edges(z)
    near_edge = edge.copy()
    near_edge[1:] |= edge[:-1]
    near_edge[:-1] |= edge[1:]
    near_edge[:, 1:] |= edge[:, :-1]
    near_edge[:, :-1] |= edge[:, 1:]
    grazing = cos_incidence < 0.3
    gauss = np.clip(rng.standard_normal(z.shape), -NOISE_CLIP, NOISE_CLIP)
    noisy = z + gauss * depth_sigma(z) * np.where(grazing, 2.0, 1.0)
    holes = (edge & (rng.random(z.shape) < 0.6)) | (rng.random(z.shape) < 0.003) | (z > MAX_RANGE) | (z <= 0)
    conf = np.where(near_edge | grazing | (z > 3.5), 1, 2).astype(np.uint8)
    conf[holes] = 0
    return np.where(holes, 0, noisy).astype(np.float32), conf


def sensor_rgb(rgb: np.ndarray, rng: np.random.Generator, sigma: float = 2.0) -> np.ndarray:
    """RGB with Gaussian sensor noise of ``sigma`` grey levels."""
    noisy = rgb.astype(np.float32) + rng.normal(0, sigma, rgb.shape).astype(np.float32)
    return np.clip(noisy + 0.5, 0, 255).astype(np.uint8)
