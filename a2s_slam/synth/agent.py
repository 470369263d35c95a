"""The agent's body: a kinematic tree of 25 bones, each carrying an ellipsoid, for a quadruped
(cat, dog) and a biped (person); poses for walking (a gait cycle tied to speed), turning,
looking, sitting, lying and eating.

Agent frame: x forward, y left, z up, origin on the floor under the middle of the body. A bone's
transform is T_world_bone = T_world_parent @ [R_joint | offset]; the offsets are constant (rigid
bone lengths), only the joint rotations and the root bone's placement move.
"""

from dataclasses import dataclass

import numpy as np

from a2s_slam.synth.primitives import Primitive
from a2s_slam.synth.rigid import pose, rotvec

N_BONES = 25
AGENT_ID = 1  # instance id of the agent in the renders
POSES = ("stand", "sit", "lie", "eat")


@dataclass(frozen=True)
class Bone:
    name: str
    parent: int
    offset: tuple  # joint position in the parent bone's frame (agent frame for the root bone)
    centre: tuple  # ellipsoid centre in the bone frame
    radii: tuple  # ellipsoid radii along the bone frame's axes
    look: str = "body"  # which of the body's materials


def _quadruped_bones() -> list[Bone]:
    b = [Bone("pelvis", -1, (-0.14, 0, 0), (0, 0, 0), (0.085, 0.07, 0.075)),
         Bone("spine1", 0, (0.07, 0, 0.01), (0.05, 0, 0), (0.07, 0.068, 0.072)),
         Bone("spine2", 1, (0.1, 0, 0), (0.05, 0, 0), (0.07, 0.066, 0.072)),
         Bone("chest", 2, (0.1, 0, 0), (0.04, 0, 0), (0.075, 0.07, 0.08)),
         Bone("neck", 3, (0.07, 0, 0.04), (0.035, 0, 0.025), (0.05, 0.042, 0.045)),
         Bone("head", 4, (0.06, 0, 0.05), (0.045, 0, 0), (0.065, 0.055, 0.05), "face"),
         Bone("tail1", 0, (-0.075, 0, 0.03), (-0.05, 0, 0), (0.06, 0.022, 0.022)),
         Bone("tail2", 6, (-0.1, 0, 0), (-0.05, 0, 0), (0.06, 0.019, 0.019)),
         Bone("tail3", 7, (-0.1, 0, 0), (-0.05, 0, 0), (0.06, 0.016, 0.016), "face")]
    for side, sy in (("l", 1), ("r", -1)):
        for end, parent, x in (("front", 3, 0.03), ("hind", 0, -0.01)):
            top = len(b)
            b += [Bone(f"{end}_upper_{side}", parent, (x, sy * 0.045, -0.03), (0, 0, -0.055), (0.032, 0.028, 0.068)),
                  Bone(f"{end}_lower_{side}", top, (0, 0, -0.11), (0, 0, -0.05), (0.023, 0.021, 0.058)),
                  Bone(f"{end}_foot_{side}", top + 1, (0, 0, -0.1), (0, 0, -0.025), (0.019, 0.019, 0.032)),
                  Bone(f"{end}_paw_{side}", top + 2, (0, 0, -0.05), (0.012, 0, -0.006), (0.026, 0.021, 0.013), "face")]
    return b


