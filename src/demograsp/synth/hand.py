"""The demonstrator's right hand: an articulated MJCF model and its grasp postures.

Why: the posture stage (SPEC §4, paper section IV-C) classifies cylindrical, spherical, pinch
and lateral grasps from how the hand *looks*, so the studio hand needs real fingers whose
joints take those postures, and pre-shapes during the reach (a person opens the hand to the
coming grasp's aperture before contact; Jeannerod's reach-to-grasp).

Hand frame (the mocap body `hand`): origin at the palm centre on the palm's skin surface,
+x toward the fingers, +z the palm normal (the way the palm faces), thumb on the -y side (a
right hand). Joint angles are radians; positive flexion curls toward the palm.
"""

from __future__ import annotations

import numpy as np

from demograsp.scene import GRASP_TYPES

PALM_HALF = (0.046, 0.041, 0.013)           # palm box half sizes (m)
# finger name -> (MCP position (x, y) in the hand frame, phalanx lengths, radius)
FINGERS: dict[str, tuple[tuple[float, float], tuple[float, float, float], float]] = {
    "index": ((0.046, -0.029), (0.043, 0.025, 0.019), 0.0090),
    "middle": ((0.050, -0.0095), (0.047, 0.029, 0.021), 0.0092),
    "ring": ((0.047, 0.0105), (0.044, 0.027, 0.020), 0.0087),
    "little": ((0.041, 0.029), (0.035, 0.021, 0.018), 0.0078),
}
THUMB_BASE = (-0.028, -0.030)
THUMB_LENGTHS = (0.046, 0.032, 0.027)
THUMB_RADIUS = 0.0115

JOINTS: tuple[str, ...] = tuple(
    [f"{f}_{j}" for f in FINGERS for j in ("abd", "mcp", "pip", "dip")]
    + ["th_abd", "th_rot", "th_flex", "th_mcp", "th_ip"])


def _f(index, middle, ring, little):
    return {"index": index, "middle": middle, "ring": ring, "little": little}


def _posture(abd, mcp, pip, dip, thumb) -> dict[str, float]:
    q = {}
    for f in FINGERS:
        q[f"{f}_abd"], q[f"{f}_mcp"], q[f"{f}_pip"], q[f"{f}_dip"] = \
            abd[f], mcp[f], pip[f], dip[f]
    q.update(zip(("th_abd", "th_rot", "th_flex", "th_mcp", "th_ip"), thumb))
    return q


# the postures: a relaxed open hand, and the four grasp types of scene.GRASP_TYPES
POSTURES: dict[str, dict[str, float]] = {
    "open": _posture(_f(-0.10, -0.03, 0.04, 0.12), _f(0.15, 0.18, 0.22, 0.28),
                     _f(0.20, 0.22, 0.25, 0.28), _f(0.10, 0.10, 0.12, 0.14),
                     (0.35, 0.2, -0.1, 0.10, 0.10)),
    "cylindrical": _posture(_f(-0.02, 0.0, 0.02, 0.05), _f(0.95, 1.00, 1.05, 1.10),
                            _f(1.25, 1.30, 1.30, 1.30), _f(0.65, 0.70, 0.70, 0.70),
                            (0.95, 0.60, 0.45, 0.40, 0.35)),
    "spherical": _posture(_f(-0.28, -0.08, 0.12, 0.30), _f(0.65, 0.65, 0.65, 0.68),
                          _f(0.65, 0.70, 0.70, 0.70), _f(0.45, 0.45, 0.45, 0.45),
                          (1.05, 0.70, 0.25, 0.30, 0.30)),
    # pinch: thumb and index tips 14 mm apart (two finger-pad radii), fitted numerically
    # through the hand's forward kinematics; the other fingers curled out of the way
    "pinch": _posture(_f(-0.02, 0.02, 0.06, 0.10), _f(1.04, 1.35, 1.40, 1.40),
                      _f(0.84, 1.55, 1.55, 1.50), _f(0.52, 0.95, 0.95, 0.90),
                      (0.64, 0.50, 0.50, 0.37, 0.33)),
    "lateral": _posture(_f(0.0, 0.0, 0.0, 0.02), _f(0.12, 0.10, 0.10, 0.12),
                        _f(0.06, 0.05, 0.05, 0.06), _f(0.02, 0.02, 0.02, 0.02),
                        (0.15, 0.05, 0.55, 0.25, 0.15)),
}
assert all(g in POSTURES for g in GRASP_TYPES)

# where on the hand the grasp point sits (hand frame): the palm for power grasps, between the
# thumb and index tips for the pinch, the finger base for the flat hand
GRASP_CONTACT: dict[str, np.ndarray] = {
    "cylindrical": np.array([0.0, 0.0, 0.0]),
    "spherical": np.array([0.0, 0.0, 0.0]),
    "pinch": np.array([0.041, -0.025, 0.062]),      # midway between the two tips
    "lateral": np.array([0.050, 0.0, 0.0]),
}


def posture_vector(name: str) -> np.ndarray:
    """Joint angles of a posture in `JOINTS` order."""
    return np.array([POSTURES[name][j] for j in JOINTS])


def preshape(grasp_type: str, aperture: np.ndarray) -> np.ndarray:
    """Blend open -> grasp: aperture 0 = open hand, 1 = the closed grasp. Vectorised over an
    (N,) aperture array -> (N, len(JOINTS))."""
    a = np.clip(np.asarray(aperture, float), 0.0, 1.0)[..., None]
    return (1 - a) * posture_vector("open") + a * posture_vector(grasp_type)


