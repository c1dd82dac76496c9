"""Textured meshes for the studio objects: boxes with one atlas cell per face, lathe solids.

Why meshes: MuJoCo maps a 2D texture onto primitive geoms without per-face control, so the
printed labels that SIFT must find would be smeared; a mesh with explicit texture coordinates
puts each printed face exactly where it belongs. Arrays: vertices (N, 3) metres in the object's
frame, texcoords (N, 2) with v = 0 at the image's top row (as MuJoCo maps PNG textures: the
rendered labels read upright), faces (M, 3) int counter-clockwise seen from outside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Mesh:
    vertex: np.ndarray      # (N, 3)
    texcoord: np.ndarray    # (N, 2)
    face: np.ndarray        # (M, 3)

    def mjcf(self, name: str) -> str:
        """A `<mesh>` element for MJCF's <asset> section."""
        def fmt(a: np.ndarray) -> str:
            return " ".join(f"{v:.6g}" for v in np.asarray(a).ravel())
        return (f'<mesh name="{name}" vertex="{fmt(self.vertex)}" '
                f'texcoord="{fmt(self.texcoord)}" face="{" ".join(map(str, self.face.ravel()))}"'
                f' inertia="shell"/>')


# per face: outward normal axis, sign, and the two in-plane axes (u axis, v axis) chosen so
# that the printed image reads upright when looked at from outside
_FACES = {
    "+x": (0, +1, (1, +1), (2, -1)), "-x": (0, -1, (1, -1), (2, -1)),
    "+y": (1, +1, (0, -1), (2, -1)), "-y": (1, -1, (0, +1), (2, -1)),
    "+z": (2, +1, (0, +1), (1, -1)), "-z": (2, -1, (0, +1), (1, +1)),
}


def box_mesh(size: tuple[float, float, float], atlas: dict[str, tuple[float, float, float,
             float]], base_at_origin: bool = True) -> Mesh:
    """Box of full `size`, each face textured by its atlas cell (x0, y0, x1, y1) in image
    fractions. With `base_at_origin` the box stands on z = 0 (objects rest on the table)."""
    half = np.asarray(size, float) / 2
    V, UV, F = [], [], []
    for name, (ax, sign, (ua, us), (va, vs)) in _FACES.items():
        x0, y0, x1, y1 = atlas[name]
        base = len(V)
        for a, b in ((0, 0), (1, 0), (1, 1), (0, 1)):   # (u, v) corners of the cell
            p = np.zeros(3)
            p[ax] = sign * half[ax]
            p[ua] = us * half[ua] * (2 * a - 1)
            p[va] = vs * half[va] * (2 * b - 1)
            V.append(p)
            UV.append((x0 + a * (x1 - x0), y0 + b * (y1 - y0)))
        # orient triangles so the normal points outward
        p0, p1, p2 = (np.asarray(V[base + k]) for k in range(3))
        n = np.cross(p1 - p0, p2 - p0)
        tri = [(0, 1, 2), (0, 2, 3)] if n[ax] * sign > 0 else [(0, 2, 1), (0, 3, 2)]
        F.extend([(base + i, base + j, base + k) for i, j, k in tri])
    V = np.asarray(V)
    if base_at_origin:
        V[:, 2] += half[2]
    return Mesh(V, np.asarray(UV, float), np.asarray(F, int))


def lathe_mesh(profile: np.ndarray, segments: int = 48, v_range: tuple[float, float] = (0, 1)
               ) -> Mesh:
    """Solid of revolution about z from a profile (K, 2) of (radius, z), bottom to top; the
    texture wraps once around (u = angle / 2 pi) and runs top to bottom in v by height.
    Closed by flat caps at both ends."""
    prof = np.asarray(profile, float)
    r, z = prof[:, 0], prof[:, 1]
    zmin, zmax = z.min(), z.max()
    ang = np.linspace(0, 2 * np.pi, segments + 1)             # seam duplicated for u = 1
    K = len(prof)
    vv = v_range[1] - (z - zmin) / (zmax - zmin) * (v_range[1] - v_range[0])
    V = np.stack([np.outer(r, np.cos(ang)), np.outer(r, np.sin(ang)),
                  np.repeat(z[:, None], segments + 1, 1)], -1).reshape(-1, 3)
    U = np.stack([np.broadcast_to(ang / (2 * np.pi), (K, segments + 1)),
                  np.repeat(vv[:, None], segments + 1, 1)], -1).reshape(-1, 2)
    i = np.arange(K - 1)[:, None] * (segments + 1) + np.arange(segments)[None, :]
    i = i.ravel()
    n = segments + 1
    F = np.concatenate([np.stack([i, i + 1, i + n + 1], 1), np.stack([i, i + n + 1, i + n], 1)])
    # caps: a centre vertex each, texture taken from the nearest band
    cb, ct = len(V), len(V) + 1
    V = np.vstack([V, [[0, 0, z[0]], [0, 0, z[-1]]]])
    U = np.vstack([U, [[0.5, vv[0]], [0.5, vv[-1]]]])
    j = np.arange(segments)
    bottom = np.stack([np.full(segments, cb), j + 1, j], 1)
    top = np.stack([np.full(segments, ct), (K - 1) * n + j, (K - 1) * n + j + 1], 1)
    F = np.concatenate([F, bottom, top])
    return Mesh(V, U, F.astype(int))


def bottle_profile(radius: float, height: float) -> np.ndarray:
    """Bottle outline (radius, z): body, rounded shoulder, neck (cap is a separate geom)."""
    neck_r = 0.36 * radius
    body_top = 0.68 * height
    neck_base = 0.86 * height
    t = np.linspace(0, 1, 8)
    shoulder_z = body_top + (neck_base - body_top) * t
    shoulder_r = neck_r + (radius - neck_r) * np.cos(t * np.pi / 2)
    rows = [(radius * 0.94, 0.0), (radius, 0.006)] + [(radius, body_top * f)
                                                    for f in (0.25, 0.5, 0.75)]
    rows += list(zip(shoulder_r, shoulder_z)) + [(neck_r, 0.95 * height)]
    return np.asarray(rows)
