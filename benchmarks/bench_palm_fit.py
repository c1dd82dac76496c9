"""Feasibility benchmark (issue 4): the palm centre from fitting the hand model to the segment
cloud, against the shipped segment centre + palm offset, per frame and before the filter.

Why: at 640x480 the shipped track is at 1.28 cm median RMSE on 27 held-out studio recordings
(bench_stereo.py), and the offset models of the segment centre are at their end. With the TRUE
hand orientation, one hand-frame offset still leaves 2.3 cm per frame, and one per object and
phase 2.1 cm. Most of it changes slowly, with the parts of the hand that can be seen. A model
fit sees which parts those are.

What runs: each studio recording is tracked as shipped (`track_recording`, studio hints, skin
initialisation). A measurement hook on `StereoHandTracker._palm_offset` keeps each frame's
segment cloud and changes nothing. Then, per frame where both views track:
- the studio hand (`synth.hand.hand_mjcf`, posed with MuJoCo) is sampled on its surface;
- its camera-facing side is fitted to the cloud by trimmed point-to-point ICP (Kabsch, the
  best 80 % of the matches, 12 iterations);
- each fit starts from the last frame's pose, moved with the segment centre;
- the fitted model's origin is the palm centre.

Posture `--posture true` uses the studio's own joint angles (an oracle). `candidates` (the
default) fits the open hand and the four grasp types at apertures 0.5 and 1 and keeps the
lowest residual. Each fitted run starts from the TRUE pose of its first frame (an oracle; a
real start needs an orientation search). So this measures whether the fit can hold a palm
once it has one. It is not a shippable tracker: ~200 ms a frame with 9 postures.

Cold starts were measured with a side script on the same captures (12 frames of each of six
recordings). The starts were the cloud's principal frame under 4 sign flips x 4 turns, times
the 9 postures, with 8 iterations each, keeping the lowest residual.
- The orientation came out right (< 20 degrees) on 64 of 72 frames; the misses were grasps.
- The palm was 2.2-2.8 cm off (median per recording). The true pose's basin has the lower
  residual (0.29-0.31 against 0.40-0.46 cm), so the cost tells the basins apart, and the
  search missed the true one.
- With starts at 0, +-1.5 and +-3 cm along the viewing ray (box30, true posture), the error
  fell to 1.17 cm median.
Point-to-plane ICP from the same starts was no better: 1.49 cm on box30, 1.25 cm on book31.
A denser search does find the basin: 16 orientations x 5 depths x 3 x 3 shifts across the
view (+-2 cm along the cloud's major axis, +-1.5 cm across it), 6 iterations each, then 30
from the best (true posture, 4 frames each of box30 and book31). The palm error was
0.33-0.89 cm, median 0.46 / 0.47, at the true basin's residual. It costs about 4 s once per
start. So a cold start is a matter of search.

    python benchmarks/bench_palm_fit.py [--quick] [--seeds 30-31] [--objects box,bottle,book]
                                        [--posture candidates|true] [--json OUT]
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def hand_model():
    import mujoco

    from demograsp.synth import hand as HM

    xml = ('<mujoco><asset><material name="skin"/><material name="nail"/></asset><worldbody>'
           + HM.hand_mjcf() + "</worldbody></mujoco>")
    model = mujoco.MjModel.from_xml_string(xml)
    return model, mujoco.MjData(model)


def _sample_geom(mj, model, data, g: int, n: int, rng: np.random.Generator):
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


def model_points(model, data, q: np.ndarray, rng: np.random.Generator, per_m2: float = 6e4):
    """The posed hand's surface (hand frame, m) and its normals: about 6 points per cm^2."""
    import mujoco as mj

    from demograsp.synth import hand as HM

    data.qpos[:] = 0.0
    for j, name in enumerate(HM.JOINTS):
        data.qpos[model.jnt_qposadr[mj.mj_name2id(model, mj.mjtObj.mjOBJ_JOINT, name)]] = q[j]
    data.mocap_pos[0] = 0.0
    data.mocap_quat[0] = [1.0, 0.0, 0.0, 0.0]
    mj.mj_forward(model, data)
    P, N = [], []
    for g in range(model.ngeom):
        name = mj.mj_id2name(model, mj.mjtObj.mjOBJ_GEOM, g) or ""
        if not name.startswith("hand_") or "nail" in name:
            continue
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