def _biped_bones() -> list[Bone]:
    b = [Bone("pelvis", -1, (0, 0, 0), (0, 0, 0.02), (0.1, 0.16, 0.09), "legs"),
         Bone("spine1", 0, (0, 0, 0.1), (0, 0, 0.06), (0.1, 0.15, 0.08)),
         Bone("spine2", 1, (0, 0, 0.12), (0, 0, 0.06), (0.105, 0.155, 0.08)),
         Bone("spine3", 2, (0, 0, 0.12), (0, 0, 0.06), (0.11, 0.165, 0.08)),
         Bone("chest", 3, (0, 0, 0.12), (0, 0, 0.08), (0.115, 0.18, 0.1)),
         Bone("neck", 4, (0, 0, 0.2), (0, 0, 0.04), (0.05, 0.05, 0.06), "face"),
         Bone("head", 5, (0, 0, 0.08), (0.015, 0, 0.1), (0.1, 0.085, 0.12), "face")]
    for side, sy in (("l", 1), ("r", -1)):
        top = len(b)
        b += [Bone(f"clavicle_{side}", 4, (0, sy * 0.04, 0.15), (0, sy * 0.07, 0), (0.05, 0.08, 0.05)),
              Bone(f"upper_arm_{side}", top, (0, sy * 0.15, 0), (0, 0, -0.14), (0.05, 0.05, 0.15)),
              Bone(f"forearm_{side}", top + 1, (0, 0, -0.29), (0, 0, -0.13), (0.04, 0.04, 0.14), "face"),
              Bone(f"hand_{side}", top + 2, (0, 0, -0.26), (0, 0, -0.05), (0.025, 0.045, 0.06), "face"),
              Bone(f"fingers_{side}", top + 3, (0, 0, -0.1), (0, 0, -0.03), (0.018, 0.04, 0.04), "face")]
    for side, sy in (("l", 1), ("r", -1)):
        top = len(b)
        b += [Bone(f"thigh_{side}", 0, (0, sy * 0.09, -0.05), (0, 0, -0.21), (0.075, 0.075, 0.23), "legs"),
              Bone(f"shin_{side}", top, (0, 0, -0.43), (0, 0, -0.2), (0.055, 0.055, 0.21), "legs"),
              Bone(f"foot_{side}", top + 1, (0, 0, -0.42), (0.05, 0, -0.03), (0.11, 0.045, 0.035), "shoes"),
              Bone(f"toes_{side}", top + 2, (0.13, 0, -0.03), (0.03, 0, 0), (0.04, 0.045, 0.02), "shoes")]
    return b


# materials per agent: look -> (albedo, pattern, texture scale)
LOOKS = {
    "cat": {"body": ((0.85, 0.55, 0.25), "fur", 1.0), "face": ((0.95, 0.9, 0.85), "noise", 40.0)},
    "dog": {"body": ((0.45, 0.3, 0.18), "fur", 1.0), "face": ((0.2, 0.15, 0.1), "noise", 30.0)},
    "person": {"body": ((0.2, 0.45, 0.7), "cloth", 20.0), "face": ((0.85, 0.65, 0.5), "noise", 25.0),
               "legs": ((0.2, 0.2, 0.3), "cloth", 25.0), "shoes": ((0.15, 0.1, 0.08), "noise", 30.0)},
}


@dataclass
class Body:
    kind: str  # cat | dog | person
    bones: list[Bone]
    scale: float
    radius: float  # footprint radius used for planning (metres)
    walk_speed: float
    run_speed: float
    stride: float  # metres per gait cycle at walking speed
    pose_at: dict  # place name (or "observer") -> pose name while dwelling there
    heights: dict  # pose name -> root bone height (metres, filled in by make_body)

    @property
    def parents(self) -> np.ndarray:
        return np.array([b.parent for b in self.bones], dtype=np.int32)

    @property
    def names(self) -> list[str]:
        return [b.name for b in self.bones]

    @property
    def offsets(self) -> np.ndarray:
        return np.array([b.offset for b in self.bones]) * self.scale

    @property
    def centres(self) -> np.ndarray:
        return np.array([b.centre for b in self.bones]) * self.scale

    @property
    def radii(self) -> np.ndarray:
        return np.array([b.radii for b in self.bones]) * self.scale

    @property
    def quadruped(self) -> bool:
        return self.kind != "person"


