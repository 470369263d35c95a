"""The localizer's training views: the walkthrough's frames and renders of its fused scan.

Every view is an image at the localizer's size, its ``T_world_cam`` and the world point each pixel
sees (its scene coordinates; NaN where there is no depth). Augmentation crops the image and its
coordinates together, so both the pose and the coordinates stay true labels (a crop keeps the pose
but changes the apparent intrinsics; the coordinate targets follow it exactly).
"""

from __future__ import annotations

import time

import numpy as np
import open3d as o3d
import torch
import torch.nn.functional as F

from a2s_slam.errors import A2SError
from a2s_slam.features import CELL, dense_size
from a2s_slam.geometry import scale_intrinsics
from a2s_slam.log import progress
from a2s_slam.pointcloud import points_from_depth, transform


def resize(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    x = torch.from_numpy(np.array(rgb)).permute(2, 0, 1)[None].float()
    x = F.interpolate(x, size=(size[1], size[0]), mode="bilinear", antialias=True, align_corners=False)
    return x[0].permute(1, 2, 0).round().clamp(0, 255).byte().numpy()


def camera_rays(K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w, 3) camera-frame directions with z = 1 of every pixel (pixel centres at integers)."""
    v, u = np.mgrid[0:size[1], 0:size[0]]
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)


def depth_along_rays(rays: np.ndarray, depth: np.ndarray, K_depth: np.ndarray) -> np.ndarray:
    """Depth (camera z) where each z = 1 ray meets the depth image (nearest pixel; 0 outside)."""
    u = np.round(rays[..., 0] * K_depth[0, 0] + K_depth[0, 2]).astype(int)
    v = np.round(rays[..., 1] * K_depth[1, 1] + K_depth[1, 2]).astype(int)
    inside = (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    z = np.zeros(rays.shape[:2], np.float32)
    z[inside] = depth[v[inside], u[inside]]
    return z


def colour_on_depth_grid(rgb: np.ndarray, K_rgb: np.ndarray, depth_shape, K_depth: np.ndarray) -> np.ndarray:
    """The colour seen along each depth pixel's ray (nearest RGB pixel; same optical centre)."""
    rays = camera_rays(K_depth, (depth_shape[1], depth_shape[0]))
    cu = np.clip(np.round(K_rgb[0, 0] * rays[..., 0] + K_rgb[0, 2]), 0, rgb.shape[1] - 1).astype(int)
    cv = np.clip(np.round(K_rgb[1, 1] * rays[..., 1] + K_rgb[1, 2]), 0, rgb.shape[0] - 1).astype(int)
    return np.ascontiguousarray(rgb[cv, cu])


def scene_coordinates(T_world_cam: np.ndarray, rays: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(h, w, 3) float32 world points seen along ``rays`` at depth ``z``; NaN where z = 0."""
    X = transform(T_world_cam, (rays * z[..., None]).reshape(-1, 3)).reshape(rays.shape).astype(np.float32)
    X[z <= 0] = np.nan
    return X


def fuse_scan(frames: list, max_depth: float, voxel: float, max_resolution: int) -> o3d.geometry.TriangleMesh:
    """TSDF mesh with vertex colours of (rgb, T_world_cam, depth, K_rgb, K_depth) frames. A uniform
    volume over the frames' points (Open3D 0.20's ScalableTSDFVolume integrates nothing on this CPU
    build), its voxel ``voxel`` or coarser (1.5 depth pixels at the median depth, at most
    ``max_resolution`` voxels a side)."""
    pts = np.concatenate([transform(T, points_from_depth(depth, K_d, 8, 0.1, max_depth))
                          for _, T, depth, _, K_d in frames])
    if len(pts) == 0:
        raise A2SError(f"localizer: the walkthrough has no valid depth within {max_depth} m to fuse into a scan")
    lo, hi = np.percentile(pts, 0.5, 0) - 0.1, np.percentile(pts, 99.5, 0) + 0.1
    length = float((hi - lo).max())
    # a voxel smaller than 1.5 depth pixels at the median depth leaves holes between the pixels' rays
    z = np.concatenate([d[d > 0][::16] for _, _, d, _, _ in frames])
    voxel = max(voxel, 1.5 * float(np.median(z)) / frames[0][4][0, 0])
    resolution = int(min(max_resolution, np.ceil(length / voxel)))
    volume = o3d.pipelines.integration.UniformTSDFVolume(
        length=length, resolution=resolution, sdf_trunc=4 * length / resolution,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8, origin=lo.reshape(3, 1))
    for rgb, T, depth, K_rgb, K_depth in frames:
        h, w = depth.shape
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(colour_on_depth_grid(rgb, K_rgb, depth.shape, K_depth)),
            o3d.geometry.Image(np.ascontiguousarray(depth, np.float32)), depth_scale=1.0, depth_trunc=max_depth,
            convert_rgb_to_intensity=False)
        intr = o3d.camera.PinholeCameraIntrinsic(w, h, K_depth[0, 0], K_depth[1, 1], K_depth[0, 2], K_depth[1, 2])
        volume.integrate(rgbd, intr, np.linalg.inv(T))
    mesh = volume.extract_triangle_mesh()
    if len(mesh.triangles) == 0:
        raise A2SError("localizer: the walkthrough's depth fused into an empty scan; check its depth images")
    return mesh


class ScanRenderer:
    """Ray casts a coloured mesh (Open3D RaycastingScene, CPU): colour by barycentric interpolation."""

    def __init__(self, mesh: o3d.geometry.TriangleMesh):
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        self.triangles = np.asarray(mesh.triangles)
        self.colours = np.asarray(mesh.vertex_colors, np.float32)

    def render(self, T_world_cam: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 (h, w, 3), depth (h, w), 0 where nothing is hit)."""
        w, h = size
        d = camera_rays(K, size) @ T_world_cam[:3, :3].T
        o = np.broadcast_to(T_world_cam[:3, 3], d.shape)
        hit = self.scene.cast_rays(o3d.core.Tensor(np.concatenate([o, d], -1).reshape(-1, 6).astype(np.float32)))
        t = hit["t_hit"].numpy()
        ok = np.isfinite(t)
        bary = hit["primitive_uvs"].numpy()[ok]
        c = self.colours[self.triangles[hit["primitive_ids"].numpy()[ok]]]  # (n, 3 vertices, 3)
        rgb = np.zeros((h * w, 3), np.float32)
        rgb[ok] = (1 - bary.sum(1, keepdims=True)) * c[:, 0] + bary[:, :1] * c[:, 1] + bary[:, 1:] * c[:, 2]
        depth = np.where(ok, t, 0.0).reshape(h, w).astype(np.float32)  # rays have camera z = 1: t is the depth
        return (rgb.reshape(h, w, 3) * 255).round().clip(0, 255).astype(np.uint8), depth


def look_rotation(forward: np.ndarray, up: np.ndarray, roll: float) -> np.ndarray:
    """R_world_cam (OpenCV axes) looking along ``forward`` with the image's top towards ``up``, then
    rolled by ``roll`` radians about the optical axis."""
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    return np.stack([x, y, z], 1) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def sample_camera(centres: np.ndarray, up: np.ndarray, rng: np.random.Generator, config) -> np.ndarray:
    """A random T_world_cam: near a walkthrough camera or uniform in their box; random look direction
    (azimuth, elevation and roll uniform within the configured ranges, relative to ``up``)."""
    if rng.random() < config.near_keyframes:
        p = centres[rng.integers(len(centres))] + rng.normal(0, config.position_sigma, 3)
    else:
        p = rng.uniform(centres.min(0) - config.position_sigma, centres.max(0) + config.position_sigma)
    e1 = np.cross(up, [1.0, 0, 0] if abs(up[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    az, el, roll = np.radians(rng.uniform(-1, 1, 3) * [config.azimuth_deg, config.elevation_deg, config.roll_deg])
    forward = np.cos(el) * (np.cos(az) * e1 + np.sin(az) * e2) + np.sin(el) * up
    T = np.eye(4)
    T[:3, :3] = look_rotation(forward, up, roll)
    T[:3, 3] = p
    return T


def augment(rgb: np.ndarray, coords: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Colour jitter (saturation, contrast, brightness, white balance, gamma), a crop of 80-100 %
    resized back (coordinates by nearest pixel), and up to three occluder boxes of random colour
    (their coordinates NaN: they are not the scene)."""
    h, w = rgb.shape[:2]
    x = rgb.astype(np.float32) / 255
    grey = x.mean(2, keepdims=True)
    x = grey + (x - grey) * rng.uniform(0.6, 1.4)
    x = x.mean() + (x - x.mean()) * rng.uniform(0.7, 1.3)
    x = np.clip(x * rng.uniform(0.6, 1.4) * rng.uniform(0.9, 1.1, 3), 0, 1) ** rng.uniform(0.7, 1.4)
    s = rng.uniform(0.8, 1.0)
    ch, cw = int(h * s), int(w * s)
    r0, c0 = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
    out = resize((x[r0:r0 + ch, c0:c0 + cw] * 255).round().astype(np.uint8), (w, h))
    rows = r0 + np.minimum(((np.arange(h) + 0.5) * ch / h).astype(int), ch - 1)
    cols = c0 + np.minimum(((np.arange(w) + 0.5) * cw / w).astype(int), cw - 1)
    coords = coords[rows][:, cols].copy()
    for _ in range(rng.integers(0, 4)):
        bh, bw = int(h * rng.uniform(0.1, 0.35)), int(w * rng.uniform(0.1, 0.35))
        r, c = rng.integers(0, h - bh), rng.integers(0, w - bw)
        out[r:r + bh, c:c + bw] = rng.integers(0, 256, 3)
        coords[r:r + bh, c:c + bw] = np.nan
    return out, coords


def cell_centres(size: tuple[int, int]) -> np.ndarray:
    """(h/8, w/8, 2) pixel (x, y) of each feature cell's centre."""
    v, u = np.mgrid[0:size[1] // CELL, 0:size[0] // CELL]
    return (np.stack([u, v], -1) * CELL + CELL // 2).astype(np.float64)  # where training reads its target


def training_views(frames: list, up: np.ndarray, config,
                   held: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict, tuple]:
    """(images (N, h, w, 3) uint8 at the localizer's size, T_world_cam (N, 4, 4), cell coordinates
    (N, h/8, w/8, 3) float32 with NaN where unknown, stats, held views): the frames, then renders of
    their fused scan from sampled cameras, every view ``copies`` times augmented; the last ``held``
    renders (at most half of them) are kept apart and not augmented (images, poses, coordinates:
    calibration views, seen through the camera's own intrinsics, which a crop would change)."""
    rng = np.random.default_rng(config.seed)
    rgb0, _, _, K_rgb, _ = frames[0]
    size = dense_size(rgb0.shape[1], rgb0.shape[0], config.width)
    K = scale_intrinsics(K_rgb, (rgb0.shape[1], rgb0.shape[0]), size)
    rays = camera_rays(K, size)
    small = (size[0] // 4, size[1] // 4)
    K_small = scale_intrinsics(K, size, small)
    t0 = time.perf_counter()
    step = max(1, len(frames) // config.tsdf_frames)
    renderer = ScanRenderer(fuse_scan(frames[::step], config.max_depth, config.tsdf_voxel, config.max_tsdf_resolution))
    t_fuse = time.perf_counter() - t0
    views = [(resize(rgb, size), T, scene_coordinates(T, rays, depth_along_rays(rays, depth, K_d)))
             for rgb, T, depth, _, K_d in frames]
    centres = np.stack([f[1][:3, 3] for f in frames])
    tries = 0
    with progress() as bar:
        task = bar.add_task("rendering localizer training views", total=config.renders)
        while len(views) < len(frames) + config.renders and tries < 20 * config.renders:
            tries += 1
            T = sample_camera(centres, up, rng, config)
            _, depth = renderer.render(T, K_small, small)  # most samples fail the gates: test them small
            hit = depth > 0
            if hit.mean() < config.min_coverage or np.median(depth[hit]) < config.min_median_depth:
                continue
            rgb, depth = renderer.render(T, K, size)
            views.append((rgb, T, scene_coordinates(T, rays, depth)))
            bar.advance(task)
    n_renders = len(views) - len(frames)
    held = min(held, n_renders // 2)
    views, apart = views[:len(views) - held], views[len(views) - held:]
    c = CELL // 2
    images, poses, coords = [], [], []
    for _ in range(config.copies):
        for rgb, T, X in views:
            im, Xa = augment(rgb, X, rng)
            images.append(im)
            poses.append(T)
            coords.append(Xa[c::CELL, c::CELL])
    stats = {"frames": len(frames), "renders": n_renders - held, "held_renders": held, "render_tries": tries,
             "views": len(images), "seconds_fuse": t_fuse, "seconds_views": time.perf_counter() - t0}
    calibration = tuple(np.stack(a) if apart else np.zeros((0,)) for a in
                        ([v[0] for v in apart], [v[1] for v in apart], [v[2][c::CELL, c::CELL] for v in apart]))
    return np.stack(images), np.stack(poses), np.stack(coords), stats, calibration
