"""Execute a grasp skill on the simulated PA10-6C + Barrett BH8 and judge the grasp.

Why: a learned skill is worth something only when a robot carries it out (paper §III, Fig. 2b;
SPEC §8). Steps: re-target the skill's object-relative palm path to the object's current pose;
plan the Barrett palm pose from the path's final direction and the grasp type; pre-shape the
hand; follow the path with IK (warm starts); a via-point before the object and a straight
stand-off approach; close the fingers with limited torque; lift 10 cm; hold 2 s. Success = the
object is lifted (>= half the lift) and still held (touching the hand, not the table).

Mapping the human palm path to the Barrett palm (frame `palm`, see arm.py):
- approach direction `a` = direction of the path's last 5 cm; the grasp type picks the style:
  cylindrical -> side approach (a made horizontal, palm x = up so the fingers wrap around a
  standing object); spherical, pinch, lateral -> top approach (a = down, palm yaw aligned with
  the object's faces, the one that clears the fingers best and is nearest the path's heading).
- grasp point: the object's vertical axis at the path's final height (side) or above the
  object's centre (top); the palm stops `PALM_GAP` short of the object's surface along `a`
  (side) or with the open fingertips `TIP_CLEARANCE` above the table (top).
- a side approach the arm cannot reach, or whose pre-grasp / grasp posture brings the forearm
  or wrist within 2 cm of the object (reaching over it), is turned about the object's vertical
  axis by its smallest shape symmetry that works (any angle for the bottle), path included.
- the whole path is shifted so it ends at the palm's grasp point, kept above the table and, near
  the object, above the pre-grasp point; points within `STANDOFF` of the grasp point are replaced
  by the pre-grasp via-point and a straight approach along `a`.
- the skill's Barrett spread is used when its open fingers clear the object and oppose each
  other; otherwise the hand falls back to spread pi/2 (fingers 1 and 2 opposed, finger 3 tucked)
  and then 0. Fingers whose `fingers_rad` is ~0 are unused and tucked (closed) before the
  approach; the others pre-shape to `preshape_rad`, limited so the open fingertips still clear
  the object, and close toward 2.44 rad until they stall at their torque limit.
- tactile centring: on the final approach the arm is driven by online IK at 50 Hz; while a
  finger touches the object the approach holds and the hand shifts sideways (across the
  approach) away from it, 1 mm per tick up to 3 cm; a fingertip blocked head-on backs off. The open BH8 leaves only ~7 mm on each side of the 7 cm bottle, less
  than a stereo object pose's error; without centring such an error pushes the object away.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from demograsp import scene
from demograsp.errors import DemograspError
from demograsp.geometry.transforms import apply_transform, yaw_transform
from demograsp.robot.arm import ARM_JOINTS, ARM_LINK_GEOMS, HOME_Q, Arm, load_model

# hand geometry (m, rad) used by the grasp planner; numbers from the MJCF / BH8-280 URDF
KNUCKLE_R = 0.05          # finger-3 knuckle and spread arm length
PIVOT_X = 0.025           # spread pivots at (+-0.025, 0)
FINGER_HALF_THICK = 0.008
PROX_LEN, DIST_LEN = 0.069936, 0.05
FINGER_LEN = PROX_LEN + DIST_LEN
FINGER_MAX = 2.44
DIST_RATIO = 0.84 / 2.44
PALM_RADIUS = 0.045

PALM_GAP = 0.006          # side approach: palm stops this far from the surface
TIP_CLEARANCE = 0.012     # top approach: open fingertips this far above the table
STANDOFF = 0.15           # pre-grasp distance along the approach (> finger length)
CENTER_STEP = 0.001       # tactile centring: shift per 20 ms tick while a finger touches
CENTER_MAX = 0.03
PAUSE_MAX = 1.0           # longest pause of the approach while a fingertip is blocked (s)
ARM_CLEARANCE = 0.02      # arm links vs the object at pre-grasp and grasp (m)
KEEP_OUT = 0.10           # top grasp: within this of the object the path stays up high
CLEAR_MARGIN = 0.004      # open fingers must pass the object with this much room
LIFT = 0.10
HOLD_S = 2.0
CART_SPEED = 0.25         # m/s along the path
APPROACH_SPEED = 0.08     # m/s on the final straight approach
JOINT_SPEED = 1.0         # rad/s for joint-space transfers
SIDE_TYPES = ("cylindrical",)


# ----------------------------------------------------------------------------- the skill
@dataclass
class SkillData:
    """The fields of a skill JSON the robot needs (SPEC Interfaces: Skill JSON)."""

    object: str
    grasp_type: str
    spread_rad: float
    fingers_rad: np.ndarray
    preshape_rad: np.ndarray
    trajectory: np.ndarray            # (N, 3) robot frame
    trajectory_object: np.ndarray     # (N, 3) object frame
    object_pose: np.ndarray           # (4,) x, y, z, yaw


def _pose4(p, where: str) -> np.ndarray:
    if isinstance(p, dict):
        try:
            p = [p["x"], p["y"], p.get("z", 0.0), p.get("yaw", 0.0)]
        except KeyError as exc:
            raise DemograspError(f"{where} lacks {exc}") from None
    a = np.asarray(p, float).ravel()
    if a.size == 3:                       # x, y, yaw
        a = np.array([a[0], a[1], 0.0, a[2]])
    if a.size != 4 or not np.all(np.isfinite(a)):
        raise DemograspError(f"{where} must be x,y,z,yaw (got {p!r})")
    return a


def read_skill(skill) -> SkillData:
    """SkillData from a GraspSkill (anything with to_dict()), a skill dict or a JSON path."""
    if isinstance(skill, SkillData):
        return skill
    path = None
    if isinstance(skill, (str, Path)):
        from demograsp.io import read_json

        path = Path(skill)
        skill = read_json(path)
    elif not isinstance(skill, dict):
        if hasattr(skill, "to_dict"):
            skill = skill.to_dict()
        elif hasattr(skill, "__dict__"):
            skill = dict(vars(skill))
    if not isinstance(skill, dict):
        raise DemograspError("a skill must be a JSON object", path)

    def need(key):
        if key not in skill:
            raise DemograspError(f"skill lacks field {key!r}", path)
        return skill[key]

    obj = str(need("object"))
    scene.object_spec(obj)
    grasp = str(skill.get("grasp_type") or scene.OBJECTS[obj].grasp_type)
    if grasp not in scene.GRASP_TYPES:
        raise DemograspError(f"skill grasp_type {grasp!r} unknown; known: "
                             f"{', '.join(scene.GRASP_TYPES)}", path)
    b = skill.get("barrett") or {}
    if not isinstance(b, dict):
        b = dict(vars(b)) if hasattr(b, "__dict__") else {}
    fingers = np.asarray(b.get("fingers_rad", [1.4, 1.4, 1.4]), float).ravel()
    pre = np.asarray(b.get("preshape_rad", [0.0, 0.0, 0.0]), float).ravel()
    if fingers.size != 3 or pre.size != 3:
        raise DemograspError("skill barrett.fingers_rad / preshape_rad must have 3 values", path)
    pose = _pose4(need("object_pose"), "skill object_pose")
    T = yaw_transform(*pose)
    traj = skill.get("trajectory")
    traj_obj = skill.get("trajectory_object")
    if traj is None and traj_obj is None:
        raise DemograspError("skill lacks 'trajectory' and 'trajectory_object'", path)

    def arr3(value, name):
        try:
            a = np.asarray(value, float)
        except (TypeError, ValueError):
            a = np.zeros((0, 0))
        if a.ndim != 2 or a.shape[1] != 3 or len(a) < 2 or not np.all(np.isfinite(a)):
            raise DemograspError(f"skill {name} must be an N x 3 array of numbers (N >= 2)",
                                 path)
        return a

    traj = None if traj is None else arr3(traj, "trajectory")
    traj_obj = None if traj_obj is None else arr3(traj_obj, "trajectory_object")
    if traj_obj is None:
        traj_obj = apply_transform(np.linalg.inv(T), traj)
    if traj is None:
        traj = apply_transform(T, traj_obj)
    return SkillData(obj, grasp, float(b.get("spread_rad", 0.0)), fingers, pre, traj,
                     traj_obj, pose)


# ----------------------------------------------------------------------------- grasp planning
def _support(spec: scene.ObjectSpec, yaw: float, d_world: np.ndarray) -> float:
    """Half extent of the object's footprint along a horizontal unit direction."""
    if spec.shape == "cylinder":
        return spec.size[0]
    c, s = np.cos(yaw), np.sin(yaw)
    ex, ey = np.array([c, s]), np.array([-s, c])
    return abs(d_world @ ex) * spec.size[0] / 2 + abs(d_world @ ey) * spec.size[1] / 2


