"""Featuremetric refinement of a relative pose: dense learned features instead of colour.

Frame i's pixels with depth are lifted to points X_i; each one's residual is the difference
F_j(π(K T_ij⁻¹ X_i)) − F_i(x_i), where F is a dense L2-normalised feature map (1/8 of the image:
XFeat's 64-d descriptors, or DINOv2's patch tokens from a local checkpoint) sampled bilinearly.
Levenberg–Marquardt with Cauchy weights on each residual's norm moves
T_ij = T̂ exp(ξ) (GTSAM's right perturbation, rotation first); the Jacobians come from torch's
forward-mode autodiff. The Gauss–Newton Hessian at convergence, divided by the residual variance and
scaled to ``effective_points`` residuals (neighbouring residuals are far from independent, as for
ICP), is the information of a native BetweenFactorPose3 (see graph.py).

    fi, fj = dense_features(rgb_i, cfg), dense_features(rgb_j, cfg)
    result = refine(fi, fj, depth_i, K, K, T_ij_initial, cfg)
    result.T_ij, result.information, result.converged
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from a2s_slam.config import StrictModel, config_hash
from a2s_slam.features import DenseBackend, backend_hash_exclude, dense_maps, dense_size


class FeaturemetricConfig(StrictModel):
    enabled: bool = False  # a2s-register: a featuremetric edge beside every ICP loop edge
    width: int = 640  # image width given to the backend; its dense map has width / 8 columns
    # xfeat (64-d), or dinov2 (the ViT's width; at 640 px 4,800 tokens: 7.6 s an image on a CPU thread, 100x XFeat)
    backend: DenseBackend = "xfeat"
    dinov2_checkpoint: str | None = None  # None: the torch hub cache's dinov2_vits14_pretrain.pth
    torch_threads: int = 1
    max_points: int = 3000  # frame i's pixels with depth, one per feature cell, subsampled to this many
    min_depth: float = 0.1  # m
    max_depth: float = 5.0  # m
    iterations: int = 50  # LM iterations at most
    cauchy_scale: float = 0.5  # Cauchy weight 1 / (1 + (|r| / c)^2) on a residual's norm (unit features: |r| <= 2)
    lm_lambda: float = 1e-3  # initial damping, relative to the Hessian's diagonal
    tolerance: float = 1e-6  # stop when the step's norm (rad, m) falls below this
    border: float = 4.0  # px: projections closer than this to the image edge do not count
    # The information is scaled to this many independent residuals. Neighbouring feature residuals
    # are strongly correlated and biased (7-Scenes: depth not registered to colour): at 100, the
    # median normalised error e'Λe against the 7-Scenes reference was 6,195 (bench_featuremetric);
    # 0.1 brings it to 6 (chi2_6's mean), conservatively, since the reference has its own error.
    effective_points: float = 0.1

    def refinement_hash(self) -> str:
        """What cached refinements are kept under: every key (features.backend_hash_exclude)."""
        return config_hash(self, backend_hash_exclude(self.backend))


@dataclass
class DenseFeatures:
    map: torch.Tensor  # (C, h, w) float32, unit length along the channels (XFeat: C = 64)
    image_size: tuple[int, int]  # (width, height) of the image the map covers

    def stored(self) -> np.ndarray:
        """The map as cached in a workspace: float16, half the disk of float32."""
        return self.map.half().numpy()

    @classmethod
    def from_stored(cls, array: np.ndarray, image_size: tuple[int, int]) -> DenseFeatures:
        return cls(torch.from_numpy(array).float(), image_size)


@dataclass
class FeaturemetricResult:
    T_ij: np.ndarray  # refined pose of j in i's frame
    information: np.ndarray  # 6x6, GTSAM Pose3 order (rotation, translation), right perturbation of T_ij
    cost_initial: float  # robust cost per residual at the start
    cost_final: float
    inliers: int  # residuals with Cauchy weight above 0.5 at the end
    points: int  # residuals that project into frame j at the end
    iterations: int
    converged: bool


def cache_tag(config: FeaturemetricConfig) -> str:
    """What a workspace's cached dense maps depend on: the width, and the backend with its weights."""
    if config.backend == "xfeat":
        return f"w{config.width}"
    from a2s_slam.dinov2 import resolve_checkpoint
    return f"w{config.width}-dinov2-{resolve_checkpoint(config.dinov2_checkpoint).stem}"


