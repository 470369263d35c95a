"""Neural localizer f_θ: one image -> camera pose in the walkthrough's frame, with an uncertainty.

Trained per scene on the walkthrough (REFERENCE.md "Stage 1"), on the views of localizer_views.py
(its frames plus renders of its fused scan, augmented), over frozen dense features at 1/8 resolution
(``backend``: XFeat's 64-d descriptors, or DINOv2's patch tokens from a local checkpoint). Two heads,
chosen by ``model``:

- ``coordinates`` (default): a per-cell MLP regresses each feature cell's scene coordinates (the world
  point it sees; trained on the views' depth), and RANSAC PnP (poselib) turns them into the pose, as
  scene-coordinate regression does (DSAC*, ACE: Brachmann et al., CVPR 2023, whose frozen-encoder plus
  small-head design this follows). Given the frame's depth, the pose is instead the RANSAC rigid fit
  of the cells' depth points to their coordinates (DSAC*'s RGB-D mode).
  Uncertainty: the Gauss-Newton covariance of the inliers' reprojections (or point residuals).
- ``absolute``: the reference's design, a conv stack regressing rotation (6-D, Gram-Schmidt),
  translation and log σ per block (geodesic + L2 losses, σ regressed to the error).

Either σ is then scaled by a factor calibrated on held-out renders (median true error / predicted σ).

    loc = train_localizer(frames, up, config)  # frames: [(rgb, T_world_cam, depth, K_rgb, K_depth), ...]
    pred = loc.predict(rgbs, Ks)               # pred.T_world_cam, pred.sigma_rot, pred.information, ...
    pred = loc.predict(rgbs, Ks, depths, K_depths)  # fitted to the frames' depth
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Literal

import gtsam
import numpy as np
import open3d as o3d
import poselib
import torch
import torch.nn.functional as F
from pydantic import model_validator
from torch import nn

from a2s_slam.config import StrictModel, config_hash
from a2s_slam.features import CELL, DenseBackend, backend_hash_exclude, dense_maps
from a2s_slam.geometry import project_to_so3, rotation_angle, scale_intrinsics
from a2s_slam.localizer_views import (
    camera_rays,
    cell_centres,
    depth_along_rays,
    resize,
    training_views,
)
from a2s_slam.log import log, progress
from a2s_slam.pointcloud import o3d_cloud, transform


class LocalizerConfig(StrictModel):
    enabled: bool = False  # a2s-register: train on the walkthrough, seed every other video with it
    # "coordinates" (scene coordinates + PnP; 7-Scenes held out: 0.21-0.24 m / 5.3-7.2° over 3 seeds) or
    # "absolute" (pose regression, the reference's design: 0.40 m / 13.5°); bench/bench_localizer.py
    model: Literal["absolute", "coordinates"] = "coordinates"
    # frozen features the heads read: xfeat (64-d) or dinov2 (from dinov2_checkpoint, else the torch hub
    # cache's dinov2_vits14_pretrain.pth; never downloaded)
    backend: DenseBackend = "xfeat"
    dinov2_checkpoint: str | None = None
    width: int = 256  # image width the localizer sees (height keeps the aspect, a multiple of 32)
    max_frames: int = 300  # walkthrough frames used as training views (evenly spaced; 300: about 10 min)
    renders: int = 1000  # rendered training views of the fused scan
    calibration_renders: int = 50  # further renders, held out, that calibrate the uncertainty
    near_keyframes: float = 0.7  # share of render positions near a walkthrough camera (the rest: their box)
    position_sigma: float = 0.5  # m, N(0, σ) around a walkthrough camera (0.25: 7-Scenes held out worse, BENCHMARKS.md)
    elevation_deg: float = 45.0
    azimuth_deg: float = 180.0
    roll_deg: float = 30.0
    min_coverage: float = 0.7  # a render needs this share of its pixels to hit the scan
    min_median_depth: float = 0.4  # m; closer renders are inside or against the scan
    tsdf_voxel: float = 0.02  # m
    max_tsdf_resolution: int = 320  # voxels a side at most (320^3 voxels take about 0.6 GB)
    tsdf_frames: int = 150  # every len(frames) // tsdf_frames-th walkthrough frame is fused into the scan
    max_depth: float = 5.0  # m, fused depth
    copies: int = 2  # augmented copies of every view
    cell_dropout: float = 0.2  # absolute model, training: each feature cell zeroed with this probability
    head_width: int = 128  # coordinates model: channels of its convolutions (its 1x1 layers: twice this)
    epochs: int = 20
    batch_size: int = 32
    # coordinates model: each training step sees one random window of this many cells (rows, columns;
    # at most the map) of its views' feature maps instead of the whole map (24 x 32 at width 256): as
    # many steps, each cheaper; None = the whole map
    train_window: tuple[int, int] | None = (16, 24)
    lr: float = 4e-3  # AdamW, one-cycle to this peak: chosen on the 7-Scenes validation split (1e-3 until 2026-12-25)
    weight_decay: float = 1e-4
    # at the localizer's size (a feature cell is 8 px); 10 chosen on a validation split (BENCHMARKS.md)
    pnp_reprojection_px: float = 10.0
    min_pnp_inliers: int = 30  # fewer: no pose (the frame gets no prior); PnP and rigid alike
    # coordinates model, where the frame's depth is given: the pose is the rigid motion that takes the
    # cells' depth points onto their predicted coordinates (RANSAC, 3 points); no pose where too few
    # cells agree with the depth; PnP where too few cells have depth. The inlier distance is DSAC*'s
    # RGB-D default (Brachmann & Rother, TPAMI 2021)
    use_depth: bool = True
    rigid_inlier_m: float = 0.1
    seed: int = 0
    # training arithmetic of the heads' convolutions (channels-last either way): bfloat16 (7-Scenes, AMX:
    # epochs 2.9x faster than float32, about 2 cm worse from the image, level with depth) or float32;
    # auto = bfloat16 where the CPU has bf16 instructions (/proc/cpuinfo). Predictions are float32.
    precision: Literal["auto", "float32", "bfloat16"] = "auto"
    torch_threads: int = 2
    prior_sigma_floor_m: float = 0.05  # a prior's std dev is at least this ...
    prior_sigma_floor_deg: float = 2.0  # ... and this, however certain the localizer is

    @model_validator(mode="after")
    def _window_of_cells(self):
        if self.train_window is not None and min(self.train_window) < 1:
            raise ValueError(f"train_window {list(self.train_window)}: at least one cell each way (or null)")
        return self

    def training_hash(self) -> str:
        """What a trained localizer is cached under: every field but ``NOT_TRAINED`` (each counts at
        its default, so caches made before a key joined the list stay valid) and ``precision`` as it
        resolves on this CPU (and see features.backend_hash_exclude)."""
        defaults = {k: type(self).model_fields[k].default for k in NOT_TRAINED}
        return config_hash(self.model_copy(update={**defaults, "precision": training_precision(self)}),
                           backend_hash_exclude(self.backend))


# Keys a trained localizer does not depend on: ``use_depth`` chooses how it solves for poses (both of its
# calibrations are made in training), ``torch_threads`` how fast it trains, the prior floors shape only
# the priors it gives (a cached localizer takes them from the current config)
NOT_TRAINED = ("use_depth", "torch_threads", "prior_sigma_floor_m", "prior_sigma_floor_deg")


@dataclass
class Prediction:
    T_world_cam: np.ndarray  # (N, 4, 4); NaN where no pose was found
    sigma_rot: np.ndarray  # (N,) rad: expected rotation error (norm)
    sigma_trans: np.ndarray  # (N,) m: expected translation error (norm)
    information: np.ndarray  # (N, 6, 6) GTSAM order (rotation, translation), right perturbation; 0 if none
    inliers: np.ndarray  # (N,) PnP or rigid-fit inliers (-1 for the absolute model)
    depth_fit: np.ndarray  # (N,) bool: the pose was fitted to the frame's depth (else PnP or regression)


def training_precision(config: LocalizerConfig) -> str:
    """``precision`` resolved: auto is bfloat16 where the CPU has bf16 instructions, else float32
    (emulated bf16 would be slower than float32)."""
    if config.precision != "auto":
        return config.precision
    return "bfloat16" if _cpu_has_bf16() else "float32"


@lru_cache(maxsize=1)
def _cpu_has_bf16() -> bool:
    try:
        flags = set(Path("/proc/cpuinfo").read_text().split())
    except OSError:
        return False
    return bool({"amx_bf16", "avx512_bf16"} & flags)


# ---- frozen features and the two heads ------------------------------------------------------------
def frozen_features(rgbs: np.ndarray, config: LocalizerConfig) -> torch.Tensor:
    """The backend's L2-normalised dense features (N, C, h/8, w/8), float16, of (N, h, w, 3) uint8 images."""
    torch.set_num_threads(config.torch_threads)
    return torch.cat([dense_maps(torch.from_numpy(np.ascontiguousarray(rgbs[i:i + 32])).permute(0, 3, 1, 2)
                                 .float() / 255, config.backend, config.dinov2_checkpoint).half()
                      for i in range(0, len(rgbs), 32)])