def finger_layout(spread: float) -> tuple[np.ndarray, np.ndarray]:
    """Knuckle positions (3, 2) and closing directions (3, 2) in the palm's xy plane."""
    s = float(spread)
    k = np.array([[PIVOT_X + KNUCKLE_R * np.sin(s), KNUCKLE_R * np.cos(s)],
                  [-PIVOT_X - KNUCKLE_R * np.sin(s), KNUCKLE_R * np.cos(s)],
                  [0.0, -KNUCKLE_R]])
    d = np.array([[-np.sin(s), -np.cos(s)], [np.sin(s), -np.cos(s)], [0.0, 1.0]])
    return k, d


def _tip_inward(theta: np.ndarray) -> np.ndarray:
    """How far a finger's inner face moves toward the palm centre at proximal angle theta."""
    return PROX_LEN * np.sin(theta) + DIST_LEN * np.sin(theta * (1 + DIST_RATIO))


@dataclass
class HandPlan:
    spread: float
    used: np.ndarray                  # (3,) bool
    preshape: np.ndarray              # (3,) proximal angles before the approach
    close: np.ndarray                 # (3,) proximal closing targets
    clearance: float                  # smallest room between an open finger and the object
    fallback: bool


def plan_hand(spec: scene.ObjectSpec, skill: SkillData, palm_R: np.ndarray, side: bool,
              obj_yaw: float) -> HandPlan | None:
    """Pick spread / used fingers so the open fingers clear the object and oppose each other."""
    used_skill = skill.fingers_rad > 0.2
    candidates = [(skill.spread_rad, used_skill, False),
                  (np.pi / 2, np.array([True, True, False]), True),
                  (0.0, np.array([True, True, True]), True)]
    for spread, used, fb in candidates:
        if used.sum() < 2:
            continue
        k, d = finger_layout(spread)
        room = []
        for i in np.flatnonzero(used):
            d3 = palm_R[:, :2] @ d[i]                   # closing direction in the world
            if side:                  # a standing object fills the strip |palm y| <= half
                half = _support(spec, obj_yaw, palm_R[:2, 1] / max(
                    np.linalg.norm(palm_R[:2, 1]), 1e-9))
                f_y = k[i][1] + FINGER_HALF_THICK * d[i][1]
                room.append(abs(f_y) - half if abs(d[i][1]) > 0.5 else -1.0)
            else:
                dh = d3[:2] / max(np.linalg.norm(d3[:2]), 1e-9)
                dist = -(k[i] @ d[i]) - FINGER_HALF_THICK
                room.append(dist - _support(spec, obj_yaw, dh))
        ui = np.flatnonzero(used)
        opposed = any(d[i] @ d[j] <= -0.45 for a, i in enumerate(ui) for j in ui[a + 1:])
        clearance = float(min(room))
        if clearance >= CLEAR_MARGIN and opposed:
            theta = np.linspace(0, FINGER_MAX, 200)
            lim = theta[np.searchsorted(_tip_inward(theta), clearance - CLEAR_MARGIN) - 1]
            pre = np.where(used, np.minimum(skill.preshape_rad, max(lim, 0.0)), FINGER_MAX)
            close = np.full(3, FINGER_MAX)            # stall at the torque limit
            return HandPlan(float(spread), used, pre, close, clearance, fb)
    return None