def make_body(kind: str) -> Body:
    if kind == "person":
        body = Body(kind, _biped_bones(), 1.0, 0.3, 1.0, 1.8, 1.3,
                    {"bowl": "eat", "bed": "sit", "sofa": "sit", "window": "stand", "observer": "stand"}, {})
    else:
        s = {"cat": 1.0, "dog": 1.7}[kind]
        body = Body(kind, _quadruped_bones(), s, 0.24 * s, 0.45 * s, 1.4 * s, 0.35 * s,
                    {"bowl": "eat", "bed": "lie", "sofa": "sit", "window": "sit", "observer": "sit"}, {})
    assert len(body.bones) == N_BONES
    for name in POSES:  # root height: the lowest ellipsoid point touches the floor
        state = PoseState(**{name: 1.0} if name != "stand" else {})
        T = forward_kinematics(body, np.eye(4), joint_rotations(body, state), root_height=0.0, state=state)
        body.heights[name] = -float(_lowest_point(body, T))
    return body


def _lowest_point(body: Body, T_world_bones: np.ndarray) -> float:
    """Lowest z over all bone ellipsoids (exact: centre z minus the ellipsoid's vertical half-extent)."""
    R = T_world_bones[:, :3, :3]
    centre_z = (T_world_bones[:, :3, :3] @ body.centres[:, :, None])[:, 2, 0] + T_world_bones[:, 2, 3]
    half = np.sqrt(((R[:, 2, :] * body.radii) ** 2).sum(axis=1))
    return float((centre_z - half).min())


@dataclass
class PoseState:
    """What the body is doing at one instant (weights blend smoothly between poses)."""
    phase: float = 0.0  # gait phase (radians)
    speed: float = 0.0  # m/s
    turn: float = 0.0  # yaw rate (rad/s)
    sit: float = 0.0
    lie: float = 0.0
    eat: float = 0.0
    look_yaw: float = 0.0  # head direction relative to the body (radians)
    look_pitch: float = 0.0
    t: float = 0.0  # seconds (idle motion)


def joint_rotations(body: Body, s: PoseState) -> np.ndarray:
    """(25, 3) axis-angle joint rotations for a pose state."""
    rv = np.zeros((N_BONES, 3))
    idx = {b.name: i for i, b in enumerate(body.bones)}
    gait = min(s.speed / body.walk_speed, 2.0)
    move = 1.0 - max(s.sit, s.lie, s.eat)
    if body.quadruped:
        rest = {"upper": -0.25, "lower": 0.5, "foot": -0.3}
        offsets = {"front_l": 0.0, "hind_r": 0.5 * np.pi, "front_r": np.pi, "hind_l": 1.5 * np.pi}
        for leg, off in offsets.items():
            end, side = leg.split("_")
            sign = 1.0 if end == "front" else -1.0
            ph = s.phase + off
            swing = 0.35 * gait * move * np.sin(ph)
            lift = 0.6 * gait * move * max(0.0, np.cos(ph))
            upper = rest["upper"] * sign + swing
            lower = rest["lower"] * sign + sign * lift
            foot = rest["foot"] * sign
            if end == "hind":
                upper += s.sit * -1.3 + s.lie * -1.2
                lower += s.sit * -1.6 + s.lie * -2.2
                foot += s.sit * 1.6 + s.lie * 1.6
            else:
                upper += s.sit * 0.55 + s.lie * -1.2 + s.eat * 0.2
                lower += s.lie * 1.2
                foot += s.lie * -0.3 + s.eat * -0.2
            rv[idx[f"{end}_upper_{side}"], 1] = upper
            rv[idx[f"{end}_lower_{side}"], 1] = lower
            rv[idx[f"{end}_foot_{side}"], 1] = foot
        rv[idx["pelvis"], 1] = -0.55 * s.sit
        for name in ("spine1", "spine2", "chest"):
            rv[idx[name], 2] = 0.12 * s.turn
        rv[idx["neck"], 1] = 0.45 * s.sit + 0.9 * s.eat - 0.3 * s.look_pitch
        rv[idx["neck"], 2] = 0.6 * s.look_yaw
        rv[idx["head"], 1] = -0.15 * s.sit + 0.3 * s.eat - 0.5 * s.look_pitch
        rv[idx["head"], 2] = 0.4 * s.look_yaw
        wag = 0.35 * np.sin(0.5 * s.phase + 1.3 * s.t)
        curl = s.lie * 0.6
        for k, name in enumerate(("tail1", "tail2", "tail3")):
            rv[idx[name]] = (0.0, -0.5 + 0.3 * k + 0.4 * s.sit + 0.5 * s.lie, wag * (k + 1) / 2 + curl)
    else:
        for side, off in (("l", 0.0), ("r", np.pi)):
            ph = s.phase + off
            swing = 0.45 * gait * move * np.sin(ph)
            knee = 0.7 * gait * move * max(0.0, np.cos(ph))
            rv[idx[f"thigh_{side}"], 1] = -swing - 1.5 * s.sit - 0.15 * s.eat
            rv[idx[f"shin_{side}"], 1] = knee + 1.5 * s.sit + 0.3 * s.eat
            rv[idx[f"foot_{side}"], 1] = -0.1 * knee - 0.15 * s.eat
            sy = 1 if side == "l" else -1
            rv[idx[f"upper_arm_{side}"]] = (sy * -0.12, 0.4 * gait * move * np.sin(ph) - 0.3 * s.sit - 0.6 * s.eat, 0)
            rv[idx[f"forearm_{side}"], 1] = -0.3 - 0.4 * gait * move - 0.8 * s.sit - 0.9 * s.eat
        rv[idx["spine1"], 1] = 0.05 * gait + 0.25 * s.eat
        rv[idx["spine2"], 2] = 0.1 * s.turn
        rv[idx["neck"], 1] = 0.25 * s.eat - 0.3 * s.look_pitch
        rv[idx["neck"], 2] = 0.5 * s.look_yaw
        rv[idx["head"], 1] = 0.2 * s.eat - 0.4 * s.look_pitch
        rv[idx["head"], 2] = 0.4 * s.look_yaw
    return rv


