"""The home: a room with furniture made of textured primitives, its places of interest, the
occupancy grid the agent plans on, and how the layout and the light change from day to day."""

from dataclasses import dataclass, replace

import numpy as np

from a2s_slam.synth.primitives import Primitive
from a2s_slam.synth.rigid import pose, rot_z

ROOM = np.array([7.0, 5.6, 2.6])  # x, y, z extent in metres; the room spans [0, ROOM]
PLACES = ("bowl", "bed", "sofa", "window")
FIRST_FURNITURE_ID = 2  # instance ids: 0 room, 1 agent, then furniture in layout order


@dataclass(frozen=True)
class Part:
    kind: str
    centre: tuple  # in the object frame (x, y on the floor, z up)
    size: tuple
    albedo: tuple
    pattern: str = "noise"
    scale: float = 6.0


@dataclass(frozen=True)
class Furniture:
    name: str
    x: float
    y: float
    yaw: float
    parts: tuple
    obstacle: bool = True  # blocks the floor (enters the occupancy grid)
    movable: bool = False  # may move between days
    spot: tuple | None = None  # place-of-interest spot in the object frame (x, y)

    @property
    def T_world(self) -> np.ndarray:
        return pose(rot_z(self.yaw), (self.x, self.y, 0.0))


def _box(c, h, albedo, pattern="noise", scale=6.0) -> Part:
    return Part("box", c, h, albedo, pattern, scale)


def _chair(name, x, y, yaw) -> Furniture:
    wood = (0.45, 0.28, 0.15)
    legs = tuple(_box((sx * 0.19, sy * 0.19, 0.22), (0.02, 0.02, 0.22), wood, "wood")
                 for sx in (-1, 1) for sy in (-1, 1))
    parts = (_box((0, 0, 0.45), (0.22, 0.22, 0.025), wood, "wood"),
             _box((-0.2, 0, 0.72), (0.02, 0.22, 0.25), (0.55, 0.2, 0.15), "cloth", 12.0)) + legs
    return Furniture(name, x, y, yaw, parts, movable=True)


def _books(rng, z0, n=7) -> tuple:
    parts, y = [], -0.45
    for _ in range(n):
        w, h = rng.uniform(0.02, 0.05), rng.uniform(0.1, 0.17)
        if y + 2 * w > 0.45:
            break
        parts.append(_box((0.0, y + w, z0 + h), (0.12, w, h), tuple(rng.uniform(0.1, 0.9, 3)), "paint", 20.0))
        y += 2 * w + rng.uniform(0.0, 0.03)
    return tuple(parts)


def _poster(albedo) -> tuple:
    return (_box((0, 0, 1.6), (0.01, 0.4, 0.3), albedo, "paint", 4.0),)


