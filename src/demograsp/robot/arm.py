"""The simulated robot's model and kinematics: PA10-6C arm + Barrett BH8-280 hand in MuJoCo.

Why: a learned skill is a palm path; the robot needs forward kinematics (where the palm is for
given joint angles), inverse kinematics (which joint angles put the palm on the path, limits
respected) and a reachability test for the learner's `--reward reach` (paper §IV-D: "impossible
robot arm movements can be excluded from the outset by concerning inverse kinematics").

The model (`assets/pa10_bh8.xml`, sources in `assets/README.md`) is written from published
kinematics. Frames: `robot` = MuJoCo world (PA10 base at the origin, z up); the tool frame is the
site `palm` on the BH8: origin at the centre of the knuckle plane, 0.0754 m beyond the flange,
z = palm normal (the approach direction), +y toward fingers 1 and 2 at spread 0 (finger 3 on -y),
x = y cross z. IK: MuJoCo site Jacobians (`mj_jacSite`, world frame) with damped least squares,
errors taken in the world frame, joints clamped to their limits every step, warm starts first,
then the home posture, then seeded random restarts.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterable

import mujoco
import numpy as np

from demograsp import scene
from demograsp.errors import DemograspError

ASSETS = Path(__file__).with_name("assets")
ROBOT_XML = ASSETS / "pa10_bh8.xml"

ARM_JOINTS: tuple[str, ...] = ("S1", "S2", "E1", "E2", "W1", "W2")
HAND_JOINTS: tuple[str, ...] = ("F1_spread", "F2_spread", "F1_prox", "F1_dist", "F2_prox",
                                "F2_dist", "F3_prox", "F3_dist")
# published PA10-6C dimensions (m), see assets/README.md
LINK_LENGTHS = {"base_to_shoulder": 0.317, "upper_arm": 0.45, "forearm": 0.48,
                "wrist_to_flange": 0.07}
FLANGE_TO_PALM = 0.0754               # BH8-280: knuckle plane above the mounting face (URDF)
MAX_REACH = (LINK_LENGTHS["upper_arm"] + LINK_LENGTHS["forearm"]
             + LINK_LENGTHS["wrist_to_flange"] + FLANGE_TO_PALM)
SHOULDER = np.array([0.0, 0.0, LINK_LENGTHS["base_to_shoulder"]])
# a comfortable start posture: elbow up, hand in front of the robot pointing down
HOME_Q = np.array([0.0, -0.35, 2.0, 0.0, 1.0, 0.0])
# the arm's links (the hand is meant to come close to the object; these are not)
ARM_LINK_GEOMS: tuple[str, ...] = ("s2_hub", "upper_arm", "e1_hub", "forearm", "w1_hub",
                                   "flange")

OBJECT_RGBA = {"bottle": "0.15 0.55 0.25 1", "box": "0.85 0.55 0.15 1",
               "book": "0.65 0.12 0.12 1"}


# ----------------------------------------------------------------------------- model building
def object_body_xml(spec: scene.ObjectSpec, pos: Iterable[float] = (0.0, 0.0, 0.0),
                    yaw: float = 0.0) -> str:
    """MJCF of one free object from its scene spec. Body frame: centre of the object's base
    (it stands on the table with z = 0), z up, yaw about z."""
    x, y, z = (float(v) for v in pos)
    rgba = OBJECT_RGBA.get(spec.name, "0.6 0.6 0.6 1")
    fr = f"{spec.friction} 0.005 0.0001"
    if spec.shape == "cylinder":
        r, h = spec.size
        geom = (f'<geom name="obj_{spec.name}" class="world" type="cylinder" pos="0 0 {h / 2}" '
                f'size="{r} {h / 2}" mass="{spec.mass}" friction="{fr}" rgba="{rgba}"/>')
    elif spec.shape == "box":
        sx, sy, sz = spec.size
        geom = (f'<geom name="obj_{spec.name}" class="world" type="box" pos="0 0 {sz / 2}" '
                f'size="{sx / 2} {sy / 2} {sz / 2}" mass="{spec.mass}" friction="{fr}" '
                f'rgba="{rgba}"/>')
    else:
        raise DemograspError(f"object {spec.name!r}: unsupported shape {spec.shape!r}")
    return (f'<body name="obj_{spec.name}" pos="{x} {y} {z}" euler="0 0 {yaw}">'
            f'<freejoint name="obj_{spec.name}"/>{geom}</body>')


def scene_xml(objects: Iterable[str] = tuple(scene.OBJECTS)) -> str:
    """The robot MJCF with the named scene objects added (each at its default table spot)."""
    text = ROBOT_XML.read_text()
    bodies = []
    for name in objects:
        spec = scene.object_spec(name)
        bodies.append(object_body_xml(spec, (*spec.default_xy, scene.TABLE_TOP_Z)))
    return text.replace("<!--OBJECTS-->", "\n    ".join(bodies))


@lru_cache(maxsize=8)
def load_model(objects: tuple[str, ...] = ()) -> mujoco.MjModel:
    """Compiled model of the robot, table and the given objects (cached per object set)."""
    try:
        return mujoco.MjModel.from_xml_string(scene_xml(objects))
    except ValueError as exc:
        raise DemograspError(f"robot model does not compile ({exc})", ROBOT_XML) from None


# ----------------------------------------------------------------------------- rotations
def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of a 3x3 rotation matrix."""
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    if np.pi - angle < 1e-4:                  # near pi: axis from the symmetric part
        B = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        k = int(np.argmax(axis))
        axis = B[k] / max(axis[k], 1e-12)
        axis /= np.linalg.norm(axis)
        if axis @ w < 0:
            axis = -axis
        return axis * angle
    return w * (angle / (2.0 * np.sin(angle)))


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (rad) between two rotations."""
    return float(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1.0) / 2.0, -1.0, 1.0)))


# ----------------------------------------------------------------------------- the arm
@dataclass
class IKResult:
    """One inverse-kinematics solve: joint angles (6,), whether it met the tolerances, and the
    final errors (m, rad; rotation error is about the constrained axes only)."""

    q: np.ndarray
    success: bool
    pos_err: float
    rot_err: float
    iterations: int


class Arm:
    """Kinematics of the PA10-6C + BH8 palm on a private MjData (the model is not stepped)."""

    def __init__(self, model: mujoco.MjModel | None = None, site: str = "palm") -> None:
        self.model = load_model(()) if model is None else model
        self.data = mujoco.MjData(self.model)
        m = self.model
        try:
            jids = [m.joint(n).id for n in ARM_JOINTS]
            self.site_id = m.site(site).id
        except KeyError as exc:
            raise DemograspError(f"robot model lacks {exc}", ROBOT_XML) from None
        self.qpos_adr = np.array([m.jnt_qposadr[j] for j in jids])
        self.dof_adr = np.array([m.jnt_dofadr[j] for j in jids])
        self.lower = m.jnt_range[jids, 0].copy()
        self.upper = m.jnt_range[jids, 1].copy()
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))

    # forward kinematics
    def _set(self, q: np.ndarray) -> None:
        self.data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)     # cdof / subtree_com for mj_jacSite

    def fk(self, q: np.ndarray, site: str | None = None) -> np.ndarray:
        """robot_T_site (4x4) for joint angles q (6,); the palm frame unless `site` names
        another site (e.g. "flange")."""
        self._set(np.asarray(q, float))
        sid = self.site_id if site is None else self.model.site(site).id
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[sid].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[sid]
        return T

    def fk_points(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World positions of the arm's joint anchors and the flange and palm sites."""
        self._set(np.asarray(q, float))
        out = {n: self.data.xanchor[self.model.joint(n).id].copy() for n in ARM_JOINTS}
        out["flange"] = self.data.site("flange").xpos.copy()
        out["palm"] = self.data.site("palm").xpos.copy()
        return out

    def place_object(self, name: str, xyz: np.ndarray, yaw: float) -> None:
        """Put a free scene object (body `obj_<name>`) at a pose in this Arm's private data,
        for clearance checks."""
        j = self.model.joint(f"obj_{name}").id
        a = self.model.jnt_qposadr[j]
        self.data.qpos[a:a + 3] = xyz
        self.data.qpos[a + 3:a + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]

    def clearance(self, q: np.ndarray, geom: str, robot_geoms: Iterable[str]) -> float:
        """Smallest distance (m, negative = penetration) between the named robot geoms at
        joint angles q and a world geom (e.g. "obj_bottle"), via mj_geomDistance."""
        self._set(np.asarray(q, float))
        g = self.model.geom(geom).id
        best = np.inf
        fromto = np.zeros(6)
        for name in robot_geoms:
            d = mujoco.mj_geomDistance(self.model, self.data, self.model.geom(name).id, g,
                                       0.2, fromto)
            best = min(best, float(d))
        return best

    def clamp(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def random_q(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """Uniform joint angles within the limits (rolls E2/W2 drawn within +-pi)."""
        lo = np.maximum(self.lower + margin, -np.pi)
        hi = np.minimum(self.upper - margin, np.pi)
        return rng.uniform(lo, hi)

    # inverse kinematics
    def _solve(self, q: np.ndarray, p_target: np.ndarray, R_target: np.ndarray | None,
               z_target: np.ndarray | None, tol_pos: float, tol_rot: float, max_iter: int,
               damping: float) -> IKResult:
        m, d = self.model, self.data
        q = self.clamp(q.copy())
        best = None
        stall = 0
        for it in range(max_iter):
            self._set(q)
            p = d.site_xpos[self.site_id]
            R = d.site_xmat[self.site_id].reshape(3, 3)
            e_pos = p_target - p
            if R_target is not None:
                e_rot = rotation_log(R_target @ R.T)
                rows = None
            elif z_target is not None:
                e_rot = np.cross(R[:, 2], z_target)
                ang = np.arctan2(np.linalg.norm(e_rot), R[:, 2] @ z_target)
                rows = R[:, :2].T                       # rotations about x, y of the palm
                n = np.linalg.norm(e_rot)
                e_rot = e_rot * (ang / n if n > 1e-12 else 0.0)
            else:
                e_rot = None
            pe = float(np.linalg.norm(e_pos))
            re = 0.0 if e_rot is None else float(np.linalg.norm(e_rot))
            if best is None or pe + 0.1 * re < best[1] + 0.1 * best[2] - 1e-9:
                best, stall = (q.copy(), pe, re, it), 0
            else:
                stall += 1
            if pe < tol_pos and re < tol_rot:
                return IKResult(q, True, pe, re, it)
            if stall > 25:
                break
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site_id)
            Jp = self._jacp[:, self.dof_adr]
            Jr = self._jacr[:, self.dof_adr]
            if e_rot is None:
                J, e = Jp, e_pos
            elif rows is None:
                J, e = np.vstack([Jp, Jr]), np.concatenate([e_pos, e_rot])
            else:
                J, e = np.vstack([Jp, rows @ Jr]), np.concatenate([e_pos, rows @ e_rot])
            JJt = J @ J.T
            dq = J.T @ np.linalg.solve(JJt + damping ** 2 * np.eye(len(e)), e)
            step = np.max(np.abs(dq))
            if step > 0.4:
                dq *= 0.4 / step
            q = self.clamp(q + dq)
        q, pe, re, it = best
        return IKResult(q, pe < tol_pos and re < tol_rot, pe, re, it)

    def ik(self, target: np.ndarray, *, q0: np.ndarray | None = None,
           approach: np.ndarray | None = None, tol_pos: float = 1e-4, tol_rot: float = 1e-3,
           max_iter: int = 150, restarts: int = 30, damping: float = 0.02,
           rng: np.random.Generator | None = None) -> IKResult:
        """Joint angles that put the palm at `target`.

        target: a 4x4 robot_T_palm (full pose) or a point (3,); with a point, `approach` (3,)
        constrains only the palm normal (palm z axis) to that direction, free roll; without
        it only the position counts. Tries q0 (warm start), then HOME_Q, then `restarts`
        random postures drawn from `rng` (seeded 0 when None); returns the best attempt.
        """
        target = np.asarray(target, float)
        if target.shape == (4, 4):
            p_t, R_t, z_t = target[:3, 3], target[:3, :3], None
        elif target.shape == (3,):
            p_t, R_t = target, None
            z_t = None if approach is None else np.asarray(approach, float) / np.linalg.norm(
                approach)
        else:
            raise DemograspError(f"IK target must be 4x4 or (3,), got shape {target.shape}")
        rng = np.random.default_rng(0) if rng is None else rng
        starts = ([] if q0 is None else [np.asarray(q0, float)]) + [HOME_Q]
        best = None
        for k in range(len(starts) + restarts):
            q_init = starts[k] if k < len(starts) else self.random_q(rng)
            res = self._solve(q_init, p_t, R_t, z_t, tol_pos, tol_rot, max_iter, damping)
            if res.success:
                return res
            if best is None or res.pos_err + 0.1 * res.rot_err < best.pos_err + 0.1 * best.rot_err:
                best = res
        return best

    def reachable(self, points: np.ndarray, approach: np.ndarray | None = None, *,
                  tol_pos: float = 1e-3, tol_rot: float = 0.02, restarts: int = 6
                  ) -> np.ndarray:
        """Which palm positions (N, 3) the arm reaches (kinematics only: joint limits, no
        collisions); with `approach` (3,) or (N, 3) the palm normal must point that way.
        Solves in order, warm-starting from the last solution. A point the arm reaches only
        with a joint at its limit can be missed: of the palm positions of 3000 random postures,
        6 restarts missed 11 (3 restarts 22), none of those drawn 0.2 rad inside the limits."""
        pts = np.asarray(points, float).reshape(-1, 3)
        appr = None
        if approach is not None:
            appr = np.broadcast_to(np.asarray(approach, float), pts.shape)
        out = np.zeros(len(pts), bool)
        far = np.linalg.norm(pts - SHOULDER, axis=1) > MAX_REACH
        q_prev = None
        rng = np.random.default_rng(0)
        for i in np.flatnonzero(~far):
            res = self.ik(pts[i], q0=q_prev, approach=None if appr is None else appr[i],
                          tol_pos=tol_pos, tol_rot=tol_rot, max_iter=60, restarts=restarts,
                          rng=rng)
            out[i] = res.success
            if res.success:
                q_prev = res.q
        return out


@lru_cache(maxsize=1)
def default_arm() -> Arm:
    """A shared Arm on the robot-only model (kinematics only)."""
    return Arm()


def reachable(points: np.ndarray, approach: np.ndarray | None = None) -> np.ndarray:
    """bool (N,): can the PA10 + BH8 palm reach each robot-frame point (N, 3)? With
    `approach` (3,) or (N, 3) the palm normal must also point that way. For the learner's
    `--reward reach`."""
    return default_arm().reachable(points, approach)
