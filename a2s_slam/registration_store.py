"""Where registration results live in a workspace, and reading them back.

    WS/registration/poses/<video>.npy      (N, 4, 4) T_world_cam of every stored frame, NaN if unplaced
    WS/registration/keyframes/<video>.npy  (K,) indices (into the stored frames) of the keyframes
    WS/registration/graph.g2o              the whole pose graph (VERTEX_SE3:QUAT / EDGE_SE3:QUAT)
    WS/registration/graph_keys.json        {"<g2o vertex id>": [video, frame index]}
    WS/registration/report.json            edges by type, accepted/rejected, per-video state and reason
    WS/registration/videos.json            {video: {"state": "registered"|"unregistered", "reason": ...,
                                                     "confidence": float, "version": ...,
                                                     "walkthrough": bool}}

World frame: the scene frame (gravity-aligned, z up, floor at z = 0 once the floor is estimated).
The files of a session are written together (``Workspace.write_files``: every one written beside
its old version first, then all renamed, ``videos.json`` last), so a session that fails while
writing leaves the previous session's files as they were.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from a2s_slam import __version__
from a2s_slam.capture.workspace import Workspace
from a2s_slam.errors import A2SError
from a2s_slam.log import log

ROOT = "registration"
# Step caches (odometry, features, verdicts, refinements, the localizer), by the code that wrote them: an
# older version's folder is never read again and can be deleted.
CACHE = f"{ROOT}/cache/{__version__}"


def other_versions_caches(ws: Workspace) -> list[Path]:
    """What ``WS/registration/cache/`` holds besides this version's folder (never read again); logged
    with its size, so that a user can free the space."""
    current = ws.path / CACHE
    old = sorted(p for p in (ws.path / ROOT / "cache").glob("*") if p != current)
    if old:
        size = sum(f.stat().st_size for p in old for f in ([p] if p.is_file() else p.rglob("*")) if f.is_file())
        log.info(f"{ws.path / ROOT / 'cache'}: {len(old)} entries ({size / 2**20:.0f} MiB) from other versions of "
                 f"a2s are not read by this one ({__version__}); delete them to free the space")
    return old


@dataclass
class VideoRegistration:
    name: str
    state: str  # registered | unregistered
    reason: str = ""  # why it is unregistered (no candidates, verification failed, rejected as outlier)
    T_world_cam: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))  # (N, 4, 4), NaN if unplaced
    keyframes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    confidence: float = 0.0
    version: str = ""  # of the ingested video this registration used (StoredVideo.version)
    walkthrough: bool = False  # the video that defines the scene frame


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def save_registration(ws: Workspace, videos: list[VideoRegistration], graph_g2o: str, graph_keys: dict,
                      report: dict) -> None:
    """Write every registration output together (needs the workspace's writer lock)."""
    files = {}
    for v in videos:
        files[f"{ROOT}/poses/{v.name}.npy"] = _npy(np.asarray(v.T_world_cam, dtype=np.float64))
        files[f"{ROOT}/keyframes/{v.name}.npy"] = _npy(np.asarray(v.keyframes, dtype=np.int64))
    files[f"{ROOT}/graph.g2o"] = graph_g2o.encode()
    files[f"{ROOT}/graph_keys.json"] = json.dumps({str(k): list(v) for k, v in graph_keys.items()}).encode()
    files[f"{ROOT}/report.json"] = json.dumps(report, indent=2, default=float).encode()
    index = {v.name: {"state": v.state, "reason": v.reason, "confidence": float(v.confidence),
                      "version": v.version, "walkthrough": v.walkthrough} for v in videos}
    files[f"{ROOT}/videos.json"] = json.dumps(index, indent=2).encode()  # last
    ws.write_files(files)


def load_registration(ws: Workspace) -> dict[str, VideoRegistration]:
    """Every video's registration, by name; raises A2SError when the workspace has none yet."""
    root = ws.path / ROOT
    index_file = root / "videos.json"
    if not index_file.is_file():
        raise A2SError(f"{ws.path}: not registered yet (no {ROOT}/videos.json); run a2s-register --workspace {ws.path}")
    out = {}
    for name, v in json.loads(index_file.read_text()).items():
        out[name] = VideoRegistration(name, v["state"], v.get("reason", ""),
                                      np.load(root / "poses" / f"{name}.npy"),
                                      np.load(root / "keyframes" / f"{name}.npy"), v.get("confidence", 0.0),
                                      v.get("version", ""), v.get("walkthrough", False))
    return out


def graph_files(ws: Workspace) -> tuple[Path, dict[int, tuple[str, int]]]:
    """The g2o file of the pose graph and the map from its vertex ids to (video, frame index)."""
    path = ws.path / ROOT / "graph_keys.json"
    if not path.is_file():
        raise A2SError(f"{ws.path}: no pose graph ({path.name} is missing); run a2s-register first")
    keys = json.loads(path.read_text())
    return ws.path / ROOT / "graph.g2o", {int(k): (v[0], int(v[1])) for k, v in keys.items()}