def icp(cloud: np.ndarray, Pm: np.ndarray, Nm: np.ndarray, R: np.ndarray, t: np.ndarray,
        iters: int = 12, trim: float = 0.8) -> tuple[np.ndarray, np.ndarray, float]:
    """Fit the model's camera-facing side (the camera at the origin) to `cloud`; returns R, t
    (hand -> left camera) and the trimmed RMS distance (m)."""
    from scipy.spatial import cKDTree

    rms = np.inf
    for _ in range(iters):
        W, Wn = Pm @ R.T + t, Nm @ R.T
        vis = np.einsum("ij,ij->i", Wn, -W) > 0
        dist, j = cKDTree(W[vis]).query(cloud)
        keep = dist <= np.quantile(dist, trim)
        R, t = kabsch(Pm[vis][j[keep]], cloud[keep])
        rms = float(np.sqrt(np.mean(dist[keep] ** 2)))
    return R, t, rms


def capture(path: Path) -> tuple[dict, object]:
    """Track as shipped; per frame the segment cloud, its centre and the shipped offset."""
    import demograsp.tracking.stereo as S
    from demograsp.recording import Recording
    from demograsp.synth.studio import studio_tracking_hints

    cur, cap = {"i": -1}, {}
    frames, palm_offset = Recording.frames, S.StereoHandTracker._palm_offset

    def frames_hook(self, *a, **k):
        for item in frames(self, *a, **k):
            cur["i"] = item[0]
            yield item

    def offset_hook(self, p, cov, tracking, points=None):
        off = palm_offset(self, p, cov, tracking, points)
        cap[cur["i"]] = {"p": np.array(p), "off": None if off is None else np.array(off),
                         "pts": None if points is None else np.asarray(points, float)}
        return off

    h = studio_tracking_hints()
    Recording.frames, S.StereoHandTracker._palm_offset = frames_hook, offset_hook
    try:
        tr = S.track_recording(path, progress=False, keep_states=False,
                               palm_offset=np.asarray(h["palm_offset_left"], float),
                               **S.hint_tracker_kwargs(h))
    finally:
        Recording.frames, S.StereoHandTracker._palm_offset = frames, palm_offset
    return cap, tr


