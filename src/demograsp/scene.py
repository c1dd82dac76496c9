"""The shared world: where the robot, the table, the objects and the cameras are.

The studio (synth/) renders demonstrations in this world and the robot (robot/) executes skills
in it, so both read these numbers. Frame `robot`: origin at the PA10 base, x forward (toward the
demonstrator), y to the robot's left, z up, metres. The table top is the plane z = TABLE_TOP_Z.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# grasp types (posture classes); names are used in files and configs
GRASP_TYPES: tuple[str, ...] = ("cylindrical", "spherical", "pinch", "lateral")

TABLE_TOP_Z = 0.0                     # table top height in the robot frame
TABLE_CENTER_XY = (0.55, 0.0)         # table centre
TABLE_SIZE_XY = (0.80, 1.00)          # full extent in x and y
TABLE_THICKNESS = 0.04
DEMONSTRATOR_X = 1.15                 # the person stands across the table, facing -x


@dataclass(frozen=True)
class ObjectSpec:
    """A studio/robot object: shape, size (m), mass (kg), default grasp and approach."""

    name: str
    shape: str                        # "cylinder" | "box"
    size: tuple[float, ...]           # cylinder: (radius, height); box: (sx, sy, sz) full sizes
    mass: float
    grasp_type: str                   # default grasp type for demonstrations of this object
    approach: str                     # "ascending" | "descending" | "curved" (paper §V)
    grasp_height: float               # palm-centre height above the table at the grasp
    default_xy: tuple[float, float] = (0.55, 0.0)
    friction: float = 1.0
    extra: dict = field(default_factory=dict)

    @property
    def height(self) -> float:
        return self.size[1] if self.shape == "cylinder" else self.size[2]


OBJECTS: dict[str, ObjectSpec] = {
    "bottle": ObjectSpec("bottle", "cylinder", (0.035, 0.22), 0.30, "cylindrical", "ascending",
                         grasp_height=0.11, default_xy=(0.55, 0.12)),
    "box": ObjectSpec("box", "box", (0.07, 0.07, 0.09), 0.15, "spherical", "descending",
                      grasp_height=0.09, default_xy=(0.55, 0.0)),
    "book": ObjectSpec("book", "box", (0.15, 0.11, 0.04), 0.25, "lateral", "curved",
                       grasp_height=0.03, default_xy=(0.55, -0.14)),
}

# Stereo head: the left camera's optical centre and the point it looks at, robot frame.
STEREO_BASELINE = 0.10
HEAD_LEFT_EYE = np.array([-0.10, 0.05, 0.78])
HEAD_LOOK_AT = np.array([0.60, 0.0, 0.05])
DEFAULT_IMAGE_SIZE = (640, 480)
DEFAULT_HFOV_DEG = 60.0
DEFAULT_FPS = 25.0


def hand_workspace(margin: float = 0.1, max_height: float = 0.42
                   ) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
    """Robot-frame box ((x0, x1), (y0, y1), (z0, z1)) where a demonstrating hand can be: over
    the table (+ `margin`) up to the demonstrator's side, from just below the table top to
    `max_height` above it -- below the demonstrator's face (about 0.5 m up)."""
    cx, cy = TABLE_CENTER_XY
    sx, sy = TABLE_SIZE_XY
    z0 = TABLE_TOP_Z
    return ((cx - sx / 2 - margin, min(cx + sx / 2 + margin, DEMONSTRATOR_X - 0.05)),
            (cy - sy / 2 - margin, cy + sy / 2 + margin), (z0 - 0.05, z0 + max_height))


def object_spec(name: str) -> ObjectSpec:
    from demograsp.errors import DemograspError

    try:
        return OBJECTS[name]
    except KeyError:
        raise DemograspError(f"unknown object {name!r}; known: {', '.join(OBJECTS)}") from None