def _capsule(name: str, length: float, radius: float, material: str) -> str:
    return (f'<geom name="{name}" type="capsule" fromto="0 0 0 {length:.4f} 0 0" '
            f'size="{radius:.4f}" material="{material}"/>')


def hand_mjcf(material: str = "skin", nail_material: str = "nail") -> str:
    """The hand as an MJCF <body> (mocap) with fingers; every geom is named `hand_*`, so the
    segmentation mask of the hand is the set of geoms with that prefix."""
    px, py, pz = PALM_HALF
    parts = [f'<body name="hand" mocap="true">',
             '<site name="palm_centre" pos="0 0 0" size="0.004"/>',
             f'<geom name="hand_palm" type="box" pos="0 0 {-pz:.4f}" '
             f'size="{px - 0.006:.4f} {py - 0.011:.4f} {pz:.4f}" material="{material}"/>',
             f'<geom name="hand_side_thumb" type="capsule" fromto="{-px + 0.008:.4f} {-py + 0.011:.4f}'
             f' {-pz:.4f} {px - 0.008:.4f} {-py + 0.011:.4f} {-pz:.4f}" size="{pz:.4f}" '
             f'material="{material}"/>',
             f'<geom name="hand_side_little" type="capsule" fromto="{-px + 0.008:.4f} {py - 0.011:.4f}'
             f' {-pz:.4f} {px - 0.008:.4f} {py - 0.011:.4f} {-pz:.4f}" size="{pz:.4f}" '
             f'material="{material}"/>',
             f'<geom name="hand_knuckles" type="capsule" fromto="{px - 0.006:.4f} {-py + 0.011:.4f}'
             f' {-pz:.4f} {px - 0.006:.4f} {py - 0.011:.4f} {-pz:.4f}" size="{pz + 0.001:.4f}" '
             f'material="{material}"/>',
             f'<geom name="hand_heel" type="capsule" fromto="{-px + 0.008:.4f} {-py + 0.011:.4f}'
             f' {-pz:.4f} {-px + 0.008:.4f} {py - 0.011:.4f} {-pz:.4f}" size="{pz:.4f}" '
             f'material="{material}"/>',
             f'<geom name="hand_wrist" type="capsule" fromto="{-px:.4f} 0 {-pz:.4f} '
             f'{-px - 0.05:.4f} 0 {-pz - 0.004:.4f}" size="0.024" material="{material}"/>',
             f'<geom name="hand_thenar" type="ellipsoid" pos="{-0.012:.4f} {-0.022:.4f} '
             f'{-0.004:.4f}" size="0.028 0.016 0.011" euler="0 0 -40" material="{material}"/>']
    for f, ((mx, my), (l1, l2, l3), r) in FINGERS.items():
        parts.append(f'<body name="hand_{f}1" pos="{mx:.4f} {my:.4f} {-pz:.4f}">'
                     f'<joint name="{f}_abd" axis="0 0 1" range="-0.6 0.6"/>'
                     f'<joint name="{f}_mcp" axis="0 -1 0" range="-0.3 1.7"/>'
                     + _capsule(f"hand_{f}_p1", l1, r, material)
                     + f'<body name="hand_{f}2" pos="{l1:.4f} 0 0">'
                     f'<joint name="{f}_pip" axis="0 -1 0" range="0 1.9"/>'
                     + _capsule(f"hand_{f}_p2", l2, r * 0.93, material)
                     + f'<body name="hand_{f}3" pos="{l2:.4f} 0 0">'
                     f'<joint name="{f}_dip" axis="0 -1 0" range="0 1.4"/>'
                     + _capsule(f"hand_{f}_p3", l3, r * 0.85, material)
                     + f'<geom name="hand_{f}_nail" type="box" pos="{l3 * 0.7:.4f} 0 '
                     f'{-r * 0.62:.4f}" size="{r * 0.7:.4f} {r * 0.55:.4f} {r * 0.25:.4f}" '
                     f'material="{nail_material}"/>'
                     + '</body></body></body>')
    tx, ty = THUMB_BASE
    t1, t2, t3 = THUMB_LENGTHS
    r = THUMB_RADIUS
    parts.append(f'<body name="hand_thumb1" pos="{tx:.4f} {ty:.4f} {-pz:.4f}" euler="0 0 -52">'
                 '<joint name="th_abd" axis="0 -1 0" range="-0.2 1.5"/>'
                 '<joint name="th_rot" axis="1 0 0" range="-0.5 1.2"/>'
                 '<joint name="th_flex" axis="0 0 1" range="-0.5 1.2"/>'
                 + _capsule("hand_thumb_p1", t1, r, material)
                 + f'<body name="hand_thumb2" pos="{t1:.4f} 0 0">'
                 '<joint name="th_mcp" axis="0 -0.4 1" range="-0.2 1.2"/>'
                 + _capsule("hand_thumb_p2", t2, r * 0.9, material)
                 + f'<body name="hand_thumb3" pos="{t2:.4f} 0 0">'
                 '<joint name="th_ip" axis="0 -0.4 1" range="-0.2 1.3"/>'
                 + _capsule("hand_thumb_p3", t3, r * 0.82, material)
                 + f'<geom name="hand_thumb_nail" type="box" pos="{t3 * 0.7:.4f} 0 '
                 f'{-r * 0.6:.4f}" size="{r * 0.7:.4f} {r * 0.55:.4f} {r * 0.25:.4f}" '
                 f'material="{nail_material}"/>'
                 + '</body></body></body>')
    parts.append('</body>')
    return "\n".join(parts)