def base_layout() -> list[Furniture]:
    """Day 0 (the walkthrough's day): every piece of furniture at its home position."""
    rng = np.random.default_rng(1234)  # the books' look is part of the home, not of the seed
    shelf_wood = (0.6, 0.45, 0.3)
    shelf = (_box((0, -0.49, 0.9), (0.18, 0.02, 0.9), shelf_wood, "wood"),
             _box((0, 0.49, 0.9), (0.18, 0.02, 0.9), shelf_wood, "wood"),
             _box((-0.17, 0, 0.9), (0.01, 0.5, 0.9), (0.75, 0.7, 0.6), "noise", 9.0))
    for z in (0.05, 0.45, 0.85, 1.25, 1.65):
        shelf += (_box((0, 0, z), (0.18, 0.5, 0.015), shelf_wood, "wood"),) + _books(rng, z + 0.015)
    sofa_c, cushion = (0.25, 0.35, 0.5), (0.35, 0.45, 0.65)
    sofa = (_box((0, 0, 0.21), (1.0, 0.45, 0.21), sofa_c, "cloth", 10.0),
            _box((0, 0.35, 0.62), (1.0, 0.1, 0.22), sofa_c, "cloth", 10.0),
            _box((-0.92, -0.05, 0.52), (0.08, 0.4, 0.1), sofa_c, "cloth", 10.0),
            _box((0.92, -0.05, 0.52), (0.08, 0.4, 0.1), sofa_c, "cloth", 10.0),
            _box((-0.42, -0.06, 0.47), (0.41, 0.33, 0.06), cushion, "checker", 8.0),
            _box((0.42, -0.06, 0.47), (0.41, 0.33, 0.06), cushion, "checker", 8.0))
    bed = (_box((0, 0, 0.15), (1.0, 0.7, 0.15), (0.5, 0.35, 0.2), "wood"),
           _box((0, 0, 0.4), (0.97, 0.67, 0.1), (0.85, 0.85, 0.9), "cloth", 14.0),
           _box((-0.2, 0, 0.52), (0.7, 0.69, 0.03), (0.3, 0.55, 0.35), "checker", 6.0),
           _box((0.96, 0, 0.55), (0.04, 0.7, 0.55), (0.45, 0.3, 0.2), "wood"),
           _box((0.72, 0, 0.55), (0.15, 0.45, 0.06), (0.95, 0.9, 0.8), "cloth", 16.0))
    wood = (0.55, 0.35, 0.2)
    table = (_box((0, 0, 0.725), (0.6, 0.4, 0.025), wood, "wood"),) + tuple(
        _box((sx * 0.54, sy * 0.34, 0.35), (0.03, 0.03, 0.35), wood, "wood") for sx in (-1, 1) for sy in (-1, 1))
    return [
        Furniture("sofa", 1.9, 5.05, 0.0, sofa, spot=(0.0, -0.95)),
        Furniture("bed", 5.9, 4.3, 0.0, bed, spot=(-0.1, -1.05)),
        Furniture("table", 3.5, 2.3, 0.0, table),
        Furniture("shelf", 0.2, 1.6, 0.0, shelf),
        Furniture("bowl", 6.35, 0.45, 0.0, (Part("cylinder", (0, 0, 0.035), (0.1, 0.1, 0.035),
                                                 (0.8, 0.2, 0.15), "noise", 30.0),),
                  spot=(-0.45, 0.05)),
        Furniture("window", 1.6, 0.0, 0.0,
                  (Part("box", (0, 0, 1.45), (0.6, 0.02, 0.5), (0.75, 0.85, 1.0), "sky", 2.0),),
                  obstacle=False, spot=(0.0, 0.55)),
        Furniture("plant", 0.35, 5.15, 0.0,
                  (Part("cylinder", (0, 0, 0.2), (0.17, 0.17, 0.2), (0.6, 0.3, 0.2), "noise", 15.0),
                   Part("ellipsoid", (0, 0, 0.75), (0.3, 0.3, 0.4), (0.2, 0.5, 0.15), "noise", 25.0))),
        Furniture("rug", 3.5, 2.3, 0.0, (_box((0, 0, 0.003), (1.2, 0.95, 0.003), (0.6, 0.2, 0.25), "checker", 5.0),),
                  obstacle=False),
        Furniture("poster_n", 1.9, 5.59, np.pi / 2, _poster((0.8, 0.6, 0.3)), obstacle=False),
        Furniture("poster_e", 6.99, 1.8, 0.0, _poster((0.3, 0.6, 0.8)), obstacle=False),
        Furniture("poster_w", 0.01, 3.8, 0.0, _poster((0.7, 0.3, 0.6)), obstacle=False),
        Furniture("poster_s", 4.6, 0.01, np.pi / 2, _poster((0.4, 0.8, 0.4)), obstacle=False),
        _chair("chair_1", 3.5, 1.6, np.pi / 2),
        _chair("chair_2", 3.5, 3.0, -np.pi / 2),
        _chair("chair_3", 4.35, 2.3, np.pi),
        Furniture("box", 1.0, 3.3, 0.2, (_box((0, 0, 0.2), (0.25, 0.2, 0.2), (0.7, 0.55, 0.35), "noise", 12.0),),
                  movable=True),
    ]


def object_names(layout: list[Furniture]) -> list[str]:
    return ["room", "agent"] + [f.name for f in layout]


ROOM_SEED = 7  # the texture of the home's walls, floor and ceiling


def home_primitives(layout: list[Furniture], room_seed: int = ROOM_SEED) -> list[Primitive]:
    """The room (its walls', floor's and ceiling's texture drawn from ``room_seed``) and every furniture
    part as primitives in the world frame."""
    room = Primitive("room", pose(t=ROOM / 2), ROOM / 2, 0, pattern="room", seed=room_seed)
    prims = [room]
    for i, f in enumerate(layout):
        T = f.T_world
        for j, p in enumerate(f.parts):
            prims.append(Primitive(p.kind, T @ pose(t=p.centre), p.size, FIRST_FURNITURE_ID + i, albedo=p.albedo,
                                   pattern=p.pattern, scale=p.scale, seed=101 * i + j, emissive=p.pattern == "sky"))
    return prims


