"""The studio's MuJoCo world: table, objects, demonstrator, lights and the robot's stereo head.

Built as an MJCF string in Python (plus the texture PNGs of `synth/assets/` passed as MuJoCo
assets) from the numbers of `demograsp.scene`, so the studio and the robot share one world.
The cameras are exact pinhole cameras; `StudioCameras` turns them into the OpenCV calibration
(`StereoCamera`, zero distortion) and `robot_T_left` that a recording carries.

MuJoCo cameras look along their -z with +y up; OpenCV cameras look along +z with +y down, so a
MuJoCo camera's x/y axes are the OpenCV camera's x and -y. MuJoCo's principal point is the
image centre in continuous coordinates, i.e. pixel ((w - 1) / 2, (h - 1) / 2) in OpenCV's
integer-centred pixels (checked against a rendered marker in tests/test_synth_render.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from demograsp import scene
from demograsp.geometry.camera import StereoCamera
from demograsp.geometry.transforms import invert_transform, look_at
from demograsp.synth import hand as hand_model
from demograsp.synth.meshes import bottle_profile, box_mesh, lathe_mesh
from demograsp.synth.textures import ATLAS_LAYOUT, texture_png_bytes

# The studio aims the scene's stereo head (scene.HEAD_LEFT_EYE) higher than scene.HEAD_LOOK_AT
# so that the demonstrator's face is in view (the tracker must not take the face for the
# hand) while the table's objects stay in view; the calibration written is exact either way.
STUDIO_LOOK_AT = np.array([0.62, 0.0, 0.33])

# demonstrator (seated across the table, facing -x; his right side is +y)
TORSO_POS = np.array([scene.DEMONSTRATOR_X + 0.02, 0.0, 0.0])
SHOULDER_OFFSET = np.array([-0.04, 0.19, 0.26])      # right shoulder from TORSO_POS
HEAD_OFFSET = np.array([-0.03, 0.0, 0.47])
UPPER_ARM = 0.30
FOREARM = 0.25                                       # elbow to the wrist point
WRIST_IN_HAND = np.array([-hand_model.PALM_HALF[0] - 0.045, 0.0, -hand_model.PALM_HALF[2]])


@dataclass(frozen=True)
class Appearance:
    """Colours and lighting of one recording (all drawn from the recording's seed)."""

    skin_rgb: tuple[float, float, float] = (0.86, 0.62, 0.50)
    sleeve_rgb: tuple[float, float, float] = (0.20, 0.30, 0.55)
    hair_rgb: tuple[float, float, float] = (0.15, 0.10, 0.07)
    light_diffuse: float = 0.65
    light_rgb: tuple[float, float, float] = (1.0, 0.97, 0.92)
    ambient: float = 0.30
    light_dir: tuple[float, float, float] = (0.3, -0.2, -1.0)


SKIN_TONES: dict[str, tuple[float, float, float]] = {
    "light": (0.92, 0.72, 0.60), "medium": (0.86, 0.62, 0.50), "tan": (0.76, 0.52, 0.38),
    "brown": (0.55, 0.36, 0.25), "dark": (0.38, 0.25, 0.18),
}
SLEEVES: dict[str, tuple[float, float, float]] = {
    "blue": (0.20, 0.30, 0.55), "red": (0.60, 0.12, 0.12), "green": (0.18, 0.42, 0.25),
    "grey": (0.45, 0.45, 0.47), "black": (0.08, 0.08, 0.09), "white": (0.85, 0.85, 0.83),
}


def parse_color(value: str | tuple | None, table: dict[str, tuple[float, float, float]],
                what: str) -> tuple[float, float, float] | None:
    """A named colour, an 'r,g,b' string (0-1 or 0-255) or a tuple; None passes through."""
    from demograsp.errors import DemograspError

    if value is None:
        return None
    if isinstance(value, str):
        if value in table:
            return table[value]
        try:
            rgb = tuple(float(v) for v in value.split(","))
        except ValueError:
            rgb = ()
        if len(rgb) != 3:
            raise DemograspError(f"{what} must be one of {', '.join(table)} or 'r,g,b', "
                                 f"not {value!r}")
        value = rgb
    rgb = tuple(float(v) for v in value)
    if max(rgb) > 1.0:
        rgb = tuple(v / 255.0 for v in rgb)
    return rgb  # type: ignore[return-value]


@dataclass
class StudioCameras:
    """The robot's stereo head: pinhole intrinsics for `size`, poses in the robot frame."""

    size: tuple[int, int] = scene.DEFAULT_IMAGE_SIZE
    hfov_deg: float = scene.DEFAULT_HFOV_DEG
    left_eye: np.ndarray = field(default_factory=lambda: scene.HEAD_LEFT_EYE.copy())
    target: np.ndarray = field(default_factory=lambda: STUDIO_LOOK_AT.copy())
    baseline: float = scene.STEREO_BASELINE

    @property
    def fx(self) -> float:
        return (self.size[0] / 2) / np.tan(np.radians(self.hfov_deg) / 2)

    @property
    def fovy_deg(self) -> float:
        return float(2 * np.degrees(np.arctan((self.size[1] / 2) / self.fx)))

    @property
    def K(self) -> np.ndarray:
        w, h = self.size
        return np.array([[self.fx, 0, (w - 1) / 2], [0, self.fx, (h - 1) / 2], [0, 0, 1.0]])

    @property
    def robot_T_left(self) -> np.ndarray:
        return look_at(self.left_eye, self.target)

    @property
    def robot_T_right(self) -> np.ndarray:
        T = self.robot_T_left.copy()
        T[:3, 3] = T[:3, 3] + T[:3, 0] * self.baseline     # along the left camera's +x
        return T

    def stereo_camera(self) -> StereoCamera:
        right_T_left = invert_transform(self.robot_T_right) @ self.robot_T_left
        return StereoCamera(self.K, np.zeros(5), self.K, np.zeros(5), right_T_left[:3, :3],
                            right_T_left[:3, 3], self.size)

    def mjcf(self) -> str:
        out = []
        for name, T in (("left", self.robot_T_left), ("right", self.robot_T_right)):
            x, y = T[:3, 0], -T[:3, 1]
            out.append(f'<camera name="{name}" pos="{_v(T[:3, 3])}" xyaxes="{_v(x)} {_v(y)}" '
                       f'fovy="{self.fovy_deg:.6f}"/>')
        return "\n".join(out)


def _v(a) -> str:
    return " ".join(f"{float(x):.6f}" for x in np.ravel(a))


def _rgba(rgb, a: float = 1.0) -> str:
    return _v(list(rgb) + [a])


def object_mjcf(name: str, pose: tuple[float, float, float, float]) -> str:
    """A static body for a studio object standing on the table at (x, y, z, yaw)."""
    spec = scene.object_spec(name)
    x, y, z, yaw = pose
    inner = [f'<geom name="obj_{name}" type="mesh" mesh="{name}" material="{name}"/>']
    if name == "bottle":
        r, h = spec.size
        inner.append(f'<geom name="obj_bottle_cap" type="cylinder" size="{0.42 * r:.4f} '
                     f'{0.03 * h:.4f}" pos="0 0 {0.97 * h:.4f}" rgba="0.9 0.15 0.1 1"/>')
    return (f'<body name="{name}" pos="{x:.5f} {y:.5f} {z:.5f}" euler="0 0 {np.degrees(yaw):.4f}">'
            + "".join(inner) + "</body>")


def object_assets() -> tuple[list[str], dict[str, bytes]]:
    """MJCF asset lines (textures, materials, meshes) for the three objects and the table."""
    lines, files = [], {}
    for name in ("wood", "bottle", "box", "book"):
        files[f"{name}.png"] = texture_png_bytes(name)
        lines.append(f'<texture name="{name}" type="2d" file="{name}.png"/>')
    lines.append('<material name="wood" texture="wood" specular="0.15" shininess="0.2"/>')
    for name in ("bottle", "box", "book"):
        lines.append(f'<material name="{name}" texture="{name}" specular="0.2" '
                     'shininess="0.3"/>')
    for name in ("box", "book"):
        lines.append(box_mesh(scene.OBJECTS[name].size, ATLAS_LAYOUT[name]).mjcf(name))
    r, h = scene.OBJECTS["bottle"].size
    lines.append(lathe_mesh(bottle_profile(r, h)).mjcf("bottle"))
    sx, sy = scene.TABLE_SIZE_XY
    full = {f: (0.0, 0.0, 1.0, 1.0) for f in ("+x", "-x", "+y", "-y", "+z", "-z")}
    lines.append(box_mesh((sx, sy, scene.TABLE_THICKNESS), full).mjcf("table"))
    return lines, files


def demonstrator_mjcf() -> str:
    """Torso (with head, face and resting left arm), right upper arm, forearm and the hand;
    each a mocap body the studio poses frame by frame."""
    hx, hy, hz = HEAD_OFFSET
    sx, sy, sz = SHOULDER_OFFSET
    return f"""
<body name="torso" mocap="true" pos="{_v(TORSO_POS)}">
  <geom name="torso_shirt" type="ellipsoid" size="0.11 0.19 0.27" pos="0 0 0.02" material="sleeve"/>
  <geom name="torso_shoulders" type="capsule" fromto="{sx:.3f} {-sy + 0.02:.3f} {sz - 0.02:.3f} {sx:.3f} {sy - 0.02:.3f} {sz - 0.02:.3f}" size="0.055" material="sleeve"/>
  <geom name="neck" type="capsule" fromto="{hx:.3f} 0 {sz:.3f} {hx:.3f} 0 {hz - 0.08:.3f}" size="0.045" material="skin"/>
  <geom name="head" type="ellipsoid" pos="{hx:.3f} 0 {hz:.3f}" size="0.085 0.078 0.105" material="skin"/>
  <geom name="hair" type="ellipsoid" pos="{hx + 0.018:.3f} 0 {hz + 0.035:.3f}" size="0.082 0.083 0.085" material="hair"/>
  <geom name="nose" type="ellipsoid" pos="{hx - 0.082:.3f} 0 {hz - 0.01:.3f}" size="0.018 0.012 0.022" material="skin"/>
  <geom name="eye_l" type="sphere" pos="{hx - 0.072:.3f} -0.030 {hz + 0.02:.3f}" size="0.011" rgba="0.95 0.95 0.95 1"/>
  <geom name="eye_r" type="sphere" pos="{hx - 0.072:.3f} 0.030 {hz + 0.02:.3f}" size="0.011" rgba="0.95 0.95 0.95 1"/>
  <geom name="pupil_l" type="sphere" pos="{hx - 0.081:.3f} -0.030 {hz + 0.02:.3f}" size="0.005" rgba="0.1 0.07 0.05 1"/>
  <geom name="pupil_r" type="sphere" pos="{hx - 0.081:.3f} 0.030 {hz + 0.02:.3f}" size="0.005" rgba="0.1 0.07 0.05 1"/>
  <geom name="mouth" type="capsule" fromto="{hx - 0.078:.3f} -0.018 {hz - 0.05:.3f} {hx - 0.078:.3f} 0.018 {hz - 0.05:.3f}" size="0.005" rgba="0.55 0.25 0.25 1"/>
  <geom name="left_upper_arm" type="capsule" fromto="{sx:.3f} {-sy:.3f} {sz:.3f} {sx + 0.02:.3f} {-sy - 0.03:.3f} {sz - 0.28:.3f}" size="0.042" material="sleeve"/>
</body>
<body name="upper_arm" mocap="true">
  <geom name="upper_arm" type="capsule" fromto="0 0 {-UPPER_ARM / 2:.4f} 0 0 {UPPER_ARM / 2:.4f}" size="0.043" material="sleeve"/>
</body>
<body name="forearm" mocap="true">
  <geom name="forearm" type="capsule" fromto="0 0 {-FOREARM / 2:.4f} 0 0 {FOREARM / 2 - 0.035:.4f}" size="0.034" material="sleeve"/>
  <geom name="cuff" type="cylinder" fromto="0 0 {FOREARM / 2 - 0.06:.4f} 0 0 {FOREARM / 2 - 0.03:.4f}" size="0.036" material="cuff"/>
</body>
{hand_model.hand_mjcf()}
"""


def world_mjcf(poses: dict[str, tuple[float, float, float, float]], cameras: StudioCameras,
               look: Appearance) -> tuple[str, dict[str, bytes]]:
    """The whole studio as (MJCF text, asset files) for `mujoco.MjModel.from_xml_string`."""
    asset_lines, files = object_assets()
    w, h = cameras.size
    lx, ly, lz = look.light_dir
    cx, cy = scene.TABLE_CENTER_XY
    tsx, tsy = scene.TABLE_SIZE_XY
    top = scene.TABLE_TOP_Z
    legs = "".join(
        f'<geom name="leg{i}" type="box" size="0.025 0.025 0.36" pos="{cx + ax * (tsx / 2 - 0.05):.3f} '
        f'{cy + ay * (tsy / 2 - 0.05):.3f} {top - 0.40:.3f}" rgba="0.35 0.22 0.14 1"/>'
        for i, (ax, ay) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))))
    skin = _rgba(look.skin_rgb)
    cuff = _rgba(np.asarray(look.sleeve_rgb) * 0.75)
    nail = _rgba(np.clip(np.asarray(look.skin_rgb) * 1.08 + 0.06, 0, 1))
    objects = "\n".join(object_mjcf(n, p) for n, p in poses.items())
    xml = f"""<mujoco model="demograsp_studio">
<compiler angle="degree"/>
<visual>
  <global offwidth="{max(w, 64)}" offheight="{max(h, 64)}"/>
  <quality shadowsize="0" offsamples="0"/>
  <headlight ambient="{look.ambient:.3f} {look.ambient:.3f} {look.ambient:.3f}" diffuse="0.25 0.25 0.25" specular="0.05 0.05 0.05"/>
  <map znear="0.02" zfar="20"/>
</visual>
<asset>
  {chr(10).join(asset_lines)}
  <material name="skin" rgba="{skin}" specular="0.15" shininess="0.25"/>
  <material name="nail" rgba="{nail}" specular="0.4" shininess="0.6"/>
  <material name="sleeve" rgba="{_rgba(look.sleeve_rgb)}" specular="0.05" shininess="0.05"/>
  <material name="cuff" rgba="{cuff}" specular="0.05" shininess="0.05"/>
  <material name="hair" rgba="{_rgba(look.hair_rgb)}" specular="0.1"/>
</asset>
<worldbody>
  <light name="key" directional="true" castshadow="false" pos="0.5 0 3" dir="{lx:.3f} {ly:.3f} {lz:.3f}" diffuse="{_v(np.asarray(look.light_rgb) * look.light_diffuse)}" specular="0.2 0.2 0.2"/>
  <light name="fill" directional="true" castshadow="false" pos="0 0 3" dir="0.6 0.3 -0.6" diffuse="{_v(np.asarray(look.light_rgb) * look.light_diffuse * 0.35)}" specular="0 0 0"/>
  <geom name="floor" type="plane" size="4 4 0.1" pos="0 0 {top - 0.76:.3f}" rgba="0.42 0.42 0.45 1"/>
  <geom name="wall" type="box" size="0.02 3 2" pos="1.75 0 0.5" rgba="0.62 0.66 0.70 1"/>
  <geom name="table" type="mesh" mesh="table" material="wood" pos="{cx:.3f} {cy:.3f} {top - scene.TABLE_THICKNESS:.3f}"/>
  {legs}
  {objects}
  {demonstrator_mjcf()}
  <body name="marker" mocap="true" pos="0 0 -5"><geom name="marker" type="sphere" size="0.006" rgba="1 0 1 1"/></body>
  {cameras.mjcf()}
</worldbody>
</mujoco>"""
    return xml, files
