"""The palm centre from fitting a hand model to the hand's dense stereo cloud.

Why: the segment centre (`segment.segment_hand_point`) is the centre of the hand's *visible*
surface, and which parts of the hand are visible changes with its pose. On studio recordings
no offset model of that centre got below 2 cm per frame, not even one with the true hand
orientation (benchmarks/bench_palm_fit.py). A hand model fitted to the cloud knows which of
its parts face the cameras, so its palm follows the hand and not the visible part of it.

How: the hand model (`synth.hand`, a generic adult right hand, posed with MuJoCo) is sampled
on its surface once per candidate posture: the open hand and the four grasp pre-shapes at
apertures 0.5 and 1. Each frame, `PalmFitter.update` fits the camera-facing side of the model
to the cloud by trimmed point-to-plane ICP. It starts from the last frame's pose, moved with
the segment centre, and from that pose moved onto the tracker's own palm estimate, and tries
the open hand, the cylindrical and spherical pre-shapes at 0.5, the last frame's posture and
that posture's other aperture. The lowest cost wins: the residual plus what the pose says the
cameras saw through (`SurfaceModels.violation` against the left view's depth around the hand,
`DepthWindow`). A fit whose palm lies more than `gate` from the tracker's palm estimate
(segment centre + offset), whose residual jumps, or that is seen through too much, is searched
again from the cloud's principal frame (16 orientations x 3 depths, at most every
`search_every` frames). A fit that still fails is not used.

Why the depth: on the frames where the cloud-only fit went wrong (a turned hand, a closed
posture slid along a flat hand) its residual was no higher than the true pose's, because the
object hides most of the hand. What tells them apart is free space: a wrong pose puts model
points where the cameras saw the table or the wall through them. Replayed on the captured
clouds of bottle30 (640): on the 106 frames where the cloud-only fit was > 2 cm off, 36 % of
its points were seen through, against 6 % for the true pose; with the depth in the choice and
the gate, the accepted fits' median error went from 1.27 to 0.61 cm.

What it is for (`StereoHandTracker(palm_fit=...)`): the fitted palm and the segment-based palm
err in different ways (the fit can still slide along a flat hand or keep a wrong posture; the
segment centre wanders with the visible part), so their mean is closer than either. Measured
(benchmarks/bench_stereo.py --palm-fit 0.5, the 27 held-out 640x480 recordings tracked both
ways in one run, every frame, the KD-tree version): median 1.26 -> 1.08 cm, 21 better and 3
worse; at 320x240 no change (1.56 -> 1.57 cm, 1 better, 1 worse; not looked into). On the 18
recordings of the development seeds 30-35 at 640: 1.59 -> 1.45 cm, every frame or every 2nd
frame alike. The studio asks for it (weight 0.5, every 3rd frame since the segment's
connectivity step, `segment.largest_component`; every 2nd before) on recordings at least 480
px wide (`synth.studio.PALM_FIT_HINTS`; held out, this version: 1.28 -> 1.12 cm, 17 better
and 6 worse); the tracker leaves it off unless asked (details at `StereoHandTracker`).

Speed: against the benchmark's fit (benchmarks/bench_palm_fit.py: point-to-point, ~6 points
per cm^2, 9 postures x 12 iterations, 250-430 ms a frame) this one converges in fewer
iterations (point-to-plane), samples the model at ~1 point per cm^2, keeps each posture in the
hand frame (built once, the cloud is moved instead) and tries 3-5 postures from two starts a
frame. All of a frame's starts (10; a search's 51) run as one batched ICP (`icp_many`), and
the nearest model points come from a voxel grid per posture (`near`) instead of KD-tree
queries, which were most of the time: on box1 640 (150 frames, one core) the fit went from
39 to 9 ms a frame, searches included (26 of them), and tracking with it from 19 to 48 pairs/s
(61 every 2nd frame; 75-87 without the fit in the same runs). Building the 9 grids takes ~1.3 s
once per process.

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
# each candidate's sibling: the same grasp at the other aperture (the open hand: itself), tried
# with it so that a closing hand can go from one aperture to the other between searches
SIBLING = tuple(next((j for j, d in enumerate(CANDIDATES) if d[1] == c[1] and j != i), i)
                if c[1] is not None else i for i, c in enumerate(CANDIDATES))
# model surface points per m^2: about 1 per cm^2 -> ~1500 points a posture
SURFACE_DENSITY = 1.0e4
# free space (`SurfaceModels.violation`): depths this far (m) from a model point are on it
FREE_SPACE_TOL = 0.02
# the nearest-point grid (`SurfaceModels.near`): voxel (m), margin around the hand (m), and how
# many model points nearest each voxel's centre it keeps
GRID_VOXEL = 0.005
GRID_MARGIN = 0.04
GRID_CANDIDATES = 8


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
    return _rotations(np.asarray(w, float)[None])[0]


def _rotations(w: np.ndarray) -> np.ndarray:
    """`_rotation` of each row of w (B, 3): (B, 3, 3)."""
    th = np.linalg.norm(w, axis=1)
    k = w / np.where(th < 1e-12, 1.0, th)[:, None]
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], (1.0 - np.cos(th))[:, None, None]
    return np.eye(3) + s * K + c * (K @ K)


class SurfaceModels:
    """The hand's surface in each candidate posture (hand frame; `points`, `normals` (K, M, 3),
    the same M points a posture: the sampling depends on the geoms' sizes, not the posture),
    with a KD-tree and a nearest-point grid per posture, built once (the models never move; the
    cloud is brought into the hand frame instead)."""

    _cache: "SurfaceModels | None" = None

    def __init__(self, per_m2: float = SURFACE_DENSITY, seed: int = 0) -> None:
        from scipy.spatial import cKDTree

        from demograsp.synth import hand as HM

        hand = hand_model()
        rng = np.random.default_rng(seed)
        self.names = [c[0] for c in CANDIDATES]
        points, normals = [], []
        for _name, grasp, aperture in CANDIDATES:
            q = HM.posture_vector("open") if grasp is None else \
                HM.preshape(grasp, np.array([aperture]))[0]
            P, N = model_points(hand, q, rng, per_m2)
            points.append(P)
            normals.append(N)
        self.points, self.normals = np.stack(points), np.stack(normals)
        self.pn = np.sum(self.points * self.normals, axis=2)     # n . p, for the facing test
        self.trees = [cKDTree(P) for P in self.points]
        # `near`'s grids: per posture its corner, shape and first row in the (voxels, candidates)
        # table of all postures (C order), filled on first use
        lo = self.points.min(axis=1) - GRID_MARGIN
        shape = np.ceil((self.points.max(axis=1) + GRID_MARGIN - lo) / GRID_VOXEL).astype(int) + 1
        start = np.r_[0, np.cumsum(np.prod(shape, axis=1))]
        self._grid = (lo, shape, start, np.zeros((int(start[-1]), GRID_CANDIDATES), np.int16))
        self._filled = np.zeros(len(CANDIDATES), bool)

    @classmethod
    def shared(cls) -> "SurfaceModels":
        """One instance per process (building takes ~0.4 s; each posture's grid ~0.15 s more on
        first use, 1.3 s for all 9)."""
        if cls._cache is None:
            cls._cache = cls()
        return cls._cache

    def __deepcopy__(self, memo: dict) -> "SurfaceModels":
        return self                   # read-only: a copied tracker shares it

    def near(self, k, Q: np.ndarray) -> np.ndarray:
        """Indices (..., GRID_CANDIDATES) of the model points nearest the voxel of each
        hand-frame point Q (..., 3) in posture k (one for all, or one per row of Q (B, n, 3)):
        the KD-tree's answer for the voxel's centre, looked up in a grid round the posture
        (`GRID_MARGIN` beyond its points) built on its first use (~0.15 s). Points outside
        the grid take its edge.

        Why: the ICP asks ~10^4 nearest-neighbour queries a frame (10^5 in a search), and the
        KD-tree's (~2 us a query with 8 neighbours on the shared machine) were the largest part
        of the fit's time. Against the KD-tree's 8 nearest, the fit's palm came out the same
        (200 random partial clouds from 9 degrees and 1 cm off: median error 0.43 against
        0.46 cm); the candidates hold a point's true nearest model point for 99 % of the
        points within a centimetre of the surface."""
        lo, shape, start, idx = self._grid
        ks = np.asarray(k, int)
        for kk in ([] if self._filled.all() else np.unique(ks)):
            if not self._filled[kk]:
                ijk = np.stack(np.meshgrid(*(np.arange(n) for n in shape[kk]), indexing="ij"),
                               -1).reshape(-1, 3)
                _d, nearest = self.trees[kk].query(lo[kk] + GRID_VOXEL * ijk, k=GRID_CANDIDATES)
                idx[start[kk]:start[kk + 1]] = nearest
                self._filled[kk] = True
        Q = np.asarray(Q)
        if ks.ndim:                                   # one posture per row: broadcast it
            ks = ks.reshape(ks.shape + (1,) * (Q.ndim - 2))
        lo, shape, first = lo[ks], shape[ks], start[ks]
        v = np.clip(np.rint((Q - lo) * (1.0 / GRID_VOXEL)).astype(int), 0, shape - 1)
        return np.take(idx, first + (v[..., 0] * shape[..., 1] + v[..., 1]) * shape[..., 2]
                       + v[..., 2], axis=0)

    def facing(self, ks: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(B, M): which model points of postures `ks` (B,) at poses R (B, 3, 3), t (B, 3) face
        the camera at the origin, n . (cam - p) > 0 with cam the camera in the hand frame."""
        cam = -np.einsum("bji,bj->bi", R, t)
        out = np.empty((len(R), self.points.shape[1]), bool)
        for k in np.unique(ks):
            rows = ks == k
            out[rows] = (cam[rows] @ self.normals[k].T) - self.pn[k] > 0
        return out

    def icp(self, k: int, cloud: np.ndarray, R: np.ndarray, t: np.ndarray, iters: int = 4,
            trim: float = 0.8) -> tuple[np.ndarray, np.ndarray, float]:
        """Trimmed point-to-plane ICP of posture k's camera-facing side (the camera at the
        origin) to `cloud` (N, 3) from the pose (R, t) (hand -> camera); returns the new pose
        and the trimmed RMS point distance (m) of the last matching (inf when fewer than 10
        cloud points find a camera-facing model point among their voxel's candidates).
        Point-to-plane converges from ~2 cm off in 6-10 iterations, point-to-point in ~40.
        One start of `icp_many`."""
        Rs, ts, rms = self.icp_many([k], cloud, np.asarray(R)[None], np.asarray(t)[None],
                                    iters, trim)
        return Rs[0], ts[0], float(rms[0])

    def icp_many(self, ks, cloud: np.ndarray, R: np.ndarray, t: np.ndarray, iters: int = 4,
                 trim: float = 0.8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`icp` from B starts at once: postures `ks` (B,), poses R (B, 3, 3), t (B, 3);
        returns (B, 3, 3) rotations, (B, 3) translations and (B,) residuals, each start as if
        run alone. Each cloud point is matched to the nearest camera-facing model point among
        its voxel's `GRID_CANDIDATES` (`near`).

        Why: one start on 200 points is mostly numpy's per-call overhead, and a frame runs 10
        starts, a search 51 and then 3-4: batched, 51 starts took 19 ms against 94 ms one at a
        time, 10 starts 4.7 against 17 ms (the shared machine, one core)."""
        ks = np.broadcast_to(np.asarray(ks, int), (len(R),)).copy()
        R = np.array(R, float).reshape(-1, 3, 3)
        t = np.array(t, float).reshape(-1, 3)
        cloud = np.asarray(cloud, float)
        rms = np.full(len(R), np.inf)
        live = np.arange(len(R))
        M = self.points.shape[1]
        flat_p, flat_n = self.points.reshape(-1, 3), self.normals.reshape(-1, 3)
        for _ in range(iters):
            if len(live) == 0:
                break
            Rl, tl, kl = R[live], t[live], ks[live]
            Q = (cloud[None] - tl[:, None]) @ Rl                 # the clouds in the hand frame
            visible = self.facing(kl, Rl, tl)
            # each point's candidates as rows of the flattened (K * M) model arrays
            j = self.near(kl, Q) + (kl * M)[:, None, None]
            D = np.take(flat_p, j, axis=0) - Q[:, :, None]
            facing = np.take(visible, j + ((np.arange(len(live)) - kl) * M)[:, None, None])
            d2 = np.where(facing, np.einsum("bnci,bnci->bnc", D, D), np.inf)
            first = np.argmin(d2, axis=2)[..., None]
            d = np.sqrt(np.take_along_axis(d2, first, 2)[..., 0])
            jj = np.take_along_axis(j, first, 2)[..., 0]
            has = np.isfinite(d)
            m = has.sum(axis=1)
            alive = m >= 10
            rms[live[~alive]] = np.inf
            live, Q, d, jj, has, m = (a[alive] for a in (live, Q, d, jj, has, m))
            Rl, tl = Rl[alive], tl[alive]
            if len(live) == 0:
                break
            b = np.arange(len(live))
            kth = (trim * (m - 1)).astype(int)
            cut = np.sort(d, axis=1)[b, kth]                     # inf (no match) sorts last
            w = (has & (d <= cut[:, None])).astype(float)
            rms[live] = np.sqrt(np.sum(w * np.where(has, d, 0.0) ** 2, axis=1) / w.sum(axis=1))
            p, nn = np.take(flat_p, jj, axis=0), np.take(flat_n, jj, axis=0)
            # each cloud's small motion (w, v) in the hand frame: (q + w x q + v - p) . n = 0
            A = np.concatenate([Q[..., [1, 2, 0]] * nn[..., [2, 0, 1]]
                                - Q[..., [2, 0, 1]] * nn[..., [1, 2, 0]], nn], axis=2)  # q x n
            rhs = -np.sum((Q - p) * nn, axis=2)
            Aw = A * w[..., None]
            x = np.linalg.solve(Aw.transpose(0, 2, 1) @ A + 1e-9 * np.eye(6),
                                Aw.transpose(0, 2, 1) @ rhs[..., None])[..., 0]
            dR = _rotations(x[:, :3])
            t[live] = tl - np.einsum("bij,bkj,bk->bi", Rl, dR, x[:, 3:])
            R[live] = Rl @ dR.transpose(0, 2, 1)
        return R, t, rms

    def violation(self, k: int, R: np.ndarray, t: np.ndarray, window: "DepthWindow",
                  tol: float = FREE_SPACE_TOL) -> float:
        """The share of posture k's camera-facing points at pose (R, t) that the cameras saw
        through: where `window` has a depth there, it lies more than `tol` behind the model
        point, or at the point's depth but not on the hand. Points the window has no depth for
        do not count; points with something nearer in front of them are hidden (the object),
        not seen through, and count as fine. 0 for a pose that explains what was seen."""
        return float(self.violation_many([k], np.asarray(R)[None], np.asarray(t)[None],
                                         window, tol)[0])

    def violation_many(self, ks, R: np.ndarray, t: np.ndarray, window: "DepthWindow",
                       tol: float = FREE_SPACE_TOL) -> np.ndarray:
        """`violation` of B poses at once (postures `ks` (B,), R (B, 3, 3), t (B, 3)): (B,)."""
        R = np.asarray(R, float).reshape(-1, 3, 3)
        t = np.asarray(t, float).reshape(-1, 3)
        ks = np.broadcast_to(np.asarray(ks, int), (len(R),))
        visible = self.facing(ks, R, t)
        X = self.points[ks] @ R.transpose(0, 2, 1) + t[:, None]
        z, hand = window.lookup(X.reshape(-1, 3))
        z, hand = z.reshape(visible.shape), hand.reshape(visible.shape)
        known = visible & np.isfinite(z)
        with np.errstate(invalid="ignore"):
            d = z - X[..., 2]
            seen_through = known & ((d > tol) | ((np.abs(d) <= tol) & ~hand))
        count = known.sum(axis=1)
        return np.where(count > 0, seen_through.sum(axis=1) / np.maximum(count, 1), 0.0)


@dataclass
class DepthWindow:
    """The left view's dense depth around the hand, on the dense matcher's pixel grid: what
    the cameras saw at each pixel (`z`, m; NaN where no disparity was found) and whether the
    hand's colour model took that pixel for hand (`hand`). Built from the points of
    `segment.dense_hand_points` (`from_points`); `K` is the left camera's intrinsic matrix.

    Why: the cloud alone cannot tell a model pose whose parts lie where the cameras saw the
    background *through* them from one whose parts are hidden behind the object; a depth image
    can (`SurfaceModels.violation`)."""
    z: np.ndarray
    hand: np.ndarray
    x0: int
    y0: int
    step: int
    K: np.ndarray

    @classmethod
    def from_points(cls, xy: np.ndarray, z: np.ndarray, hand: np.ndarray, K: np.ndarray,
                    step: int) -> "DepthWindow | None":
        """From pixels `xy` (N, 2; integers on a grid of `step`), their depths `z` (N,) and
        hand flags (N,); None without points."""
        xy = np.asarray(xy)
        if len(xy) == 0:
            return None
        xs, ys = xy[:, 0].astype(int), xy[:, 1].astype(int)
        x0, y0, step = int(xs.min()), int(ys.min()), max(1, int(step))
        gx, gy = (xs - x0) // step, (ys - y0) // step
        Z = np.full((int(gy.max()) + 1, int(gx.max()) + 1), np.nan, np.float32)
        H = np.zeros(Z.shape, bool)
        Z[gy, gx] = z
        H[gy, gx] = hand
        return cls(Z, H, x0, y0, step, np.asarray(K, float))

    def lookup(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The observed depth (NaN: none, or outside the window) and hand flag at the pixel of
        each left-camera point X (N, 3)."""
        K = self.K
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2]
            v = K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]
        ok = np.isfinite(u) & np.isfinite(v) & (X[:, 2] > 0)
        gx = np.zeros(len(X), int)
        gy = np.zeros(len(X), int)
        gx[ok] = np.rint((u[ok] - self.x0) / self.step).astype(int)
        gy[ok] = np.rint((v[ok] - self.y0) / self.step).astype(int)
        ok &= (gx >= 0) & (gy >= 0) & (gx < self.z.shape[1]) & (gy < self.z.shape[0])
        z = np.full(len(X), np.nan)
        hand = np.zeros(len(X), bool)
        z[ok] = self.z[gy[ok], gx[ok]]
        hand[ok] = self.hand[gy[ok], gx[ok]]
        return z, hand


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
    candidate posture's name, whether it passed the gate, and the share of the model the
    cameras saw through (`SurfaceModels.violation`; 0 without a depth window)."""
    palm: np.ndarray
    R: np.ndarray
    residual: float
    posture: str
    accepted: bool
    violation: float = 0.0


@dataclass
class PalmFitter:
    """Tracks the hand model's pose through a sequence of segment clouds (`update`).

    `points`: cloud points used per frame (a random subset); `iters`: ICP iterations per
    candidate; `gate` (m): the largest distance from the tracker's palm estimate a fit may have;
    `residual_jump`: a residual this many times the recent median triggers a search;
    `search_every`: frames between two searches at least. With a depth window
    (`update(window=...)`), `free_space` (m of residual per unit of `SurfaceModels.violation`)
    weighs what a pose says the cameras saw through into the choice between candidate poses,
    and a fit seen through more than `max_violation` is searched again and not used."""
    points: int = 200
    iters: int = 4
    gate: float = 0.03
    residual_jump: float = 1.5
    search_every: int = 2
    free_space: float = 0.05
    max_violation: float = 0.1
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

    def _fitted(self, ks: list, cloud: np.ndarray, R: np.ndarray, t: np.ndarray, iters: int,
                window: "DepthWindow | None") -> list[tuple]:
        """ICP from each start (postures `ks`, poses R (B, 3, 3), t (B, 3)), `_scored`."""
        return self._scored(ks, *self.models.icp_many(ks, cloud, R, t, iters=iters), window)

    def _scored(self, ks: list, R: np.ndarray, t: np.ndarray, res: np.ndarray,
                window: "DepthWindow | None") -> list[tuple]:
        """ICP results (postures `ks`, poses R, t, residuals `res`) as a list of (R, t,
        residual, k, cost, violation); the cost is the residual plus `free_space` x the share
        of the model seen through (no window: 0; a failed fit: cost inf)."""
        viol = np.where(np.isfinite(res), 0.0, 1.0)
        ok = np.flatnonzero(np.isfinite(res))
        if window is not None and len(ok):
            viol[ok] = self.models.violation_many(np.asarray(ks)[ok], R[ok], t[ok], window)
        cost = np.where(np.isfinite(res), res + self.free_space * viol, np.inf)
        return [(R[i], t[i], float(res[i]), int(ks[i]), float(cost[i]), float(viol[i]))
                for i in range(len(ks))]

    @staticmethod
    def _cheapest(fits: list[tuple]) -> tuple:
        """The fit of lowest cost (the first of equals)."""
        return fits[int(np.argmin([f[4] for f in fits]))]

    def _search(self, cloud: np.ndarray, pts: np.ndarray, centre: np.ndarray,
                anchor: np.ndarray, window: "DepthWindow | None") -> tuple | None:
        """ICP from the cloud's principal frame x 16 turns (and the last pose's orientation),
        the palm at `anchor` and 1.5 cm either side of it along the viewing ray, in the current
        posture; of the 8 lowest residuals the lowest cost is refined in the open hand, the two
        pre-shapes and the current posture."""
        from demograsp.tracking.offset_model import HAND_AXES_RATIO
        from demograsp.tracking.segment import principal_frame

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
        depths = (-0.015, 0.0, 0.015)
        Rs, ts, res = self.models.icp_many(
            [self._k] * (3 * len(starts)), cloud, np.repeat(np.array(starts), 3, axis=0),
            np.array([anchor + dd * u for _R0 in starts for dd in depths]), iters=self.iters)
        top = np.argsort(res, kind="stable")[:8]
        best = self._cheapest(self._scored([self._k] * len(top), Rs[top], ts[top], res[top],
                                           window))
        ks = sorted({*ALWAYS, self._k})
        return self._cheapest(self._fitted(ks, cloud, np.repeat(best[0][None], len(ks), 0),
                                           np.repeat(best[1][None], len(ks), 0), 6, window))

    def update(self, pts: np.ndarray, centre: np.ndarray, palm_guess: np.ndarray,
               tracking: bool = True, window: "DepthWindow | None" = None) -> PalmFit | None:
        """Fit this frame's segment cloud `pts` (N, 3; camera frame, m) with segment centre
        `centre` and the tracker's own palm estimate `palm_guess`; `tracking` False starts
        afresh; `window` the left view's depth around the hand, if known. Returns None when
        nothing could be fitted."""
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
            # from the last pose moved with the segment, and moved onto the tracker's palm
            # (a wrong posture can hold the fit a few cm off along a flat hand)
            t0 = self._t + (centre - self._centre)
            ks = sorted({*ALWAYS, self._k, SIBLING[self._k]})
            best = self._cheapest(self._fitted(
                [k for k in ks for _ in (0, 1)], cloud, np.repeat(self._R[None], 2 * len(ks), 0),
                np.array([t0, palm_guess] * len(ks)), self.iters, window))
        bad = best is None or not np.isfinite(best[2]) or best[5] > self.max_violation \
            or float(np.linalg.norm(best[1] - palm_guess)) > self.gate \
            or (len(self._residuals) > 5
                and best[2] > self.residual_jump * float(np.median(self._residuals)))
        if bad and (best is None or self._since_search >= self.search_every):
            s = self._search(cloud, pts, centre, palm_guess, window)
            if s is not None and (best is None or s[4] < best[4]):
                best = s
        if best is None or not np.isfinite(best[2]):
            self.reset()
            return None
        R, t, res, k, _cost, viol = best
        self._R, self._t, self._k, self._centre = R, t, k, np.array(centre, float)
        accepted = float(np.linalg.norm(t - palm_guess)) <= self.gate \
            and viol <= self.max_violation
        if accepted:
            self._residuals.append(res)
        return PalmFit(palm=t.copy(), R=R, residual=res, posture=self.models.names[k],
                       accepted=accepted, violation=viol)