def root_height(body: Body, s: PoseState) -> float:
    """Height of the root bone: blended between the poses' heights, with a small bob in the gait."""
    h = body.heights
    w_stand = max(0.0, 1.0 - s.sit - s.lie - s.eat)
    base = w_stand * h["stand"] + s.sit * h["sit"] + s.lie * h["lie"] + s.eat * h["eat"]
    return base + 0.01 * body.scale * min(s.speed / body.walk_speed, 2.0) * abs(np.sin(2 * s.phase))


def forward_kinematics(body: Body, T_world_agent: np.ndarray, rotations: np.ndarray,
                       root_height: float, state: PoseState) -> np.ndarray:
    """(25, 4, 4) world transforms of the bones."""
    T = np.zeros((N_BONES, 4, 4))
    offsets = body.offsets
    for i, bone in enumerate(body.bones):  # parents come before children
        if bone.parent < 0:
            shift = offsets[i] + (0.0, 0.0, root_height)
            if not body.quadruped:  # a sitting person's pelvis moves back onto the seat
                shift = shift + (-0.3 * state.sit, 0.0, 0.0)
            T[i] = T_world_agent @ pose(rotvec(rotations[i]), shift)
        else:
            T[i] = T[bone.parent] @ pose(rotvec(rotations[i]), offsets[i])
    return T


def pose_bones(body: Body, T_world_agent: np.ndarray, state: PoseState) -> np.ndarray:
    """World transforms (25, 4, 4) of the bones for the agent at T_world_agent in ``state``."""
    return forward_kinematics(body, T_world_agent, joint_rotations(body, state), root_height(body, state), state)


def body_primitives(body: Body, T_world_bones: np.ndarray) -> list[Primitive]:
    """One ellipsoid per bone, for the renderer."""
    looks = LOOKS[body.kind]
    prims = []
    for i, bone in enumerate(body.bones):
        albedo, pattern, scale = looks[bone.look]
        T = T_world_bones[i] @ pose(t=body.centres[i])
        prims.append(Primitive("ellipsoid", T, body.radii[i], AGENT_ID, part=i, albedo=albedo,
                               pattern=pattern, scale=scale, seed=900 + i))
    return prims
