"""Rigid 4x4 transforms. `a_T_b @ [p_b, 1]` gives p_a. Points are (N, 3) arrays."""

from __future__ import annotations

import numpy as np


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 transform from a 3x3 rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, float)
    T[:3, 3] = np.asarray(t, float).reshape(3)
    return T


def invert_transform(a_T_b: np.ndarray) -> np.ndarray:
    """b_T_a from a_T_b (uses R^T, no general inverse)."""
    R = a_T_b[:3, :3]
    t = a_T_b[:3, 3]
    return make_transform(R.T, -R.T @ t)


def apply_transform(a_T_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Map points (N, 3) or (3,) in frame b to frame a."""
    p = np.asarray(p_b, float)
    out = p.reshape(-1, 3) @ a_T_b[:3, :3].T + a_T_b[:3, 3]
    return out.reshape(p.shape)


def yaw_transform(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """Pose of an object standing on the table: translation plus rotation about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return make_transform(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), [x, y, z])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])
            ) -> np.ndarray:
    """world_T_camera for an OpenCV camera (x right, y down, z forward) at `eye` looking at
    `target`."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=1), eye)


def load_transform(path) -> np.ndarray:
    """A 4x4 transform from a JSON file holding a nested list (e.g. `robot_T_left`)."""
    import json
    from pathlib import Path

    from demograsp.errors import DemograspError

    try:
        T = np.asarray(json.loads(Path(path).read_text()), float)
    except (OSError, ValueError) as exc:     # JSONDecodeError is a ValueError
        raise DemograspError(f"cannot read a 4x4 matrix ({exc})", path) from None
    if T.shape != (4, 4):
        raise DemograspError("must hold a 4x4 nested list", path)
    return T
