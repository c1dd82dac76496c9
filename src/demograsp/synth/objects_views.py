"""Training views of the studio's objects for the SIFT object models (SPEC §6).

Why: the paper trains each known object offline from images; for studio recordings the
training images must show the same printed textures the studio renders. Each object is
rendered alone on a plain grey ground from `n_views` viewpoints around it (azimuth all round,
elevations like the robot's head sees, distance filling the frame), lit like the studio.
Output: DIR/<object>/view_XX.png and DIR/<object>/views.csv (azimuth_deg, elevation_deg,
distance_m of each view).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from demograsp import scene
from demograsp.io import atomic_path, write_csv
from demograsp.synth.world import object_assets, object_mjcf

os.environ.setdefault("MUJOCO_GL", "egl")


def _object_world(name: str, size: tuple[int, int]) -> tuple[str, dict[str, bytes]]:
    lines, files = object_assets()
    w, h = size
    xml = f"""<mujoco model="object_{name}">
<compiler angle="degree"/>
<visual><global offwidth="{w}" offheight="{h}" fovy="40"/><quality shadowsize="0"/>
<headlight ambient="0.35 0.35 0.35" diffuse="0.3 0.3 0.3" specular="0.05 0.05 0.05"/>
<map znear="0.01" zfar="20"/></visual>
<asset>{chr(10).join(lines)}</asset>
<worldbody>
<light directional="true" castshadow="false" dir="0.3 -0.2 -1" diffuse="0.6 0.6 0.6"/>
<geom name="ground" type="plane" size="2 2 0.1" rgba="0.55 0.55 0.57 1"/>
{object_mjcf(name, (0.0, 0.0, 0.0, 0.0))}
</worldbody></mujoco>"""
    return xml, files


def write_object_views(dir: str | Path, n_views: int = 8, size: tuple[int, int] = (640, 480),
                       seed: int = 0, objects: tuple[str, ...] | None = None,
                       elevation_deg: tuple[float, float] = (25.0, 65.0),
                       distance_scale: tuple[float, float] = (0.95, 1.25),
                       cylinder_views: int | None = None,
                       resample: float = 1.0) -> list[Path]:
    """Render `n_views` PNG training views of each studio object into DIR/<object>/; returns
    the written image paths. Viewpoints: azimuths evenly round plus a seeded jitter,
    elevations drawn from `elevation_deg`, distance `distance_scale` times the one at which
    the object's largest extent fills the frame's height (1.0: fills it; 2.5: about 40 %).
    `cylinder_views`: views of cylinders (a wrap-around label shows only a strip of itself
    from any one side, so it needs more azimuths than a box); default `n_views`.
    `resample` > 1: each view is shrunk by that factor and enlarged back (area, then
    bicubic), so its detail matches a lower-resolution camera's frame enlarged for SIFT."""
    import mujoco

    out = Path(dir)
    rng = np.random.default_rng(seed)
    written: list[Path] = []
    for name in objects or tuple(scene.OBJECTS):
        spec = scene.object_spec(name)
        xml, files = _object_world(name, size)
        model = mujoco.MjModel.from_xml_string(xml, files)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        renderer = mujoco.Renderer(model, size[1], size[0])
        extent = max(spec.size) if spec.shape == "box" else max(2 * spec.size[0], spec.size[1])
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        nv = int(cylinder_views or n_views) if spec.shape == "cylinder" else int(n_views)
        jitter = min(15.0, 180.0 / nv)
        az = np.linspace(0, 360, nv, endpoint=False) + rng.uniform(-jitter, jitter, nv)
        el = rng.uniform(float(elevation_deg[0]), float(elevation_deg[1]), nv)
        dist = extent / np.tan(np.radians(20)) * rng.uniform(float(distance_scale[0]),
                                                            float(distance_scale[1]), nv)
        try:
            for k in range(nv):
                cam = mujoco.MjvCamera()
                cam.type = mujoco.mjtCamera.mjCAMERA_FREE
                cam.lookat[:] = (0.0, 0.0, spec.height / 2)
                cam.azimuth, cam.elevation = float(az[k]), -float(el[k])
                cam.distance = float(dist[k])
                renderer.update_scene(data, camera=cam)
                img = np.ascontiguousarray(renderer.render()[:, :, ::-1])
                if resample > 1.0:
                    small = cv2.resize(img, (max(1, round(size[0] / resample)),
                                             max(1, round(size[1] / resample))),
                                       interpolation=cv2.INTER_AREA)
                    img = cv2.resize(small, tuple(size), interpolation=cv2.INTER_CUBIC)
                p = folder / f"view_{k:02d}.png"
                with atomic_path(p) as tmp:
                    cv2.imwrite(str(tmp), img)
                written.append(p)
        finally:
            renderer.close()
        write_csv(folder / "views.csv", {"image": [f"view_{k:02d}.png" for k in range(nv)],
                                         "azimuth_deg": az % 360, "elevation_deg": el,
                                         "distance_m": dist})
    return written