def dense_features(rgb: np.ndarray, config: FeaturemetricConfig) -> DenseFeatures:
    """The configured backend's dense feature map of an (H, W, 3) uint8 image."""
    torch.set_num_threads(config.torch_threads)
    height, width = rgb.shape[:2]
    x = torch.from_numpy(np.array(rgb)).permute(2, 0, 1)[None].float() / 255.0
    w, h = dense_size(width, height, config.width)
    x = F.interpolate(x, size=(h, w), mode="bilinear", antialias=True, align_corners=False)
    return DenseFeatures(dense_maps(x, config.backend, config.dinov2_checkpoint)[0], (width, height))


def _hat(w: torch.Tensor) -> torch.Tensor:
    z = torch.zeros((), dtype=w.dtype)
    return torch.stack([torch.stack([z, -w[2], w[1]]), torch.stack([w[2], z, -w[0]]),
                        torch.stack([-w[1], w[0], z])])


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """4x4 exp of xi = (rotation 3, translation 3), as GTSAM's Pose3::Expmap; smooth at xi = 0."""
    w, v = xi[:3], xi[3:]
    theta2 = (w * w).sum()
    theta = torch.sqrt(theta2 + 1e-24)
    small = theta2 < 1e-10
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / (theta2 + 1e-24))
    c = torch.where(small, 1 / 6 - theta2 / 120, (theta - torch.sin(theta)) / (theta2 * theta + 1e-30))
    W = _hat(w)
    eye = torch.eye(3, dtype=xi.dtype)
    R = eye + a * W + b * (W @ W)
    t = (eye + b * W + c * (W @ W)) @ v
    return torch.cat([torch.cat([R, t[:, None]], 1), torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=xi.dtype)], 0)


def _sample(features: DenseFeatures, uv: torch.Tensor) -> torch.Tensor:
    """(N, C) features at image pixels uv (N, 2), bilinear (the map spans the image's extent; border
    cells repeat outside). Written with indexing so that forward-mode autodiff goes through it."""
    width, height = features.image_size
    fmap = features.map.to(uv.dtype)
    h, w = fmap.shape[1:]
    x = ((uv[:, 0] + 0.5) * w / width - 0.5).clamp(0, w - 1)
    y = ((uv[:, 1] + 0.5) * h / height - 0.5).clamp(0, h - 1)
    x0 = x.detach().floor().clamp(max=w - 2).long()
    y0 = y.detach().floor().clamp(max=h - 2).long()
    ax, ay = (x - x0)[:, None], (y - y0)[:, None]
    f00, f01 = fmap[:, y0, x0].T, fmap[:, y0, x0 + 1].T
    f10, f11 = fmap[:, y0 + 1, x0].T, fmap[:, y0 + 1, x0 + 1].T
    return (1 - ay) * ((1 - ax) * f00 + ax * f01) + ay * ((1 - ax) * f10 + ax * f11)


def source_points(features: DenseFeatures, depth: np.ndarray, K: np.ndarray, K_depth: np.ndarray,
                  config: FeaturemetricConfig) -> tuple[np.ndarray, np.ndarray]:
    """Frame i's pixels at the feature cells' centres with valid depth: (uv (N, 2), X (N, 3)). The
    depth is read where each pixel's ray meets the depth image (``K_depth``: its intrinsics)."""
    width, height = features.image_size
    h, w = features.map.shape[1:]
    uu, vv = np.meshgrid((np.arange(w) + 0.5) * width / w - 0.5, (np.arange(h) + 0.5) * height / h - 0.5)
    rx, ry = (uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1]
    du = np.round(rx * K_depth[0, 0] + K_depth[0, 2]).astype(int)
    dv = np.round(ry * K_depth[1, 1] + K_depth[1, 2]).astype(int)
    inside = (du >= 0) & (du < depth.shape[1]) & (dv >= 0) & (dv < depth.shape[0])
    z = np.zeros(uu.shape)
    z[inside] = depth[dv[inside], du[inside]]
    keep = (z > config.min_depth) & (z < config.max_depth) & np.isfinite(z)
    uv, rays, z = np.stack([uu[keep], vv[keep]], 1), np.stack([rx[keep], ry[keep]], 1), z[keep]
    if len(uv) > config.max_points:
        pick = np.random.default_rng(0).choice(len(uv), config.max_points, replace=False)
        uv, rays, z = uv[pick], rays[pick], z[pick]
    return uv, np.column_stack([rays * z[:, None], z])