def evaluate(path: Path, obj: str, seed: int, demos: int, posture: str,
             rng: np.random.Generator) -> dict:
    from demograsp.recording import Recording
    from demograsp.synth import hand as HM
    from demograsp.synth.studio import plan_recording

    rec = Recording.open(path)
    Tr = np.asarray(rec.robot_T_left, float)
    cap, tr = capture(path)
    n = len(tr)
    state = plan_recording(obj, demos, seed).timeline.evaluate(np.arange(n) / rec.fps)
    f = rec.truth().frames
    if np.abs(state["pos"] - np.c_[f["x"], f["y"], f["z"]]).max() > 1e-6:
        raise SystemExit(f"{path}: the studio plan of {obj} seed {seed} does not give this "
                         "recording's truth (rendered with other settings?)")
    truth = (state["pos"] - Tr[:3, 3]) @ Tr[:3, :3]            # robot -> left camera frame
    rot = np.einsum("ji,njk->nik", Tr[:3, :3], state["rot"])   # hand axes, left frame
    model, data = hand_model()
    cands = {"open": model_points(model, data, HM.posture_vector("open"), rng)}
    for gt in ("cylindrical", "spherical", "pinch", "lateral"):
        for a in (0.5, 1.0):
            cands[f"{gt}{a}"] = model_points(model, data, HM.preshape(gt, np.array([a]))[0], rng)
    both = ~tr.lost_left & ~tr.lost_right
    rows, R, t, p_last = [], None, None, None
    t0 = time.perf_counter()
    for i in range(n):
        c = cap.get(i)
        if c is None or not both[i] or c["pts"] is None or len(c["pts"]) < 50 \
                or not np.all(np.isfinite(c["p"])):
            R = None if c is None or c["pts"] is None else R       # a new run starts afresh
            continue
        cloud = c["pts"][rng.choice(len(c["pts"]), min(400, len(c["pts"])), replace=False)]
        if R is None:
            R, t = rot[i].copy(), truth[i].copy()                  # oracle start of a run
        else:
            t = t + (c["p"] - p_last)                              # move with the segment
        if posture == "true":
            R, t, res = icp(cloud, *model_points(model, data, state["posture"][i], rng), R, t)
        else:
            R, t, res = min((icp(cloud, Pm, Nm, R, t) for Pm, Nm in cands.values()),
                            key=lambda f: f[2])
        p_last = c["p"].copy()
        shipped = c["p"] + (c["off"] if c["off"] is not None else 0.0)
        ang = np.degrees(np.arccos(np.clip((np.trace(R.T @ rot[i]) - 1) / 2, -1.0, 1.0)))
        rows.append((np.linalg.norm(t - truth[i]), np.linalg.norm(shipped - truth[i]), ang,
                     str(state["phase"][i])))
    secs = time.perf_counter() - t0
    e_fit = np.array([r[0] for r in rows]) * 100
    e_ship = np.array([r[1] for r in rows]) * 100
    ang = np.array([r[2] for r in rows])
    phase = np.array([r[3] for r in rows])

    def rms(e):
        return float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan")

    out = {"frames": len(rows), "fit_rmse_cm": rms(e_fit), "fit_median_cm": float(np.median(e_fit)),
           "shipped_rmse_cm": rms(e_ship), "shipped_median_cm": float(np.median(e_ship)),
           "rot_err_median_deg": float(np.median(ang)), "rot_err_over_30deg": int(np.sum(ang > 30)),
           "ms_per_frame": 1000 * secs / max(len(rows), 1), "phases": {}}
    for ph in ("rest", "reach", "grasp", "retreat"):
        m = phase == ph
        if m.any():
            out["phases"][ph] = {"frames": int(m.sum()), "fit_rmse_cm": rms(e_fit[m]),
                                 "shipped_rmse_cm": rms(e_ship[m]),
                                 "rot_err_median_deg": float(np.median(ang[m]))}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="30-31", help="studio seeds A-B (default 30-31)")
    ap.add_argument("--objects", default="box,bottle,book")
    ap.add_argument("--posture", choices=("candidates", "true"), default="candidates")
    ap.add_argument("--studio", default="/tmp/demograsp_bench_stereo",
                    help="folder for (cached) studio recordings")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--quick", action="store_true", help="one recording (the first seed's box)")
    args = ap.parse_args(argv)
    m = re.fullmatch(r"(\d+)(?:-(\d+))?", args.seeds)
    if not m:
        raise SystemExit(f"--seeds: expected A-B, got {args.seeds!r}")
    lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
    objects = [o for o in args.objects.split(",") if o]
    if args.quick:
        hi, objects = lo, objects[:1]
    from demograsp.synth.studio import render_recording

    import cv2

    cv2.setNumThreads(1)
    # anchor: BGR->HSV of one 640x480 frame, timed in the same run (the machine is shared)
    frame = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    t0 = time.perf_counter()
    for _ in range(200):
        cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    anchor_ms = (time.perf_counter() - t0) / 200 * 1000
    root = Path(args.studio)
    res: dict = {"posture": args.posture, "anchor_bgr2hsv_ms": anchor_ms}
    rng = np.random.default_rng(0)
    print(f"## Palm from a hand-model fit (posture {args.posture}; oracle start of each run) vs "
          "the shipped segment centre + offset, per frame, 640x480, before the filter")
    print(f"{'recording':<18} {'frames':>6} {'fit rmse':>8} {'median':>7} {'shipped':>8} "
          f"{'median':>7} {'rot med':>7} {'>30deg':>6} {'ms/fr':>6}   per phase fit/shipped rmse")
    for seed in range(lo, hi + 1):
        for obj in objects:
            name = f"{obj}{seed}_d2_640"
            path = root / name
            if not (path / "recording.json").is_file():
                print(f"rendering {name} ...", file=sys.stderr, flush=True)
                render_recording(path, object=obj, demos=2, seed=seed, size=(640, 480),
                                 progress=False)
            r = evaluate(path, obj, seed, 2, args.posture, rng)
            r["ms_per_frame_x_anchor"] = r["ms_per_frame"] / anchor_ms
            res[name] = r
            ph = "  ".join(f"{k} {v['fit_rmse_cm']:.2f}/{v['shipped_rmse_cm']:.2f}"
                           for k, v in r["phases"].items())
            print(f"{name:<18} {r['frames']:>6} {r['fit_rmse_cm']:>8.2f} {r['fit_median_cm']:>7.2f} "
                  f"{r['shipped_rmse_cm']:>8.2f} {r['shipped_median_cm']:>7.2f} "
                  f"{r['rot_err_median_deg']:>7.1f} {r['rot_err_over_30deg']:>6} "
                  f"{r['ms_per_frame']:>6.0f}   {ph}", flush=True)
    print("(cm against the studio's palm centre, frames where both views track; rot: the fit's "
          f"orientation against the true hand axes; ms/fr: the fit alone, the anchor BGR->HSV "
          f"{anchor_ms:.3f} ms in this run)")
    if args.json:
        from demograsp.io import write_json
        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