# ---------------------------------------------------------------- occupancy grid

@dataclass(frozen=True)
class Grid:
    occupied: np.ndarray  # (ny, nx) bool; row = y, column = x
    origin: np.ndarray  # world (x, y) of the lower corner of cell [0, 0]
    cell: float

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        ny, nx = self.occupied.shape
        return (self.origin[0] + (np.arange(nx) + 0.5) * self.cell,
                self.origin[1] + (np.arange(ny) + 0.5) * self.cell)

    def index(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of world points (..., 2), clipped to the grid."""
        xy = np.asarray(xy, dtype=np.float64)
        ny, nx = self.occupied.shape
        col = np.clip(np.floor((xy[..., 0] - self.origin[0]) / self.cell).astype(int), 0, nx - 1)
        row = np.clip(np.floor((xy[..., 1] - self.origin[1]) / self.cell).astype(int), 0, ny - 1)
        return row, col

    def centre_of(self, row, col) -> np.ndarray:
        return self.origin + (np.stack([col, row], axis=-1) + 0.5) * self.cell


def _footprint_distance(f: Furniture, part: Part, x, y) -> np.ndarray:
    """Distance on the floor from points (x, y) to the footprint of one part."""
    c, s = np.cos(f.yaw), np.sin(f.yaw)
    dx, dy = x - f.x, y - f.y
    lx, ly = c * dx + s * dy - part.centre[0], -s * dx + c * dy - part.centre[1]
    if part.kind == "box":
        ex = np.maximum(np.abs(lx) - part.size[0], 0)
        ey = np.maximum(np.abs(ly) - part.size[1], 0)
        return np.hypot(ex, ey)
    return np.maximum(np.hypot(lx, ly) - part.size[0], 0)


def occupancy_grid(layout: list[Furniture], cell: float = 0.05) -> Grid:
    """Cells touching any obstacle's footprint, plus a one-cell ring of wall around the room."""
    nx, ny = int(round(ROOM[0] / cell)) + 2, int(round(ROOM[1] / cell)) + 2
    grid = Grid(np.zeros((ny, nx), bool), np.array([-cell, -cell]), cell)
    xs, ys = grid.centres()
    occ = (xs[None, :] < 0) | (ys[:, None] < 0) | (xs[None, :] > ROOM[0]) | (ys[:, None] > ROOM[1])
    touch = cell * np.sqrt(0.5)  # a cell is occupied if its square can touch the footprint
    for f in layout:
        if not f.obstacle:
            continue
        for part in f.parts:  # evaluate each footprint only in the window around it
            centre = (f.T_world @ np.array([*part.centre[:2], 0.0, 1.0]))[:2]
            reach = float(np.hypot(part.size[0], part.size[1])) + 2 * cell
            (r0, c0), (r1, c1) = grid.index(centre - reach), grid.index(centre + reach)
            X, Y = np.meshgrid(xs[c0:c1 + 1], ys[r0:r1 + 1])
            occ[r0:r1 + 1, c0:c1 + 1] |= _footprint_distance(f, part, X, Y) < touch
    return replace(grid, occupied=occ)


def inflate(grid: Grid, radius: float) -> np.ndarray:
    """Free cells for a disc of ``radius`` centred anywhere in the cell (or on a segment sampled at
    half a cell), i.e. cells whose centre is farther than radius + 1.5 cells from every occupied square."""
    reach = radius + 1.5 * grid.cell
    k = int(np.ceil(reach / grid.cell)) + 1
    blocked = grid.occupied.copy()
    ny, nx = blocked.shape
    for di in range(-k, k + 1):
        for dj in range(-k, k + 1):
            gap = grid.cell * np.hypot(max(abs(di) - 0.5, 0), max(abs(dj) - 0.5, 0))
            if gap >= reach or (di == 0 and dj == 0):
                continue
            src = grid.occupied[max(di, 0): ny + min(di, 0), max(dj, 0): nx + min(dj, 0)]
            blocked[max(-di, 0): ny + min(-di, 0), max(-dj, 0): nx + min(-dj, 0)] |= src
    return ~blocked


def places(layout: list[Furniture], free: np.ndarray, grid: Grid) -> np.ndarray:
    """(4, 2) floor positions of the places of interest (PLACES order), snapped to free cells."""
    rows, cols = np.nonzero(free)
    centres = grid.centre_of(rows, cols)
    spots = spot_positions(layout)
    return np.array([centres[np.argmin(np.linalg.norm(centres - s, axis=1))] for s in spots])


# ---------------------------------------------------------------- days

def day_layout(base: list[Furniture], day: int, rng: np.random.Generator, tries: int = 30) -> list[Furniture]:
    """The layout on a given day: each movable object (chairs, the box) is moved with probability 0.7,
    to a spot where it overlaps nothing and leaves every place reachable. Day 0 is the base layout."""
    layout = list(base)
    if day == 0:
        return layout
    for i, f in enumerate(base):
        if not f.movable or rng.random() > 0.7:
            continue
        for _ in range(tries):
            trial = move(layout, i, rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.8, 0.8))
            if trial is not None:
                layout = trial
                break
    return layout


