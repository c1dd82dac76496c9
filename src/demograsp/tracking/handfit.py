"""The palm centre from fitting a hand model to the hand's dense stereo cloud.

Why: the segment centre (`stereo.segment_hand_point`) is the centre of the hand's *visible*
surface, and which parts of the hand are visible changes with its pose. On studio recordings
no offset model of that centre got below 2 cm per frame, not even one with the true hand
orientation (benchmarks/bench_palm_fit.py). A hand model fitted to the cloud knows which of
its parts face the cameras, so its palm follows the hand and not the visible part of it.

How: the hand model (`synth.hand`, a generic adult right hand, posed with MuJoCo) is sampled
on its surface once per candidate posture: the open hand and the four grasp pre-shapes at
apertures 0.5 and 1. Each frame, `PalmFitter.update` fits the camera-facing side of the model
to the cloud by trimmed point-to-plane ICP. It starts from the last frame's pose, moved with
the segment centre, and tries the open hand, the cylindrical and spherical pre-shapes at 0.5
and the last frame's posture; the lowest residual wins. A fit whose palm lies more than `gate`
from the tracker's own palm estimate (segment centre + offset), or whose residual jumps, is
searched again from the cloud's principal frame (16 orientations x 3 depths, at most every
`search_every` frames). A fit that still fails the gate is not used.

What it is for (`StereoHandTracker(palm_fit=...)`): the fitted palm and the segment-based palm
err in different ways (the fit drifts in the plane of a flat hand and can take a turned hand
for the true one; the segment centre wanders with the visible part), so their mean can be
closer than either. Measured (benchmarks/bench_stereo.py --palm-fit 0.5): better on the box
recordings (held-out 640 median 1.10 -> 0.90 cm), not overall (11 of 27 better, 14 worse;
details at `StereoHandTracker`), so the tracker leaves it off unless asked.

Against the benchmark's fit (benchmarks/bench_palm_fit.py: point-to-point, ~6 points per cm^2,
9 postures x 12 iterations, 250-430 ms a frame) this one converges in fewer iterations
(point-to-plane), samples the model at ~1 point per cm^2, keeps each posture's KD-tree in the
hand frame (built once, the cloud is moved instead) and tries 3-4 postures a frame: 14-21 ms a
frame on the shared 2-core machine, searches included.

The model is a generic hand: a user's hand of another size shifts the fit by part of the size
difference.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

# candidate postures: (name, grasp type or None for the open hand, aperture)
CANDIDATES: tuple[tuple[str, str | None, float], ...] = (
    ("open", None, 1.0),
    ("cylindrical0.5", "cylindrical", 0.5), ("cylindrical1", "cylindrical", 1.0),
    ("spherical0.5", "spherical", 0.5), ("spherical1", "spherical", 1.0),
    ("pinch0.5", "pinch", 0.5), ("pinch1", "pinch", 1.0),
    ("lateral0.5", "lateral", 0.5), ("lateral1", "lateral", 1.0))
# tried every frame besides the last frame's posture: the open hand and two pre-shapes
ALWAYS = (0, 1, 3)
# model surface points per m^2: about 1 per cm^2 -> ~1500 points a posture
SURFACE_DENSITY = 1.0e4


@dataclass
class HandModel:
    """The studio hand alone in MuJoCo, with its joints' qpos addresses in `synth.hand.JOINTS`
    order and its skin geoms (no nails), looked up once."""
    model: object
    data: object
    qadr: np.ndarray
    skin_geoms: list


def hand_model() -> HandModel:
    """The studio's hand (`synth.hand.hand_mjcf`) as a MuJoCo model of its own."""
    import mujoco

    from demograsp.synth import hand as HM

    xml = ('<mujoco><asset><material name="skin"/><material name="nail"/></asset><worldbody>'
           + HM.hand_mjcf() + "</worldbody></mujoco>")
    model = mujoco.MjModel.from_xml_string(xml)
    qadr = np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
                     for j in HM.JOINTS])
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
             for g in range(model.ngeom)]
    skin = [g for g, n in enumerate(names) if n.startswith("hand_") and "nail" not in n]
    return HandModel(model, mujoco.MjData(model), qadr, skin)


