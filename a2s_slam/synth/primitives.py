"""Analytic shapes the world is made of: the room (seen from inside), boxes, upright cylinders, ellipsoids.

Every shape lives in its own frame ``T_world`` (shape-to-world, rigid) and is described by ``size``:
room and box: half extents (x, y, z); cylinder (axis = local z): (radius, radius, half height);
ellipsoid: radii (x, y, z). Textures are solid (functions of the local point), so a moved chair
keeps its look and the agent's fur moves with its bones.
"""

from dataclasses import dataclass, field

import numpy as np

KINDS = ("room", "box", "cylinder", "ellipsoid")
PATTERNS = ("room", "noise", "wood", "checker", "paint", "sky", "fur", "cloth")


@dataclass
class Primitive:
    kind: str
    T_world: np.ndarray
    size: np.ndarray
    object_id: int  # instance id: 0 the room, 1 the agent, 2.. the furniture in layout order
    part: int = -1  # bone index for the agent's ellipsoids, -1 otherwise
    albedo: tuple = (0.6, 0.6, 0.6)
    pattern: str = "noise"
    scale: float = 6.0  # texture frequency (1/m)
    seed: int = 0
    emissive: bool = False
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        assert self.kind in KINDS and self.pattern in PATTERNS, (self.kind, self.pattern)
        self.T_world = np.asarray(self.T_world, dtype=np.float64)
        self.size = np.asarray(self.size, dtype=np.float64)

    @property
    def bounding_radius(self) -> float:
        """Radius of a sphere about the shape's origin that contains it."""
        return float(np.linalg.norm(self.size))


def primitive_table(prims: list[Primitive]) -> dict[str, np.ndarray]:
    """The shapes as plain arrays (for the ground-truth file)."""
    return {
        "prim_kind": np.array([p.kind for p in prims]),
        "prim_T_world": np.stack([p.T_world for p in prims]),
        "prim_size": np.stack([p.size for p in prims]),
        "prim_object": np.array([p.object_id for p in prims], dtype=np.int32),
    }
