"""Videos outside a preset's plan, for robustness checks: a later day under a strong change of light
with a piece of furniture moved, and a video of another room.

    night_light()            the room lit by a dim ceiling lamp alone
    moved(layout, name, …)   the layout with one object moved (it must fit and leave every place reachable)
    other_room(layout)       another room: the plan mirrored, every colour changed, other walls and floor
    write_extra_video(…)     simulate, render and write one such video beside a generated world
"""

from dataclasses import replace
from pathlib import Path

from a2s_slam.synth import agent as agent_mod
from a2s_slam.synth import home
from a2s_slam.synth.generate import Progress, VideoPlan, intrinsics, write_video
from a2s_slam.synth.presets import Preset

OTHER_ROOM_SEED = 8  # walls, floor and ceiling of the other room (the home's: home.ROOM_SEED)


def night_light() -> home.Lighting:
    """Night: no sun, a sixth of a day's darkest ambient, and a dim warm ceiling lamp that lights the
    room alone, brightest beneath it (a day's light: home.sample_lighting). The images come out about
    half as bright as the demo walkthrough's and orange (blue at about 40 %; bench_robustness.py measures it)."""
    return home.Lighting(sun_dir=(0.0, 0.0, -1.0), sun=(0.0, 0.0, 0.0), ambient=(0.03, 0.03, 0.04),
                         lamp_pos=(3.0, 2.5, 2.5), lamp=(0.55, 0.38, 0.18), exposure=1.0)


def moved(layout: list[home.Furniture], name: str, dx: float, dy: float, dyaw: float) -> list[home.Furniture]:
    """``layout`` with the object ``name`` moved by (dx, dy) metres and turned by dyaw radians."""
    i = next((k for k, f in enumerate(layout) if f.name == name), None)
    if i is None:
        raise KeyError(f"no object {name!r} in the layout; it has {[f.name for f in layout]}")
    out = home.move(layout, i, dx, dy, dyaw)
    if out is None:
        raise ValueError(f"{name} moved by ({dx}, {dy}) m and {dyaw} rad overlaps something or blocks a place")
    return out


def _recolour(albedo: tuple) -> tuple:
    """Another colour of about the same brightness: the channels rotated, then pulled towards grey."""
    r, g, b = albedo
    grey = (r + g + b) / 3
    return tuple(float(0.6 * c + 0.4 * grey) for c in (b, r, g))


def other_room(layout: list[home.Furniture]) -> list[home.Furniture]:
    """Another room of the same size and kinds of furniture: the plan mirrored left to right (x -> W - x;
    each object mirrored too, so that it still stands against its wall), every colour changed. Its walls
    and floor are drawn from OTHER_ROOM_SEED (write_extra_video's default for it)."""
    out = []
    for f in layout:
        parts = tuple(replace(p, centre=(-p.centre[0], *p.centre[1:]), albedo=_recolour(p.albedo)) for p in f.parts)
        spot = None if f.spot is None else (-f.spot[0], f.spot[1])
        out.append(replace(f, x=float(home.ROOM[0] - f.x), yaw=-f.yaw, parts=parts, spot=spot))
    if not home.connected(out):
        raise ValueError("the mirrored layout blocks a place")
    return out


def write_extra_video(out: Path, preset: Preset, seed: int, name: str, index: int, day: int,
                      layout: list[home.Furniture], light: home.Lighting | None = None,
                      room_seed: int = home.ROOM_SEED, progress: bool = False) -> Path:
    """One agent video of ``preset``'s size into ``out / name``, as ``generate`` writes its videos (with
    ground truth). ``index`` picks its random streams (use one above the preset's videos), ``day`` is
    what its ground truth records; its light is drawn from the seed unless given."""
    K_rgb, K_depth = intrinsics(preset)
    plan = VideoPlan(name, day, False, preset.frames, index)
    Path(out).mkdir(parents=True, exist_ok=True)
    with Progress(progress, preset.frames) as bar:
        write_video(plan, layout, agent_mod.make_body(preset.agent), preset, K_rgb, K_depth, seed, Path(out), bar,
                    light, room_seed)
    return Path(out) / name