def make_head(config: LocalizerConfig, channels: int) -> nn.Module:
    return CoordinateHead(config.head_width, channels) if config.model == "coordinates" else PoseHead(channels)


class CoordinateHead(nn.Module):
    """Dense features -> scene coordinates per cell (normalised: world = centre + scale * output).
    Three 3x3 convolutions (dilated 1, 2, 4: a receptive field of 15 cells = 120 px) give each cell
    its context; 1x1 layers regress the coordinates."""

    def __init__(self, width: int = 128, channels: int = 64):
        super().__init__()
        layers, c = [], channels
        for d in (1, 2, 4):
            layers += [nn.Conv2d(c, width, 3, 1, d, dilation=d), nn.ReLU(inplace=True)]
            c = width
        self.context_layers = len(layers)  # the 3x3 part (bfloat16 in training); the 1x1 part after it
        layers += [nn.Conv2d(width, 2 * width, 1), nn.ReLU(inplace=True), nn.Conv2d(2 * width, 2 * width, 1),
                   nn.ReLU(inplace=True), nn.Conv2d(2 * width, 3, 1)]
        self.net = nn.Sequential(*layers)
        self.bf16 = False  # training sets it: the 3x3 convolutions (most of the arithmetic) in bfloat16

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            context = self.net[:self.context_layers](f)
        return self.net[self.context_layers:](context.float()).permute(0, 2, 3, 1)  # (N, h, w, 3), float32