@dataclass
class GraspPlan:
    """Where the Barrett palm goes: the path to follow, pre-grasp, grasp, orientation."""

    path: np.ndarray                  # (M, 3) palm positions up to the pre-grasp
    pregrasp: np.ndarray
    grasp: np.ndarray
    R: np.ndarray                     # robot_R_palm (3x3)
    approach: np.ndarray
    style: str                        # "side" | "top"
    hand: HandPlan
    turn: float = 0.0                 # approach turned about the object's axis (rad)


def _resample(p: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return p[:1].copy()
    n = max(2, int(np.ceil(s[-1] / step)) + 1)
    u = np.linspace(0, s[-1], n)
    return np.stack([np.interp(u, s, p[:, k]) for k in range(3)], axis=1)


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _symmetry_offsets(spec: scene.ObjectSpec) -> np.ndarray:
    """Rotations about the object's vertical axis that leave its shape unchanged, smallest
    first (a side grasp may come in along any of them)."""
    if spec.shape == "cylinder":
        steps = np.deg2rad(np.arange(0, 181, 15))
    elif abs(spec.size[0] - spec.size[1]) < 1e-9:
        steps = np.array([0.0, np.pi / 2, np.pi])
    else:
        steps = np.array([0.0, np.pi])
    offs = np.unique(np.concatenate([steps, -steps[(steps > 0) & (steps < np.pi)]]).round(9))
    return offs[np.argsort(np.abs(offs), kind="stable")]


def _pose_T(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def plan_grasp(skill: SkillData, object_pose: np.ndarray, traj_robot: np.ndarray,
               arm: Arm | None = None) -> GraspPlan:
    """Map the (re-targeted) human palm path to a Barrett palm plan for the object at pose.

    When the arm cannot reach the demonstrated side approach, or its links (forearm, wrist)
    would come within ARM_CLEARANCE of the object at the pre-grasp or grasp, the approach (and
    the path with it) is turned about the object's vertical axis by the smallest symmetry of
    the object that works (any angle for a cylinder)."""
    from demograsp.robot.arm import default_arm

    arm = default_arm() if arm is None else arm
    spec = scene.object_spec(skill.object)
    x, y, _, yaw = object_pose
    centre = np.array([x, y, scene.TABLE_TOP_Z])
    h = spec.height
    traj = _resample(traj_robot, 0.005)
    end = traj[-1]
    back = traj[np.searchsorted(-np.linalg.norm(traj - end, axis=1), -0.05) - 1] \
        if len(traj) > 2 else traj[0]
    direction = end - back
    if np.linalg.norm(direction) < 1e-6:
        direction = np.array([end[0] - 0.0, end[1], 0.0])
    side = skill.grasp_type in SIDE_TYPES
    cands = []                                 # (preference key, a, R, hand, grasp, offset)
    if side:
        a0 = np.array([direction[0], direction[1], 0.0])
        if np.linalg.norm(a0) < 1e-6:
            a0 = np.array([centre[0], centre[1], 0.0])
        a0 /= np.linalg.norm(a0)
        z_lo = scene.TABLE_TOP_Z + PALM_RADIUS + 0.02
        gz = float(np.clip(end[2], z_lo, scene.TABLE_TOP_Z + max(h - 0.04, z_lo)))
        for rank, off in enumerate(_symmetry_offsets(spec)):
            a = _rot_z(off) @ a0
            R = np.stack([np.array([0.0, 0.0, 1.0]), np.cross(a, [0.0, 0.0, 1.0]), a], axis=1)
            hand = plan_hand(spec, skill, R, True, yaw)
            if hand is None:
                continue
            ext = _support(spec, yaw, a[:2])
            grasp = np.array([centre[0], centre[1], gz]) - (ext + PALM_GAP) * a
            cands.append(((rank,), a, R, hand, grasp, off))
        floor = z_lo
    else:
        a = np.array([0.0, 0.0, -1.0])
        heading = np.arctan2(direction[1], direction[0]) if np.linalg.norm(direction[:2]) > 1e-6 \
            else np.arctan2(y, x)
        gz = max(scene.TABLE_TOP_Z + h + 0.005, scene.TABLE_TOP_Z + FINGER_LEN + TIP_CLEARANCE)
        grasp = np.array([centre[0], centre[1], gz])
        for k in range(4):                               # face-aligned palm yaws
            psi = yaw + k * np.pi / 2
            py = np.array([np.cos(psi), np.sin(psi), 0.0])     # palm y; z down; x = y cross z
            R = np.stack([np.cross(py, a), py, a], axis=1)
            hp = plan_hand(spec, skill, R, False, yaw)
            if hp is None:
                continue
            dpsi = abs((psi - heading + np.pi) % (2 * np.pi) - np.pi)
            cands.append(((hp.fallback, -round(hp.clearance, 3), dpsi), a, R, hp, grasp, 0.0))
        floor = gz
    if not cands:
        raise DemograspError(f"no Barrett configuration clears the {skill.object} for a "
                             f"{skill.grasp_type} grasp")
    cands.sort(key=lambda c: c[0])
    chosen = None
    check = f"obj_{skill.object}" in {arm.model.geom(i).name for i in range(arm.model.ngeom)}
    if check:
        arm.place_object(skill.object, centre, yaw)
    fallback = None
    for c in cands:
        _, a, R, hand, grasp, off = c
        r1 = arm.ik(_pose_T(R, grasp), restarts=4)
        if not r1.success:
            continue
        r2 = arm.ik(_pose_T(R, grasp - STANDOFF * a), q0=r1.q, restarts=4)
        if not r2.success:
            continue
        # the arm's links (not the fingers) must keep clear of the object at pre-grasp / grasp
        if check and min(arm.clearance(q, f"obj_{skill.object}", ARM_LINK_GEOMS)
                         for q in (r1.q, r2.q)) < ARM_CLEARANCE:
            fallback = fallback or c
            continue
        chosen = c
        break
    chosen = chosen or fallback
    if chosen is None:
        raise _Unreachable("no reachable grasp pose", 1, 1)
    _, a, R, hand, grasp, off = chosen
    if off:
        traj = (traj - centre) @ _rot_z(off).T + centre
        end = traj[-1]
    pregrasp = grasp - STANDOFF * a
    path = traj + (grasp - end)
    # keep above the table; for a top grasp, near the object also above the pre-grasp height
    z_min = np.full(len(path), floor)
    if not side:
        half = np.hypot(*spec.size[:2]) / 2 if spec.shape == "box" else spec.size[0]
        keep = half + KEEP_OUT
        dist_h = np.linalg.norm(path[:, :2] - centre[:2], axis=1)
        near = np.clip((keep + 0.05 - dist_h) / 0.05, 0.0, 1.0)
        z_min = floor + near * (pregrasp[2] - floor)
    path[:, 2] = np.maximum(path[:, 2], z_min)
    inside = np.linalg.norm(path - grasp, axis=1) < STANDOFF
    first_in = np.flatnonzero(inside)
    path = path[: first_in[0]] if len(first_in) else path
    return GraspPlan(path, pregrasp, grasp, R, a, "side" if side else "top", hand, float(off))


# ----------------------------------------------------------------------------- the result
@dataclass
class ExecutionResult:
    """One execution: the verdict, what happened, and the joint paths (for plots / checks)."""

    success: bool
    lift_m: float
    ik_failures: int
    ik_points: int
    contacts: list[str]
    reason: str
    object_pose: list[float]
    sim_time_s: float
    wall_time_s: float
    t: np.ndarray = field(repr=False)                # (T,) s, sampled at 50 Hz
    q_arm: np.ndarray = field(repr=False)            # (T, 6) measured arm joints
    q_arm_cmd: np.ndarray = field(repr=False)        # (T, 6) commanded arm joints
    q_hand: np.ndarray = field(repr=False)           # (T, 8) hand joints (HAND_JOINTS order)
    object_xyz: np.ndarray = field(repr=False)       # (T, 3) object base position
    plan: dict = field(default_factory=dict)

    def to_dict(self, paths: bool = False) -> dict:
        out = {"success": bool(self.success), "lift_m": float(self.lift_m),
               "ik_failures": int(self.ik_failures), "ik_points": int(self.ik_points),
               "contacts": list(self.contacts), "reason": self.reason,
               "object_pose": [float(v) for v in self.object_pose],
               "sim_time_s": float(self.sim_time_s), "wall_time_s": float(self.wall_time_s),
               "plan": self.plan}
        if paths:
            out.update(t=self.t, q_arm=self.q_arm, q_arm_cmd=self.q_arm_cmd,
                       q_hand=self.q_hand, object_xyz=self.object_xyz)
        return out


# ----------------------------------------------------------------------------- joint path
def _joint_path(arm: Arm, plan: GraspPlan, rng: np.random.Generator) -> tuple:
    """Knots (t, q) home -> via -> path -> pre-grasp -> grasp; returns (knots, ik_failures,
    ik_points, t_grasp, p_reached, approach) with approach = (times, palm points) of the
    final straight approach."""
    R = plan.R

    def T_of(p):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        return T

    failures = 0
    points = 0
    # follow the path from the first reachable point on
    qs, ps = [], []
    q_prev = None
    for p in _resample(np.vstack([plan.path, plan.pregrasp]) if len(plan.path) else
                       plan.pregrasp[None], 0.01):
        points += 1
        res = arm.ik(T_of(p), q0=q_prev if q_prev is not None else HOME_Q,
                     restarts=0 if q_prev is not None else 6, rng=rng)
        if not res.success or (q_prev is not None and np.max(np.abs(res.q - q_prev)) > 0.5):
            failures += 1
            continue
        qs.append(res.q)
        ps.append(p)
        q_prev = res.q
    pre = arm.ik(T_of(plan.pregrasp), q0=q_prev if q_prev is not None else HOME_Q, rng=rng)
    if not pre.success:
        raise _Unreachable("pre-grasp pose unreachable", failures + 1, points + 1)
    if not qs:
        qs, ps = [pre.q], [plan.pregrasp]
    # via-point above the first followed point, reached in joint space from home
    first = ps[0]
    via_p = first.copy()
    via_p[2] = max(first[2], plan.pregrasp[2], 0.30)
    via = arm.ik(T_of(via_p), q0=qs[0], rng=rng)
    knots: list[tuple[float, np.ndarray]] = [(0.0, HOME_Q.copy())]
    t = 0.3

    def add(q, dist=None, speed=None):
        nonlocal t
        dt = max(np.max(np.abs(q - knots[-1][1])) / JOINT_SPEED, 0.02)
        if dist is not None:
            dt = max(dt * 0.5, dist / speed, 0.02)
        t += dt
        knots.append((t, q))

    if via.success:
        add(via.q)
        add(via.q)                                   # settle
        prev_p = via_p
        for p in _resample(np.vstack([via_p, first]), 0.01)[1:]:
            r = arm.ik(T_of(p), q0=knots[-1][1], restarts=0, rng=rng)
            if r.success:
                add(r.q, np.linalg.norm(p - prev_p), CART_SPEED)
                prev_p = p
    add(qs[0])
    for q, p0, p1 in zip(qs[1:], ps[:-1], ps[1:]):
        add(q, np.linalg.norm(p1 - p0), CART_SPEED)
    add(pre.q, np.linalg.norm(plan.pregrasp - ps[-1]), CART_SPEED)
    knots.append((knots[-1][0] + 0.3, pre.q))
    t = knots[-1][0]
    prev_p = plan.pregrasp
    app_t, app_p = [t], [prev_p]
    for p in _resample(np.vstack([plan.pregrasp, plan.grasp]), 0.005)[1:]:
        points += 1
        r = arm.ik(T_of(p), q0=knots[-1][1], restarts=0, rng=rng)
        if not r.success:
            failures += 1
            continue
        add(r.q, np.linalg.norm(p - prev_p), APPROACH_SPEED)
        prev_p = p
        app_t.append(knots[-1][0])
        app_p.append(p)
    t_grasp = knots[-1][0]
    return knots, failures, points, t_grasp, prev_p, (np.array(app_t), np.array(app_p))


class _Unreachable(Exception):
    def __init__(self, msg, failures, points):
        super().__init__(msg)
        self.failures, self.points = failures, points


def _interp(knots_t: np.ndarray, knots_q: np.ndarray, t: float) -> np.ndarray:
    i = int(np.searchsorted(knots_t, t))
    if i <= 0:
        return knots_q[0]
    if i >= len(knots_t):
        return knots_q[-1]
    t0, t1 = knots_t[i - 1], knots_t[i]
    u = (t - t0) / max(t1 - t0, 1e-9)
    u = u * u * (3 - 2 * u) if t1 - t0 > 0.25 else u       # ease long segments
    return knots_q[i - 1] + u * (knots_q[i] - knots_q[i - 1])


# ----------------------------------------------------------------------------- execution
def execute(skill, object_pose=None, *, seed: int | None = None, video: str | Path | None = None,
            retarget: bool = True, perception_noise: tuple[float, float] = (0.003, 1.0),
            video_size: tuple[int, int] = (640, 480), frame_png: str | Path | None = None,
            actual_pose=None, centering: bool = True, camera: str = "overview"
            ) -> ExecutionResult:
    """Run a skill on the simulated robot.

    skill: GraspSkill, skill dict or JSON path. object_pose: where the object stands now
    (x, y, z, yaw or a dict; default the skill's own pose). retarget=False replays the
    skill's absolute robot-frame trajectory, planned for the skill's recorded pose (the
    baseline). seed: when given, the real object sits off the perceived pose by Gaussian noise
    (perception_noise = (sigma_xy m, sigma_yaw deg)); None = exact. video: write an mp4 of the
    run; frame_png: write the frame 0.5 s into the hold; camera: the MJCF camera to film
    with ("overview", "side"). actual_pose: where the physical
    object really stands (overrides the noise; for replaying a trial). centering: during the
    final approach, hold the approach and shift the hand sideways (1 mm per 20 ms, up to 3 cm)
    away from any finger that touches the object, backing off when a fingertip is blocked
    head-on, like a tactile guarded move; False = blind replay.
    """
    wall0 = time.perf_counter()
    sk = read_skill(skill)
    spec = scene.object_spec(sk.object)
    pose = sk.object_pose.copy() if object_pose is None else _pose4(object_pose, "object pose")
    rng = np.random.default_rng(seed)
    true_pose = pose.copy()
    if seed is not None:
        true_pose[:2] += rng.normal(0.0, perception_noise[0], 2)
        true_pose[3] += np.deg2rad(rng.normal(0.0, perception_noise[1]))
    if actual_pose is not None:
        true_pose = _pose4(actual_pose, "actual object pose")
    if retarget:
        plan_pose = pose
        traj = apply_transform(yaw_transform(*pose), sk.trajectory_object)
    else:
        plan_pose = sk.object_pose
        traj = sk.trajectory
    model = load_model((sk.object,))
    data = mujoco.MjData(model)
    arm = Arm(model)
    try:
        plan = plan_grasp(sk, plan_pose, traj, arm)
    except _Unreachable as exc:
        return ExecutionResult(False, 0.0, exc.failures, exc.points, [], str(exc),
                               true_pose.tolist(), 0.0, time.perf_counter() - wall0,
                               np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6)),
                               np.zeros((0, 8)), np.zeros((0, 3)), {"retarget": retarget})
    plan_info = {"style": plan.style, "spread_rad": plan.hand.spread,
                 "fingers_used": plan.hand.used.tolist(),
                 "preshape_rad": plan.hand.preshape.tolist(),
                 "hand_fallback": plan.hand.fallback, "approach": plan.approach.tolist(),
                 "grasp": plan.grasp.tolist(), "pregrasp": plan.pregrasp.tolist(),
                 "approach_turn_rad": plan.turn,
                 "retarget": retarget}
    try:
        knots, ik_fail, ik_pts, t_grasp, p_reached, (app_t, app_p) = _joint_path(arm, plan,
                                                                                  rng)
    except _Unreachable as exc:
        return ExecutionResult(False, 0.0, exc.failures, exc.points, [], str(exc),
                               true_pose.tolist(), 0.0, time.perf_counter() - wall0,
                               np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6)),
                               np.zeros((0, 8)), np.zeros((0, 3)), plan_info)
    # lift: straight up from the reached grasp point
    T_lift = np.eye(4)
    T_lift[:3, :3] = plan.R
    t_close = t_grasp + 0.2
    t_lift0 = t_close + 1.2
    q_last = knots[-1][1]
    knots.append((t_lift0, q_last))
    lift_pts = _resample(np.vstack([p_reached, p_reached + [0, 0, LIFT]]), 0.005)[1:]
    tl = t_lift0
    for p in lift_pts:
        T_lift[:3, 3] = p
        r = arm.ik(T_lift, q0=knots[-1][1], restarts=0, rng=rng)
        if r.success:
            tl += 0.005 / 0.08
            knots.append((tl, r.q))
    t_end = tl + HOLD_S
    t_app0 = float(app_t[0])
    kt = np.array([k[0] for k in knots])
    kq = np.array([k[1] for k in knots])

    # place the robot and the object
    qadr = arm.qpos_adr
    data.qpos[qadr] = HOME_Q
    jid = model.joint(f"obj_{sk.object}").id
    oadr = model.jnt_qposadr[jid]
    data.qpos[oadr:oadr + 3] = [true_pose[0], true_pose[1], scene.TABLE_TOP_Z]
    data.qpos[oadr + 3:oadr + 7] = [np.cos(true_pose[3] / 2), 0, 0, np.sin(true_pose[3] / 2)]
    act = {model.actuator(i).name: i for i in range(model.nu)}
    arm_act = np.array([act[n] for n in ARM_JOINTS])
    hand_q_adr = np.array([model.jnt_qposadr[model.joint(n).id] for n in
                           ("F1_spread", "F2_spread", "F1_prox", "F1_dist", "F2_prox", "F2_dist",
                            "F3_prox", "F3_dist")])
    hp = plan.hand
    pre = np.where(hp.used, hp.preshape, FINGER_MAX)
    data.qpos[hand_q_adr] = [hp.spread, hp.spread, *np.ravel(
        [[pre[i], 0.0 if hp.used[i] else DIST_RATIO * FINGER_MAX] for i in range(3)])]
    data.ctrl[arm_act] = HOME_Q
    mujoco.mj_forward(model, data)
    obj_geom = model.geom(f"obj_{sk.object}").id
    table_geom = model.geom("table").id
    hand_bodies = {model.body(n).id for n in ("bh_palm", "f1_knuckle", "f1_prox", "f1_dist",
                                                "f2_knuckle", "f2_prox", "f2_dist", "f3_prox",
                                                "f3_dist")}
    z0 = float(data.qpos[oadr + 2])

    def set_hand(t):
        u = float(np.clip((t - t_close) / 0.6, 0.0, 1.0))
        prox = pre + u * (hp.close - pre)
        prox = np.where(hp.used, prox, FINGER_MAX)
        data.ctrl[act["F1_spread"]] = data.ctrl[act["F2_spread"]] = hp.spread
        for i, f in enumerate(("F1", "F2", "F3")):
            data.ctrl[act[f"{f}_prox"]] = prox[i]
            data.ctrl[act[f"{f}_dist"]] = DIST_RATIO * prox[i] if hp.used[i] and u > 0 else (
                0.0 if hp.used[i] else DIST_RATIO * FINGER_MAX)

    def contacts_now():
        names, table = set(), False
        for c in data.contact[: data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if obj_geom not in (g1, g2):
                continue
            other = g2 if g1 == obj_geom else g1
            if other == table_geom:
                table = True
            elif model.geom_bodyid[other] in hand_bodies:
                names.add(model.geom(other).name)
        return sorted(names), table

    a_dir = plan.approach

    finger_of = {model.geom(f"f{i}_{part}").id: i - 1 for i in (1, 2, 3)
                 for part in ("prox", "dist")}
    _, d_palm = finger_layout(hp.spread)
    open_dir = -(plan.R[:, :2] @ d_palm.T).T           # (3, 3) each finger's opening direction

    def finger_push():
        """(unit direction across the approach that moves the touching fingers off the object,
        whether a finger is blocked head-on), or (None, False) when no finger touches."""
        v = np.zeros(3)
        head_on = False
        for c in data.contact[: data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            other = g1 if g2 == obj_geom else g2
            if obj_geom not in (g1, g2) or other not in finger_of:
                continue
            n = np.asarray(c.frame[:3])            # normal from geom1 to geom2
            n = n if g1 == obj_geom else -n        # object -> finger
            lat = n - (n @ a_dir) * a_dir
            if np.linalg.norm(lat) >= 0.5:         # touching a side face: push off it
                v += lat / np.linalg.norm(lat)
            else:                                  # fingertip on a face ahead: open outward
                head_on = True
                o = open_dir[finger_of[other]]
                o = o - (o @ a_dir) * a_dir
                v += o / max(np.linalg.norm(o), 1e-9)
        nv = np.linalg.norm(v)
        return (v / nv if nv > 1e-6 else None), head_on

    renderer = None
    frames = []
    if video is not None or frame_png is not None:
        renderer = mujoco.Renderer(model, video_size[1], video_size[0])
    dt = model.opt.timestep
    rec_every = max(1, int(round(0.02 / dt)))
    vid_every = max(1, int(round(0.04 / dt)))
    log_t, log_q, log_qc, log_h, log_o = [], [], [], [], []
    grasp_frame_done = False
    offset = np.zeros(3)
    q_online = None
    T_cmd = np.eye(4)
    T_cmd[:3, :3] = plan.R
    n_center = 0
    lag = 0.0                                  # approach paused while a fingertip is blocked
    k = -1
    while True:
        k += 1
        t = k * dt - lag                       # the plan's clock
        if t >= t_end:
            break
        if centering and t >= t_app0:
            if k % 10 == 0 or q_online is None:   # 50 Hz: tactile centring + online IK
                if t < t_close:
                    push, head_on = finger_push()
                    if push is not None and np.linalg.norm(offset) < CENTER_MAX:
                        offset += CENTER_STEP * push
                        n_center += 1
                        if t < t_grasp and lag < PAUSE_MAX:
                            # hold the approach while centring; back off if blocked head-on
                            back = 20 if head_on else 10
                            lag += back * dt
                            t -= back * dt
                if t <= t_grasp:
                    p = np.array([np.interp(t, app_t, app_p[:, j]) for j in range(3)])
                else:
                    p = p_reached + [0.0, 0.0, float(np.clip((t - t_lift0) * 0.08, 0, LIFT))]
                T_cmd[:3, 3] = p + offset
                r = arm.ik(T_cmd, q0=_interp(kt, kq, t) if q_online is None else q_online,
                           restarts=0, max_iter=30, rng=rng)
                if r.success or q_online is None:
                    q_online = r.q
            qc = q_online
        else:
            qc = _interp(kt, kq, t)
        data.ctrl[arm_act] = qc
        set_hand(t)
        mujoco.mj_step(model, data)
        if k % rec_every == 0:
            log_t.append(k * dt)
            log_q.append(data.qpos[qadr].copy())
            log_qc.append(qc.copy())
            log_h.append(data.qpos[hand_q_adr].copy())
            log_o.append(data.qpos[oadr:oadr + 3].copy())
        if renderer is not None:
            if video is not None and k % vid_every == 0:
                renderer.update_scene(data, camera=camera)
                frames.append(renderer.render().copy())
            if frame_png is not None and not grasp_frame_done and t >= tl + 0.5:
                renderer.update_scene(data, camera=camera)
                _write_png(frame_png, renderer.render())
                grasp_frame_done = True
    n_steps = k
    plan_info["centering_ticks"] = n_center
    plan_info["centering_pause_s"] = lag
    plan_info["centering_offset"] = offset.tolist()
    names, on_table = contacts_now()
    lift = float(data.qpos[oadr + 2] - z0)
    held = len(names) >= 2 and not on_table
    success = bool(lift >= LIFT / 2 and held)
    reason = "lifted and held" if success else (
        "object not lifted" if lift < LIFT / 2 else "object not held by the hand")
    if renderer is not None:
        renderer.close()
        if video is not None:
            _write_video(video, frames, 1.0 / (vid_every * dt))
    return ExecutionResult(success, lift, ik_fail, ik_pts, names, reason, true_pose.tolist(),
                           n_steps * dt, time.perf_counter() - wall0, np.array(log_t),
                           np.array(log_q), np.array(log_qc), np.array(log_h), np.array(log_o),
                           plan_info)


def _write_png(path, rgb: np.ndarray) -> None:
    import cv2

    from demograsp.io import atomic_path
    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), rgb[:, :, ::-1]):
            raise DemograspError("cannot write PNG", path)


def _write_video(path, frames: list[np.ndarray], fps: float) -> None:
    import cv2

    from demograsp.io import atomic_path
    if not frames:
        return
    h, w = frames[0].shape[:2]
    with atomic_path(path, suffix=Path(path).suffix or ".mp4") as tmp:
        vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not vw.isOpened():
            raise DemograspError("cannot open the video writer", path)
        for f in frames:
            vw.write(np.ascontiguousarray(f[:, :, ::-1]))
        vw.release()