def move(layout: list[Furniture], i: int, dx: float, dy: float, dyaw: float) -> list[Furniture] | None:
    """``layout`` with object i moved by (dx, dy) metres and turned by dyaw radians, or None where it would
    overlap something or leave a place unreachable."""
    f = layout[i]
    out = layout[:i] + [replace(f, x=f.x + dx, y=f.y + dy, yaw=f.yaw + dyaw)] + layout[i + 1:]
    return out if fits(out, i) and connected(out) else None


def fits(layout: list[Furniture], i: int) -> bool:
    """Object i lies inside the room, 1.5 cells clear of the walls and of every other obstacle."""
    mine = occupancy_grid([layout[i]]).occupied
    walls = occupancy_grid([])
    others = occupancy_grid([f for j, f in enumerate(layout) if j != i])
    near_others = ~inflate(others, 0.0)
    return not (mine & ~walls.occupied & near_others).any()


def spot_positions(layout: list[Furniture]) -> np.ndarray:
    """(4, 2) the places' spots as designed (before snapping to free cells)."""
    by_name = {f.name: f for f in layout}
    return np.array([(by_name[n].T_world @ np.array([*by_name[n].spot, 0.0, 1.0]))[:2] for n in PLACES])


def connected(layout: list[Furniture], radius: float = 0.25) -> bool:
    """Every place of interest free near its spot and reachable from the others for a disc of ``radius``."""
    grid = occupancy_grid(layout, 0.05)
    free = inflate(grid, radius)
    pts = places(layout, free, grid)
    if (np.linalg.norm(pts - spot_positions(layout), axis=1) > 0.6).any():
        return False
    seen = np.zeros_like(free)
    seen[grid.index(pts[0])] = True
    while True:  # flood fill by 4-neighbour dilation
        grown = seen.copy()
        grown[1:] |= seen[:-1]
        grown[:-1] |= seen[1:]
        grown[:, 1:] |= seen[:, :-1]
        grown[:, :-1] |= seen[:, 1:]
        grown &= free
        if (grown == seen).all():
            return bool(seen[grid.index(pts)].all())
        seen = grown


# ---------------------------------------------------------------- light

@dataclass(frozen=True)
class Lighting:
    sun_dir: tuple  # direction the sunlight travels (unit, world)
    sun: tuple  # RGB intensity
    ambient: tuple
    lamp_pos: tuple
    lamp: tuple  # RGB intensity of the ceiling lamp (0 when off)
    exposure: float


def sample_lighting(rng: np.random.Generator) -> Lighting:
    """Light of one video: the sun through the south window at a random hour, a lamp maybe on."""
    elev, az = rng.uniform(0.2, 1.0), rng.uniform(-0.7, 0.7)
    d = np.array([np.sin(az) * np.cos(elev), np.cos(az) * np.cos(elev), -np.sin(elev)])  # towards +y (north)
    warmth = rng.uniform(-1, 1)
    sun = rng.uniform(0.5, 1.1) * np.array([1.0 + 0.15 * warmth, 1.0, 1.0 - 0.2 * warmth])
    ambient = rng.uniform(0.25, 0.45) * np.array([0.95, 1.0, 1.05 + 0.1 * rng.uniform(-1, 1)])
    lamp = rng.uniform(0.4, 0.9) * np.array([1.0, 0.85, 0.6]) if rng.random() < 0.5 else np.zeros(3)
    return Lighting(tuple(d), tuple(sun), tuple(ambient), (3.0, 2.5, 2.5), tuple(lamp), float(rng.uniform(0.9, 1.2)))