def _sample_geom(mj, model, data, g: int, n: int, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray]:
    """n points and outward normals on geom g's surface (world = hand frame)."""
    typ, size = model.geom_type[g], model.geom_size[g]
    if typ == mj.mjtGeom.mjGEOM_CAPSULE:
        r, h = size[0], size[1]
        z = rng.uniform(-h - r, h + r, n)
        zc = np.clip(z, -h, h)
        th = rng.uniform(0, 2 * np.pi, n)
        nrm = np.c_[np.cos(th), np.sin(th), np.zeros(n)]
        cap = np.abs(z - zc) > 0
        v = rng.normal(size=(n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        v[:, 2] = np.abs(v[:, 2]) * np.sign(z - zc + 1e-12)
        nrm[cap] = v[cap]
        p = np.c_[np.zeros(n), np.zeros(n), zc] + r * nrm
    elif typ == mj.mjtGeom.mjGEOM_BOX:
        p = rng.uniform(-1, 1, (n, 3))
        ax, sg = rng.integers(0, 3, n), rng.choice([-1.0, 1.0], n)
        p[np.arange(n), ax] = sg
        p = p * size
        nrm = np.zeros((n, 3))
        nrm[np.arange(n), ax] = sg
    elif typ == mj.mjtGeom.mjGEOM_ELLIPSOID:
        v = rng.normal(size=(n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        p = v * size
        nrm = v / size
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    else:
        return np.zeros((0, 3)), np.zeros((0, 3))
    R = data.geom_xmat[g].reshape(3, 3)
    return p @ R.T + data.geom_xpos[g], nrm @ R.T


def model_points(hand: HandModel, q: np.ndarray, rng: np.random.Generator,
                 per_m2: float = SURFACE_DENSITY) -> tuple[np.ndarray, np.ndarray]:
    """The hand posed at joint angles `q` (`synth.hand.JOINTS` order): points on its skin
    (hand frame, m; origin the palm centre) and their outward normals."""
    import mujoco as mj

    model, data = hand.model, hand.data
    data.qpos[:] = 0.0
    data.qpos[hand.qadr] = q
    data.mocap_pos[0] = 0.0
    data.mocap_quat[0] = [1.0, 0.0, 0.0, 0.0]
    mj.mj_kinematics(model, data)
    P, N = [], []
    for g in hand.skin_geoms:
        s = model.geom_size[g]
        long = s[1] if model.geom_type[g] == mj.mjtGeom.mjGEOM_CAPSULE else s[0]
        area = 4 * np.pi * max(s[0], 1e-3) * (s[0] + long)
        p, n = _sample_geom(mj, model, data, g, max(20, int(area * per_m2)), rng)
        P.append(p)
        N.append(n)
    return np.concatenate(P), np.concatenate(N)


def kabsch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising |R A + t - B| over matched rows."""
    ca, cb = A.mean(0), B.mean(0)
    U, _S, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def _rotation(w: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation by the vector w (rad)."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)


class SurfaceModels:
    """The hand's surface in each candidate posture, with a KD-tree per posture, built once
    (hand frame: the trees never move; the cloud is brought into the hand frame instead)."""

    _cache: "SurfaceModels | None" = None

    def __init__(self, per_m2: float = SURFACE_DENSITY, seed: int = 0) -> None:
        from scipy.spatial import cKDTree

        from demograsp.synth import hand as HM

        hand = hand_model()
        rng = np.random.default_rng(seed)
        self.names = [c[0] for c in CANDIDATES]
        self.points, self.normals, self.trees, self.pn = [], [], [], []
        for _name, grasp, aperture in CANDIDATES:
            q = HM.posture_vector("open") if grasp is None else \
                HM.preshape(grasp, np.array([aperture]))[0]
            P, N = model_points(hand, q, rng, per_m2)
            self.points.append(P)
            self.normals.append(N)
            self.trees.append(cKDTree(P))
            self.pn.append(np.sum(P * N, axis=1))      # n . p, for the facing test

    @classmethod
    def shared(cls) -> "SurfaceModels":
        """One instance per process (building takes ~0.1 s)."""
        if cls._cache is None:
            cls._cache = cls()
        return cls._cache

    def __deepcopy__(self, memo: dict) -> "SurfaceModels":
        return self                   # read-only: a copied tracker shares it

    def icp(self, k: int, cloud: np.ndarray, R: np.ndarray, t: np.ndarray, iters: int = 4,
            trim: float = 0.8, neighbours: int = 8) -> tuple[np.ndarray, np.ndarray, float]:
        """Trimmed point-to-plane ICP of posture k's camera-facing side (the camera at the
        origin) to `cloud` (N, 3) from the pose (R, t) (hand -> camera); returns the new pose
        and the trimmed RMS point distance (m) of the last matching (inf when fewer than 10
        cloud points find a visible model point among their `neighbours` nearest).
        Point-to-plane converges from ~2 cm off in 6-10 iterations, point-to-point in ~40."""
        P, N, PN, tree = self.points[k], self.normals[k], self.pn[k], self.trees[k]
        rows = np.arange(len(cloud))
        rms = np.inf
        for _ in range(iters):
            Q = (cloud - t) @ R                       # the cloud in the hand frame
            cam = -(R.T @ t)
            visible = N @ cam - PN > 0                # facing the camera: n . (cam - p) > 0
            dist, j = tree.query(Q, k=neighbours)
            ok = visible[j]
            first = np.argmax(ok, axis=1)
            has = ok[rows, first]
            m = int(has.sum())
            if m < 10:
                return R, t, np.inf
            d, jj = dist[rows, first], j[rows, first]
            kth = int(trim * (m - 1))
            keep = has & (d <= np.partition(d[has], kth)[kth])
            rms = float(np.sqrt(np.mean(d[keep] ** 2)))
            q, p, n = Q[keep], P[jj[keep]], N[jj[keep]]
            # the cloud's small motion (w, v) in the hand frame: (q + w x q + v - p) . n = 0
            qxn = np.c_[q[:, 1] * n[:, 2] - q[:, 2] * n[:, 1], q[:, 2] * n[:, 0]
                        - q[:, 0] * n[:, 2], q[:, 0] * n[:, 1] - q[:, 1] * n[:, 0]]
            A = np.c_[qxn, n]
            b = -np.sum((q - p) * n, axis=1)
            x = np.linalg.solve(A.T @ A + 1e-9 * np.eye(6), A.T @ b)
            dR = _rotation(x[:3])
            t = t - R @ dR.T @ x[3:]
            R = R @ dR.T
        return R, t, rms


def _quarter_turns() -> list[np.ndarray]:
    """4 sign flips (proper rotations) x 4 quarter turns about the third axis."""
    flips = [np.diag(v) for v in ([1.0, 1, 1], [-1.0, -1, 1], [-1.0, 1, -1], [1.0, -1, -1])]
    out = []
    for F in flips:
        for k in range(4):
            c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
            out.append(F @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))
    return out


TURNS = _quarter_turns()


@dataclass
class PalmFit:
    """One frame's fit: palm centre (camera frame, m), hand axes, trimmed residual (m), the
    candidate posture's name, and whether it passed the gate."""
    palm: np.ndarray
    R: np.ndarray
    residual: float
    posture: str
    accepted: bool


@dataclass
class PalmFitter:
    """Tracks the hand model's pose through a sequence of segment clouds (`update`).

    `points`: cloud points used per frame (a random subset); `iters`: ICP iterations per
    candidate; `gate` (m): the largest distance from the tracker's palm estimate a fit may have;
    `residual_jump`: a residual this many times the recent median triggers a search;
    `search_every`: frames between two searches at least."""
    points: int = 200
    iters: int = 4
    gate: float = 0.03
    residual_jump: float = 1.5
    search_every: int = 5
    seed: int = 0
    models: SurfaceModels = field(default_factory=SurfaceModels.shared, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self.reset()
        self.searches = 0

    def reset(self) -> None:
        """Forget the pose (a new track: the next frame starts with a search)."""
        self._R: np.ndarray | None = None
        self._t: np.ndarray | None = None
        self._k = 0
        self._centre: np.ndarray | None = None
        self._residuals: deque = deque(maxlen=30)       # accepted fits' residuals
        self._since_search = self.search_every

    def _search(self, cloud: np.ndarray, pts: np.ndarray, centre: np.ndarray,
                anchor: np.ndarray) -> tuple | None:
        """ICP from the cloud's principal frame x 16 turns (and the last pose's orientation),
        the palm at `anchor` and 1.5 cm either side of it along the viewing ray, in the current
        posture; the best one refined in the open hand, the two pre-shapes and the current
        posture."""
        from demograsp.tracking.stereo import HAND_AXES_RATIO, principal_frame

        axes = principal_frame(np.cov(pts.T), centre / np.linalg.norm(centre),
                               min_ratio=HAND_AXES_RATIO)
        starts = [] if self._R is None else [self._R]
        if np.all(np.isfinite(axes)):
            starts += [axes @ T for T in TURNS]
        if not starts:
            return None
        self.searches += 1
        self._since_search = 0
        u = anchor / np.linalg.norm(anchor)
        best = None
        for R0 in starts:
            for dd in (-0.015, 0.0, 0.015):
                r = self.models.icp(self._k, cloud, R0, anchor + dd * u, iters=self.iters)
                if best is None or r[2] < best[2]:
                    best = (*r, self._k)
        return min(((*self.models.icp(k, cloud, best[0], best[1], iters=6), k)
                    for k in sorted({*ALWAYS, self._k})), key=lambda f: f[2])

    def update(self, pts: np.ndarray, centre: np.ndarray, palm_guess: np.ndarray,
               tracking: bool = True) -> PalmFit | None:
        """Fit this frame's segment cloud `pts` (N, 3; camera frame, m) with segment centre
        `centre` and the tracker's own palm estimate `palm_guess`; `tracking` False starts
        afresh. Returns None when nothing could be fitted."""
        pts = np.asarray(pts, float)
        if not tracking:
            self.reset()
        if len(pts) < 50 or not (np.all(np.isfinite(centre))
                                 and np.all(np.isfinite(palm_guess))):
            self.reset()
            return None
        cloud = pts[self._rng.choice(len(pts), min(self.points, len(pts)), replace=False)]
        self._since_search += 1
        best = None
        if self._R is not None:
            t0 = self._t + (centre - self._centre)        # moved with the segment
            for k in sorted({*ALWAYS, self._k}):
                r = self.models.icp(k, cloud, self._R, t0, iters=self.iters)
                if best is None or r[2] < best[2]:
                    best = (*r, k)
        bad = best is None or not np.isfinite(best[2]) \
            or float(np.linalg.norm(best[1] - palm_guess)) > self.gate \
            or (len(self._residuals) > 5
                and best[2] > self.residual_jump * float(np.median(self._residuals)))
        if bad and (best is None or self._since_search >= self.search_every):
            s = self._search(cloud, pts, centre, palm_guess)
            if s is not None and (best is None or s[2] < best[2]):
                best = s
        if best is None or not np.isfinite(best[2]):
            self.reset()
            return None
        R, t, res, k = best
        self._R, self._t, self._k, self._centre = R, t, k, np.array(centre, float)
        accepted = float(np.linalg.norm(t - palm_guess)) <= self.gate
        if accepted:
            self._residuals.append(res)
        return PalmFit(palm=t.copy(), R=R, residual=res, posture=self.models.names[k],
                       accepted=accepted)
