"""Posing the demonstrator: palm pose + posture -> torso, arm and finger placement in MuJoCo.

Why kinematic posing instead of physics: the truth must be exact (the palm centre is where the
motion planner put it), so the hand is a mocap body placed at the planned palm pose, and the
arm is fitted to it with analytic two-link inverse kinematics (shoulder -> elbow -> wrist, the
elbow swivelled down and outward as people hold it). When the wrist is beyond the arm's reach
the upper body leans toward it, as a person leans over a table.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from demograsp.synth import hand as hand_model
from demograsp.synth.world import (FOREARM, SHOULDER_OFFSET, TORSO_POS, UPPER_ARM,
                                   WRIST_IN_HAND)


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is `direction` (for capsules along their body's z)."""
    z = direction / np.linalg.norm(direction)
    a = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def arm_chain(wrist: np.ndarray, reach_margin: float = 0.985
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(torso position, shoulder, elbow) for a wrist point in the robot frame."""
    torso = TORSO_POS.copy()
    shoulder = torso + SHOULDER_OFFSET
    d_vec = wrist - shoulder
    d = np.linalg.norm(d_vec)
    reach = reach_margin * (UPPER_ARM + FOREARM)
    if d > reach:                                    # lean the upper body toward the target
        lean = d_vec / d * (d - reach)
        torso = torso + lean
        shoulder = shoulder + lean
        d_vec = wrist - shoulder
        d = np.linalg.norm(d_vec)
    d = max(d, abs(UPPER_ARM - FOREARM) + 1e-3)
    u = d_vec / np.linalg.norm(d_vec)
    cos_a = np.clip((UPPER_ARM ** 2 + d ** 2 - FOREARM ** 2) / (2 * UPPER_ARM * d), -1, 1)
    swivel = np.array([0.15, 0.55, -1.0])            # elbow down and out to the right (+y)
    v = swivel - u * (swivel @ u)
    v /= np.linalg.norm(v)
    elbow = shoulder + UPPER_ARM * (cos_a * u + np.sqrt(1 - cos_a ** 2) * v)
    return torso, shoulder, elbow


class DemonstratorPoser:
    """Writes a palm pose and a finger posture into a MuJoCo model's mocap bodies and joints."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        bid = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)
               for n in ("torso", "upper_arm", "forearm", "hand", "marker")}
        self.mocap = {n: int(model.body_mocapid[b]) for n, b in bid.items()}
        self.qadr = np.array([model.jnt_qposadr[mujoco.mj_name2id(
            model, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in hand_model.JOINTS])
        hand_geoms = [g for g in range(model.ngeom)
                      if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
                          ).startswith("hand_")]
        self.hand_geoms = np.array(hand_geoms)
        self.marker_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "marker")

    def _set(self, data: mujoco.MjData, name: str, pos: np.ndarray, R: np.ndarray) -> None:
        k = self.mocap[name]
        data.mocap_pos[k] = pos
        data.mocap_quat[k] = _quat_wxyz(R)

    def pose(self, data: mujoco.MjData, palm: np.ndarray, R_palm: np.ndarray,
             posture: np.ndarray) -> None:
        """Place everything; `palm` is the palm centre (robot frame), `R_palm` the hand frame's
        axes as columns, `posture` joint angles in `hand.JOINTS` order."""
        wrist = palm + R_palm @ WRIST_IN_HAND
        torso, shoulder, elbow = arm_chain(wrist)
        self._set(data, "torso", torso, np.eye(3))
        self._set(data, "upper_arm", (shoulder + elbow) / 2, _z_to(elbow - shoulder))
        self._set(data, "forearm", (elbow + wrist) / 2, _z_to(wrist - elbow))
        self._set(data, "hand", palm, R_palm)
        data.qpos[self.qadr] = posture
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_camlight(self.model, data)       # camera poses (mj_kinematics skips them)

    def place_marker(self, data: mujoco.MjData, p: np.ndarray) -> None:
        data.mocap_pos[self.mocap["marker"]] = p
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_camlight(self.model, data)