def _block(c_in: int, c_out: int, stride: int) -> nn.Module:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class PoseHead(nn.Module):
    """Dense features -> rotation, translation (normalised), log σ_rot, log σ_trans (normalised)."""

    def __init__(self, channels: int = 64):
        super().__init__()
        self.convs = nn.Sequential(_block(channels, 96, 2), _block(96, 128, 1),
                                   _block(128, 128, 2), _block(128, 128, 1),
                                   nn.AdaptiveAvgPool2d((3, 4)), nn.Flatten())
        self.fc = nn.Sequential(nn.Linear(128 * 12, 256), nn.ReLU(inplace=True), nn.Dropout(0.2), nn.Linear(256, 11))
        self.bf16 = False  # training sets it: the convolutions in bfloat16

    def forward(self, f: torch.Tensor):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            x = self.convs(f)
        y = self.fc(x.float())
        return rotation_from_6d(y[:, :6]), y[:, 6:9], y[:, 9], y[:, 10]


def rotation_from_6d(x: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (N, 3, 3) from two 3-vectors by Gram-Schmidt (Zhou et al., CVPR 2019)."""
    a = F.normalize(x[:, :3], dim=1)
    b = F.normalize(x[:, 3:] - (a * x[:, 3:]).sum(1, keepdim=True) * a, dim=1)
    return torch.stack([a, b, torch.cross(a, b, dim=1)], 2)


def geodesic(R: torch.Tensor, R_true: torch.Tensor) -> torch.Tensor:
    c = ((R.transpose(1, 2) @ R_true).diagonal(dim1=1, dim2=2).sum(1) - 1) / 2
    return torch.acos(c.clamp(-1 + 1e-6, 1 - 1e-6))


# ---- pose from scene coordinates ------------------------------------------------------------------
def _project(T_world_cam: np.ndarray, K: np.ndarray, X: np.ndarray) -> np.ndarray:
    Xc = (X - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
    return Xc[:, :2] / Xc[:, 2:3] * [K[0, 0], K[1, 1]] + K[:2, 2]


def pnp_covariance(T_world_cam: np.ndarray, K: np.ndarray, x: np.ndarray, X: np.ndarray) -> np.ndarray:
    """6x6 Gauss-Newton covariance (GTSAM order, right perturbation of T_world_cam) of a PnP pose from
    its inliers, the pixel noise estimated from their residuals; numerical Jacobian."""
    p0 = _project(T_world_cam, K, X)
    J = np.zeros((2 * len(x), 6))
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = 1e-6
        J[:, k] = ((_project(T_world_cam @ gtsam.Pose3.Expmap(xi).matrix(), K, X) - p0) / 1e-6).ravel()
    sigma2 = float(((p0 - x) ** 2).sum() / max(2 * len(x) - 6, 1))
    return sigma2 * np.linalg.pinv(J.T @ J)


def pose_from_coordinates(coords: np.ndarray, K: np.ndarray, size, config: LocalizerConfig):
    """(T_world_cam or None, covariance, inliers) from one image's (h, w, 3) predicted coordinates."""
    x = cell_centres(size).reshape(-1, 2)
    X = coords.reshape(-1, 3).astype(np.float64)
    camera = {"model": "PINHOLE", "width": size[0], "height": size[1], "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
    pose, info = poselib.estimate_absolute_pose(x, X, camera, {"max_reproj_error": config.pnp_reprojection_px,
                                                               "seed": config.seed})
    n = int(info["num_inliers"])
    if n < config.min_pnp_inliers:
        return None, None, n
    T_cam_world = np.eye(4)
    T_cam_world[:3, :3], T_cam_world[:3, 3] = pose.R, pose.t
    T = np.linalg.inv(T_cam_world)
    keep = np.asarray(info["inliers"], bool)
    return T, pnp_covariance(T, K, x[keep], X[keep]), n


def kabsch(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """The rigid T (4x4) minimising sum |T P - X|^2 (Umeyama without scale)."""
    mp, mx = P.mean(0), X.mean(0)
    T = np.eye(4)
    T[:3, :3] = project_to_so3((X - mx).T @ (P - mp))
    T[:3, 3] = mx - T[:3, :3] @ mp
    return T


def rigid_covariance(T_world_cam: np.ndarray, P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """6x6 Gauss-Newton covariance (GTSAM order, right perturbation) of T_world_cam fitted to the
    point pairs T P ~ X, the noise estimated from their residuals: d(T exp(ξ) P) = R (ω x P + v)."""
    R = T_world_cam[:3, :3]
    r = transform(T_world_cam, P) - X
    J = np.zeros((len(P), 3, 6))
    J[:, :, 3:] = R
    J[:, :, :3] = -R @ np.cross(np.eye(3)[None], P[:, None, :])  # R [P]x^T = -R [P]x
    sigma2 = float((r**2).sum() / max(3 * len(P) - 6, 1))
    return sigma2 * np.linalg.pinv(np.einsum("nki,nkj->ij", J, J))


def pose_from_depth_coordinates(coords: np.ndarray, rays: np.ndarray, z: np.ndarray, config: LocalizerConfig):
    """(T_world_cam or None, covariance, inliers) from one image's (h, w, 3) predicted coordinates and
    the depth ``z`` (h, w; 0 where unknown) along its cells' rays (h, w, 3, z = 1): RANSAC over
    3-point rigid fits (Open3D), then least squares on the inliers, twice."""
    ok = (z > 0).ravel()
    P = (rays * z[..., None]).reshape(-1, 3)[ok]
    X = coords.reshape(-1, 3).astype(np.float64)[ok]
    if len(P) < max(config.min_pnp_inliers, 3):
        return None, None, len(P)
    o3d.utility.random.seed(config.seed)
    pair = o3d.utility.Vector2iVector(np.repeat(np.arange(len(P))[:, None], 2, 1))
    res = o3d.pipelines.registration.registration_ransac_based_on_correspondence(
        o3d_cloud(P), o3d_cloud(X), pair, config.rigid_inlier_m,
        o3d.pipelines.registration.TransformationEstimationPointToPoint(False), 3, [],
        o3d.pipelines.registration.RANSACConvergenceCriteria(2000, 0.999))
    T = np.asarray(res.transformation)
    for _ in range(2):
        keep = np.linalg.norm(transform(T, P) - X, axis=1) < config.rigid_inlier_m
        if keep.sum() < max(config.min_pnp_inliers, 3):
            return None, None, int(keep.sum())
        T = kabsch(P[keep], X[keep])
    keep = np.linalg.norm(transform(T, P) - X, axis=1) < config.rigid_inlier_m
    return T, rigid_covariance(T, P[keep], X[keep]), int(keep.sum())


# ---- the trained localizer ------------------------------------------------------------------------
@dataclass
class Localizer:
    config: LocalizerConfig
    head: nn.Module
    centre: np.ndarray  # normalisation: world = centre + scale * output
    scale: float
    size: tuple[int, int]  # (w, h) of its input images
    inflation: float  # true error / predicted σ, calibrated on held-out renders (σ is multiplied by it)
    stats: dict
    inflation_depth: float = 1.0  # the same for poses fitted to depth

    @property
    def channels(self) -> int:
        """Channels of the dense features its head reads (XFeat 64, DINOv2 ViT-S/14 384)."""
        return next(self.head.parameters()).shape[1]

    def predict(self, rgbs: list[np.ndarray], Ks: list[np.ndarray], depths: list[np.ndarray] | None = None,
                K_depths: list[np.ndarray] | None = None) -> Prediction:
        """Poses of images ``rgbs`` (any size) with intrinsics ``Ks`` (3x3 each, at their own size).
        With ``depths`` (metres, 0 = none) and their intrinsics ``K_depths``, the coordinates model
        fits its pose to the depth (``use_depth``; PnP where too few cells have depth, no pose where
        too few agree with it); the absolute model reads images only."""
        feats = frozen_features(np.stack([resize(im, self.size) for im in rgbs]), self.config)
        Ks = [scale_intrinsics(K, (im.shape[1], im.shape[0]), self.size) for im, K in zip(rgbs, Ks)]
        n = len(rgbs)
        T, info = np.full((n, 4, 4), np.nan), np.zeros((n, 6, 6))
        sr, st, inl = np.full(n, np.inf), np.full(n, np.inf), np.full(n, -1)
        self.head.eval()
        with torch.no_grad():
            out = [self.head(feats[i:i + 64].float()) for i in range(0, n, 64)]
        floor = np.array([np.radians(self.config.prior_sigma_floor_deg)] * 3 + [self.config.prior_sigma_floor_m] * 3)
        if self.config.model == "absolute":
            R, t, lr, lt = (torch.cat(o) for o in zip(*out))
            T = np.tile(np.eye(4), (n, 1, 1))
            T[:, :3, :3] = R.double().numpy()
            T[:, :3, 3] = self.centre + self.scale * t.double().numpy()
            sr = np.exp(lr.double().numpy()) * self.inflation
            st = np.exp(lt.double().numpy()) * self.scale * self.inflation
            for i in range(n):
                sd = np.maximum(np.repeat([sr[i], st[i]], 3) / np.sqrt(3), floor)
                info[i] = np.diag(1 / sd**2)
            return Prediction(T, sr, st, info, inl, np.zeros(n, bool))
        coords = (self.centre + self.scale * torch.cat(out).double().numpy())
        fitted = np.zeros(n, bool)
        for i in range(n):
            if depths is not None and self.config.use_depth:
                rays = camera_rays(Ks[i], self.size)[CELL // 2::CELL, CELL // 2::CELL]
                z = depth_along_rays(rays, depths[i], K_depths[i])
                fitted[i] = (z > 0).sum() >= self.config.min_pnp_inliers
            if fitted[i]:  # depth that disagrees with the coordinates gives no pose, not a PnP one
                Ti, cov, inl[i] = pose_from_depth_coordinates(coords[i], rays, z, self.config)
            else:
                Ti, cov, inl[i] = pose_from_coordinates(coords[i], Ks[i], self.size, self.config)
            if Ti is None:
                fitted[i] = False
                continue
            cov = cov * (self.inflation_depth if fitted[i] else self.inflation)**2
            T[i], sr[i], st[i] = Ti, np.sqrt(np.trace(cov[:3, :3])), np.sqrt(np.trace(cov[3:, 3:]))
            # floor the std devs (the GN covariance is optimistic about correlated errors) in its eigenbasis
            w, V = np.linalg.eigh(cov + np.diag(floor**2))
            info[i] = V @ np.diag(1 / w) @ V.T
        return Prediction(T, sr, st, info, inl, fitted)

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        torch.save({"config": self.config.model_dump(), "head": self.head.state_dict(), "centre": self.centre,
                    "scale": self.scale, "size": self.size, "inflation": self.inflation, "stats": self.stats,
                    "inflation_depth": self.inflation_depth, "channels": self.channels}, buf)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "Localizer":
        d = torch.load(io.BytesIO(data), weights_only=False)
        config = LocalizerConfig(**d["config"])
        head = make_head(config, d.get("channels", 64))  # localizers saved before DINOv2: XFeat's 64
        head.load_state_dict(d["head"])
        return cls(config, head.eval(), d["centre"], d["scale"], tuple(d["size"]), d["inflation"], d["stats"],
                   d["inflation_depth"])


def evenly_spaced(n: int, m: int) -> np.ndarray:
    """Indices of at most ``m`` of ``n`` items, evenly spaced, the first and the last included."""
    return np.unique(np.linspace(0, n - 1, min(n, m)).round().astype(int))


def train_localizer(frames: list, up: np.ndarray, config: LocalizerConfig) -> Localizer:
    """Train f_θ on the walkthrough ``frames`` = [(rgb, T_world_cam, depth, K_rgb, K_depth), ...]
    (at most ``max_frames``, evenly spaced, are used); ``up``: the world's up direction."""
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.torch_threads)
    t0 = time.perf_counter()
    frames = [frames[i] for i in evenly_spaced(len(frames), config.max_frames)]
    up = np.asarray(up, float) / np.linalg.norm(up)
    images, poses, coords, stats, (cal_images, cal_poses, cal_coords) = training_views(
        frames, up, config.model_copy(update={"renders": config.renders + config.calibration_renders}),
        held=config.calibration_renders)
    feats = frozen_features(images, config)
    size = (images.shape[2], images.shape[1])
    stats["seconds_features"] = time.perf_counter() - t0 - stats["seconds_views"]
    centres = poses[:, :3, 3]
    centre = centres.mean(0)
    scale = float(np.sqrt(((centres - centre) ** 2).sum(1).mean()) + 1e-6)
    precision = training_precision(config)
    head = make_head(config, feats.shape[1]).to(memory_format=torch.channels_last)
    head.bf16 = precision == "bfloat16"
    step = _coordinate_step(coords, centre, scale) if config.model == "coordinates" else \
        _pose_step(poses, centre, scale, config)
    opt = torch.optim.AdamW(head.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    batches = (len(images) + config.batch_size - 1) // config.batch_size
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=config.epochs * batches)
    gen = torch.Generator().manual_seed(config.seed)
    window = config.train_window if config.model == "coordinates" else None  # the absolute model: whole maps
    t1 = time.perf_counter()
    with progress() as bar:
        task = bar.add_task("training the localizer", total=config.epochs)
        for _ in range(config.epochs):
            head.train()
            for idx in torch.randperm(len(images), generator=gen).split(config.batch_size):
                rows, cols = _window(feats.shape[2:], window, gen)
                f = feats[idx][:, :, rows, cols].float().contiguous(memory_format=torch.channels_last)
                loss = step(head, f, idx, gen, (rows, cols))
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
            bar.advance(task)
    stats |= {"seconds_training": time.perf_counter() - t1, "final_loss": float(loss.detach()),
              "precision": precision}
    head.bf16 = False  # predicts in float32
    head = head.to(memory_format=torch.contiguous_format)
    loc = Localizer(config, head.eval(), centre, scale, size, 1.0, stats)
    if len(cal_images):  # renders never trained on, unaugmented
        K = scale_intrinsics(frames[0][3], (frames[0][0].shape[1], frames[0][0].shape[0]), size)
        loc.inflation = _calibrate(loc, cal_images, cal_poses, K)
        if config.model == "coordinates":
            loc.inflation_depth = _calibrate(loc, cal_images, cal_poses, K, cal_coords)
    stats |= {"seconds_total": time.perf_counter() - t0, "inflation": loc.inflation,
              "inflation_depth": loc.inflation_depth}
    log.info("localizer (%s): %d frames + %d renders, trained in %.0f s", config.model, stats["frames"],
             stats["renders"], stats["seconds_total"])
    return loc


def _window(shape, window: tuple[int, int] | None, gen: torch.Generator) -> tuple[slice, slice]:
    """A random window of ``window`` cells (each way at most the map) in a map of ``shape`` (rows,
    columns); the whole map if None."""
    if window is None:
        return slice(None), slice(None)
    (H, W), (h, w) = shape, (min(window[0], shape[0]), min(window[1], shape[1]))
    y0, x0 = (int(torch.randint(0, n - m + 1, (1,), generator=gen)) for n, m in ((H, h), (W, w)))
    return slice(y0, y0 + h), slice(x0, x0 + w)


def _coordinate_step(coords: np.ndarray, centre: np.ndarray, scale: float):
    target = torch.from_numpy((coords - centre) / scale).float()

    def step(head, f, idx, gen, window):
        pred, y = head(f), target[idx][:, window[0], window[1]]
        ok = torch.isfinite(y).all(-1)
        return (pred[ok] - y[ok]).norm(dim=-1).mean() * scale  # mean distance in metres (DSAC*'s init loss)
    return step


def _pose_step(poses: np.ndarray, centre: np.ndarray, scale: float, config: LocalizerConfig):
    R_true = torch.from_numpy(poses[:, :3, :3]).float()
    t_true = torch.from_numpy((poses[:, :3, 3] - centre) / scale).float()

    def step(head, f, idx, gen, window):
        f = f * (torch.rand(f.shape[0], 1, *f.shape[2:], generator=gen) > config.cell_dropout)
        R, t, lr, lt = head(f)
        e_rot, e_trans = geodesic(R, R_true[idx]), (t - t_true[idx]).norm(dim=1)
        unc = (lr - torch.log(e_rot.detach() + 1e-3)).abs() + (lt - torch.log(e_trans.detach() + 1e-3)).abs()
        return (e_rot + e_trans * scale + 0.1 * unc).mean()
    return step


def _calibrate(loc: Localizer, images: np.ndarray, poses: np.ndarray, K: np.ndarray,
               coords: np.ndarray | None = None) -> float:
    """Median over held-out views of (true error / predicted σ), rotation and translation together.
    With the views' cell ``coords``, poses are fitted to their depth (one depth pixel per cell)."""
    depths = K_cells = None
    if coords is not None:  # calibrated whether or not this config uses depth (the same model may)
        loc = replace(loc, config=loc.config.model_copy(update={"use_depth": True}))
        depths = [np.nan_to_num(transform(np.linalg.inv(T), X.reshape(-1, 3))[:, 2].reshape(X.shape[:2]))
                  for T, X in zip(poses, coords)]
        K_cells = [scale_intrinsics(K, (images.shape[2], images.shape[1]), depths[0].shape[::-1])] * len(images)
    pred = loc.predict(list(images), [K] * len(images), depths, K_cells)
    ratios = []
    for i, T in enumerate(pred.T_world_cam):
        if np.isfinite(T).all() and pred.depth_fit[i] == (coords is not None):
            E = np.linalg.inv(poses[i]) @ T
            ratios += [np.linalg.norm(E[:3, 3]) / pred.sigma_trans[i], rotation_angle(E[:3, :3]) / pred.sigma_rot[i]]
    return float(max(np.median(ratios), 1.0)) if ratios else 1.0