def refine(fi: DenseFeatures, fj: DenseFeatures, depth_i: np.ndarray, K_i: np.ndarray, K_j: np.ndarray,
           T_ij: np.ndarray, config: FeaturemetricConfig, K_depth_i: np.ndarray | None = None) -> FeaturemetricResult:
    """Refine the pose of j in i's frame so that frame i's features land on the same features in j.
    ``K_i``, ``K_j``: the images' intrinsics; ``K_depth_i``: frame i's depth image's (default ``K_i``)."""
    torch.set_num_threads(config.torch_threads)
    uv, X = source_points(fi, depth_i, K_i, K_i if K_depth_i is None else K_depth_i, config)
    if len(X) < 10:
        return FeaturemetricResult(T_ij, np.zeros((6, 6)), np.inf, np.inf, 0, 0, 0, False)
    d = torch.float64
    X = torch.as_tensor(X, dtype=d)
    target = _sample(fi, torch.as_tensor(uv, dtype=d))  # F_i(x_i): fixed
    Kj = torch.as_tensor(K_j, dtype=d)
    width, height = fj.image_size

    def project(xi: torch.Tensor, T_hat: torch.Tensor):
        T = T_hat @ se3_exp(xi)
        R, t = T[:3, :3], T[:3, 3]
        Xj = (X - t) @ R  # T_ij^-1 X_i = R^T (X_i - t)
        z = Xj[:, 2].clamp(min=1e-6)
        uvj = torch.stack([Kj[0, 0] * Xj[:, 0] / z + Kj[0, 2], Kj[1, 1] * Xj[:, 1] / z + Kj[1, 2]], 1)
        return uvj, Xj[:, 2]

    def residuals(xi: torch.Tensor, T_hat: torch.Tensor) -> torch.Tensor:
        return (_sample(fj, project(xi, T_hat)[0]) - target).reshape(-1)

    def evaluate(T_hat: torch.Tensor):
        zero = torch.zeros(6, dtype=d)
        uvj, zj = project(zero, T_hat)
        valid = ((zj > config.min_depth) & (uvj[:, 0] > config.border) & (uvj[:, 1] > config.border)
                 & (uvj[:, 0] < width - 1 - config.border) & (uvj[:, 1] < height - 1 - config.border))
        r = _sample(fj, uvj) - target
        norm2 = (r * r).sum(1)
        c2 = config.cauchy_scale**2
        weight = valid.to(d) / (1 + norm2 / c2)
        cost = (valid.to(d) * 0.5 * c2 * torch.log1p(norm2 / c2)).sum() / max(int(valid.sum()), 1)
        return r, weight, valid, float(cost)

    T_hat = torch.tensor(np.array(T_ij, dtype=np.float64))
    r, weight, valid, cost = evaluate(T_hat)
    cost_initial, lam, converged, it = cost, config.lm_lambda, False, 0
    H = np.zeros((6, 6))
    for it in range(1, config.iterations + 1):
        J = torch.func.jacfwd(residuals)(torch.zeros(6, dtype=d), T_hat).reshape(len(X), -1, 6)
        w = weight[:, None, None]
        H = torch.einsum("nci,ncj->ij", w * J, J).numpy()
        g = torch.einsum("nci,nc->i", w * J, r).numpy()
        while True:
            step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            T_new = T_hat @ se3_exp(torch.as_tensor(step, dtype=d))
            r_new, weight_new, valid_new, cost_new = evaluate(T_new)
            if cost_new <= cost or lam > 1e6:
                break
            lam *= 10
        if cost_new > cost:  # no step lowers the cost: at a minimum (or stuck)
            converged = True
            break
        T_hat, r, weight, valid, cost, lam = T_new, r_new, weight_new, valid_new, cost_new, max(lam / 10, 1e-9)
        if np.linalg.norm(step) < config.tolerance:
            converged = True
            break
    n = int(valid.sum())
    inliers = int((weight > 0.5).sum())
    # residual variance per channel from the weighted residuals; information scaled to effective points
    sigma2 = float((weight[:, None] * r * r).sum() / max(float(weight.sum()) * r.shape[1] - 6, 1.0))
    information = H / max(sigma2, 1e-12) * (config.effective_points / max(inliers, 1))
    return FeaturemetricResult(T_hat.numpy().copy(), 0.5 * (information + information.T), cost_initial, cost,
                               inliers, n, it, converged)
