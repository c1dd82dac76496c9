"""Benchmark (issue 4): the palm centre from fitting the hand model to the segment cloud,
against the shipped segment centre + palm offset, before and after the filter.

Why: at 640x480 the shipped track is at 1.28 cm median RMSE on 27 held-out studio recordings
(bench_stereo.py), and the offset models of the segment centre are at their end. With the TRUE
hand orientation, one hand-frame offset still leaves 2.3 cm per frame, and one per object and
phase 2.1 cm. Most of it changes slowly, with the parts of the hand that can be seen. A model
fit sees which parts those are.

What runs: each studio recording is tracked as shipped (`track_recording`, studio hints, skin
initialisation). Measurement hooks on `StereoHandTracker._palm_offset` and `filter_centres`
keep each frame's segment cloud and the filter's inputs, and change nothing. Then, per frame
where both views track:
- the studio hand (`synth.hand.hand_mjcf`, posed with MuJoCo) is sampled on its surface;
- its camera-facing side is fitted to the cloud by trimmed point-to-point ICP (Kabsch, the
  best 80 % of the matches, 12 iterations);
- each fit starts from the last frame's pose, moved with the segment centre;
- the fit keeps the lowest residual over 9 candidate postures (the open hand and the four grasp
  types at apertures 0.5 and 1), or the studio's own joint angles with `--posture true` (an
  oracle);
- the fitted model's origin is the palm centre.

The first frame of each run (after a loss) is started in one of two ways.
- `--start search` (the default): a search from the cloud's principal frame. The starts are
  4 sign flips x 4 turns about its minor axis, 5 depths along the viewing ray (+-3 cm), and
  3 x 3 shifts across it (+-2 cm along the major axis, +-1.5 cm across it), for the open hand
  and the cylindrical and spherical pre-shapes at 0.5. Each start gets 4 iterations; the best
  gets 20 more for each candidate posture.
- `--start truth`: the true pose (an oracle).
The fitted palms, projected into both views, replace the filter's measurements, and the
shipped particle filter + smoother runs on them (3 filter seeds, as bench_stereo).

Measured with a side script on the same captures, cold starts without the translation search
(principal frame x 16 orientations x 9 postures, 8 iterations) got the orientation right on 64
of 72 frames but left the palm 2.2-2.8 cm off. That was in a basin of higher residual than the
true pose's (0.40-0.46 against 0.29-0.31 cm). Point-to-plane ICP did no better (1.25-1.49 cm
with depth starts). The translation search finds the true basin (0.33-0.89 cm, median 0.46 on
8 frames).

Measured, `--start search`, the nine held-out 640 recordings of bench_stereo (1/3/4 and
14-19), filtered RMSE cm fit / shipped:
- box1 0.79 / 1.10, book19 0.76 / 1.28, box17 1.22 / 1.26;
- book4 0.98 / 0.65, book16 1.90 / 1.10, bottle3 2.48 / 1.03, box14 2.45 / 1.37, bottle15
  2.00 / 1.62, bottle18 2.05 / 1.96;
- median 1.90 against 1.26.
Before the filter, the fit's median per frame is 0.56-0.87 cm (book16 1.96). But it loses the
pose for runs of frames, in a wrong basin after a fast move or an occlusion (bottle3 45.7,
box14 42.3, bottle15 28.7 frames > 5 cm), and the warm start never leaves that basin. The
wrong basins are turned hands: the orientation is > 30 degrees off on 50 frames of bottle3 and
85 of box14. A rerun of box14 gave 3.05 cm instead of 2.45 from the point sampling alone. The
fresh seeds 30-31 with the true start looked better: 0.42-0.70 cm RMSE per frame on 3 of 6
(book31 0.95), against 1.13-1.46 shipped.

Not a shippable tracker yet. It needs a way out of a wrong basin (a re-search when the
residual rises, several hypotheses carried along). It takes ~250-430 ms a frame with 9
postures (the shipped pairs take ~10 ms), and several seconds per start. The tracker's own fit
(`tracking.handfit.PalmFitter`, `StereoHandTracker(palm_fit=...)`) shares this model and its
sampling, and is the faster, gated variant: point-to-plane, 3-4 postures a frame, a re-search
when it leaves the segment-based palm by > 3 cm, averaged with that palm (bench_stereo.py
--palm-fit).

    python benchmarks/bench_palm_fit.py [--quick] [--seeds 30-31] [--objects box,bottle,book]
        [--recordings NAME,...] [--start search|truth] [--posture candidates|true] [--json OUT]
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from demograsp.tracking.handfit import TURNS, hand_model, kabsch, model_points  # noqa: E402


# the hand model's surface sampling, shared with the tracker's fit (`tracking.handfit`); this
# benchmark samples it denser (about 6 points per cm^2)
BENCH_DENSITY = 6e4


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
    import demograsp.tracking.offline as O
    import demograsp.tracking.stereo as S
    from demograsp.recording import Recording
    from demograsp.synth.studio import studio_tracking_hints

    cur, cap = {"i": -1}, {}
    # the filter is hooked where `track_recording` calls it: in `tracking.offline`
    frames, palm_offset, filt = Recording.frames, S.StereoHandTracker._palm_offset, \
        O.filter_centres

    def frames_hook(self, *a, **k):
        for item in frames(self, *a, **k):
            cur["i"] = item[0]
            yield item

    def offset_hook(self, p, cov, tracking, points=None):
        off = palm_offset(self, p, cov, tracking, points)
        cap[cur["i"]] = {"p": np.array(p), "off": None if off is None else np.array(off),
                         "pts": None if points is None else np.asarray(points, float)}
        return off

    def filter_hook(*a, **k):
        cap["filter"] = (a, k)
        return filt(*a, **k)

    h = studio_tracking_hints()
    Recording.frames, S.StereoHandTracker._palm_offset = frames_hook, offset_hook
    O.filter_centres = filter_hook
    try:
        tr = S.track_recording(path, progress=False, keep_states=False,
                               palm_offset=np.asarray(h["palm_offset_left"], float),
                               palm_fit=0.0, **S.hint_tracker_kwargs(h))   # the clouds alone
    finally:
        Recording.frames, S.StereoHandTracker._palm_offset = frames, palm_offset
        O.filter_centres = filt
    if "filter" not in cap:
        raise RuntimeError("track_recording did not call tracking.offline.filter_centres")
    return cap, tr


def search_start(cloud: np.ndarray, p: np.ndarray, axes: np.ndarray, starts: list,
                 cands: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """A cold start: ICP from the cloud's principal frame `axes` under 16 orientations, 5
    depths and 3 x 3 shifts for each model in `starts` (4 iterations each); the best refined
    with every candidate posture (20 iterations), the lowest residual kept."""
    u = p / np.linalg.norm(p)
    best = None
    for Pm, Nm in starts:
        for T in TURNS:
            R0 = axes @ T
            c0 = p - R0 @ Pm.mean(0)
            for dd in (-0.03, -0.015, 0.0, 0.015, 0.03):
                for dx in (-0.02, 0.0, 0.02):
                    for dy in (-0.015, 0.0, 0.015):
                        r = icp(cloud, Pm, Nm, R0,
                                c0 + dd * u + axes[:, 0] * dx + axes[:, 1] * dy, iters=4)
                        if best is None or r[2] < best[2]:
                            best = r
    return min((icp(cloud, Pm, Nm, best[0], best[1], iters=20) for Pm, Nm in cands.values()),
               key=lambda f: f[2])


def evaluate(path: Path, obj: str, seed: int, demos: int, posture: str, start: str,
             rng: np.random.Generator) -> dict:
    import demograsp.tracking.stereo as S
    from demograsp.recording import Recording
    from demograsp.synth import hand as HM
    from demograsp.synth.studio import plan_recording

    rec = Recording.open(path)
    Tr = np.asarray(rec.robot_T_left, float)
    cap, tr = capture(path)
    n = len(tr)
    state = plan_recording(obj, demos, seed).timeline.evaluate(np.arange(n) / rec.fps)
    f = rec.truth().frames
    truth_robot = np.c_[f["x"], f["y"], f["z"]]
    if np.abs(state["pos"] - truth_robot).max() > 1e-6:
        raise SystemExit(f"{path}: the studio plan of {obj} seed {seed} does not give this "
                         "recording's truth (rendered with other settings?)")
    truth = (state["pos"] - Tr[:3, 3]) @ Tr[:3, :3]            # robot -> left camera frame
    rot = np.einsum("ji,njk->nik", Tr[:3, :3], state["rot"])   # hand axes, left frame
    hand = hand_model()
    cands = {"open": model_points(hand, HM.posture_vector("open"), rng, BENCH_DENSITY)}
    for gt in ("cylindrical", "spherical", "pinch", "lateral"):
        for a in (0.5, 1.0):
            cands[f"{gt}{a}"] = model_points(hand, HM.preshape(gt, np.array([a]))[0], rng,
                                             BENCH_DENSITY)
    starts = [cands[k] for k in ("open", "cylindrical0.5", "spherical0.5")]
    both = ~tr.lost_left & ~tr.lost_right
    fit = np.full((n, 3), np.nan)
    rows, R, t, p_last, n_starts = [], None, None, None, 0
    t0 = time.perf_counter()
    for i in range(n):
        c = cap.get(i)
        if c is None or not both[i] or c["pts"] is None or len(c["pts"]) < 50 \
                or not np.all(np.isfinite(c["p"])):
            R = None if c is None or c["pts"] is None else R       # a new run starts afresh
            continue
        cloud = c["pts"][rng.choice(len(c["pts"]), min(400, len(c["pts"])), replace=False)]
        if R is None:
            if start == "truth":
                R, t = rot[i].copy(), truth[i].copy()              # oracle start of a run
            else:
                axes = S.principal_frame(np.cov(c["pts"].T), c["p"] / np.linalg.norm(c["p"]),
                                         min_ratio=S.HAND_AXES_RATIO)
                if not np.all(np.isfinite(axes)):
                    continue                                       # a round cloud: wait
                R, t, _res = search_start(cloud, c["p"], axes, starts, cands)
            n_starts += 1
        else:
            t = t + (c["p"] - p_last)                              # move with the segment
            if posture == "true":
                R, t, _res = icp(cloud, *model_points(hand, state["posture"][i], rng,
                                                      BENCH_DENSITY), R, t)
            else:
                R, t, _res = min((icp(cloud, Pm, Nm, R, t) for Pm, Nm in cands.values()),
                                 key=lambda f: f[2])
        p_last = c["p"].copy()
        fit[i] = t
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

    # the filter on the fitted palms (projected into both views) and on the shipped inputs
    a, k = cap["filter"]
    a = list(a)
    ml, mr = np.array(a[1], float), np.array(a[2], float)
    ok = np.all(np.isfinite(fit), axis=1)
    ml[ok], mr[ok] = rec.camera.project(fit[ok], "left"), rec.camera.project(fit[ok], "right")
    filtered: dict = {"fit": [], "shipped": []}
    for fs in range(3):
        for name, args, off in (("fit", [a[0], ml, mr] + a[3:], 0.0),
                                ("shipped", list(cap["filter"][0]), tr.offset)):
            P, _c, _i = S.filter_centres(*args, **{**k, "seed": fs})
            e = np.linalg.norm(P + off - truth_robot, axis=1) * 100
            m = both & np.isfinite(e)
            filtered[name].append((rms(e[m]), float(e[m].max()), int(np.sum(e[m] > 5))))
    out = {"frames": len(rows), "fitted_frames": int(ok.sum()), "starts": n_starts,
           "fit_rmse_cm": rms(e_fit), "fit_median_cm": float(np.median(e_fit)),
           "shipped_rmse_cm": rms(e_ship), "shipped_median_cm": float(np.median(e_ship)),
           "rot_err_median_deg": float(np.median(ang)), "rot_err_over_30deg": int(np.sum(ang > 30)),
           "ms_per_frame": 1000 * secs / max(len(rows), 1), "phases": {}}
    for name, v in filtered.items():
        out[f"filtered_{name}"] = {"rmse_cm": float(np.mean([x[0] for x in v])),
                                   "max_cm": float(np.mean([x[1] for x in v])),
                                   "over_5cm": float(np.mean([x[2] for x in v]))}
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
    ap.add_argument("--recordings", default=None, metavar="NAME,...",
                    help="studio recordings by name instead (e.g. box1_d1_640,bottle3_d2_640)")
    ap.add_argument("--start", choices=("search", "truth"), default="search")
    ap.add_argument("--posture", choices=("candidates", "true"), default="candidates")
    ap.add_argument("--studio", default="/tmp/demograsp_bench_stereo",
                    help="folder for (cached) studio recordings")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--quick", action="store_true", help="one recording (the first one)")
    args = ap.parse_args(argv)
    specs = []
    if args.recordings:
        for name in args.recordings.split(","):
            m = re.fullmatch(r"([a-z]+)(\d+)_d(\d+)_(\d+)", name)
            if not m:
                raise SystemExit(f"--recordings: {name!r} is not a studio name like box1_d1_640")
            specs.append((m.group(1), int(m.group(2)), int(m.group(3)), int(m.group(4))))
    else:
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", args.seeds)
        if not m:
            raise SystemExit(f"--seeds: expected A-B, got {args.seeds!r}")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        specs = [(obj, seed, 2, 640) for seed in range(lo, hi + 1)
                 for obj in args.objects.split(",") if obj]
    if args.quick:
        specs = specs[:1]
    import cv2

    from demograsp.synth.studio import render_recording

    cv2.setNumThreads(1)
    # anchor: BGR->HSV of one 640x480 frame, timed in the same run (the machine is shared)
    frame = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    t0 = time.perf_counter()
    for _ in range(200):
        cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    anchor_ms = (time.perf_counter() - t0) / 200 * 1000
    root = Path(args.studio)
    res: dict = {"start": args.start, "posture": args.posture, "anchor_bgr2hsv_ms": anchor_ms}
    rng = np.random.default_rng(0)
    print(f"## Palm from a hand-model fit (start {args.start}, posture {args.posture}) vs the "
          "shipped segment centre + offset")
    print(f"{'recording':<18} {'frames':>6} {'starts':>6} {'fit med':>7} {'ship med':>8} "
          f"{'rot med':>7} {'>30deg':>6} {'fit filt':>8} {'max':>5} {'>5cm':>5} "
          f"{'ship filt':>9} {'max':>5} {'>5cm':>5} {'ms/fr':>6}")
    for obj, seed, demos, width in specs:
        name = f"{obj}{seed}_d{demos}_{width}"
        path = root / name
        if not (path / "recording.json").is_file():
            print(f"rendering {name} ...", file=sys.stderr, flush=True)
            render_recording(path, object=obj, demos=demos, seed=seed,
                             size=(width, width * 3 // 4), progress=False)
        r = evaluate(path, obj, seed, demos, args.posture, args.start, rng)
        r["ms_per_frame_x_anchor"] = r["ms_per_frame"] / anchor_ms
        res[name] = r
        ff, fsh = r["filtered_fit"], r["filtered_shipped"]
        print(f"{name:<18} {r['frames']:>6} {r['starts']:>6} {r['fit_median_cm']:>7.2f} "
              f"{r['shipped_median_cm']:>8.2f} {r['rot_err_median_deg']:>7.1f} "
              f"{r['rot_err_over_30deg']:>6} {ff['rmse_cm']:>8.2f} {ff['max_cm']:>5.1f} "
              f"{ff['over_5cm']:>5.1f} {fsh['rmse_cm']:>9.2f} {fsh['max_cm']:>5.1f} "
              f"{fsh['over_5cm']:>5.1f} {r['ms_per_frame']:>6.0f}", flush=True)
    done = [v for k, v in res.items() if isinstance(v, dict) and "filtered_fit" in v]
    if done:
        fit_med = float(np.median([v["filtered_fit"]["rmse_cm"] for v in done]))
        ship_med = float(np.median([v["filtered_shipped"]["rmse_cm"] for v in done]))
        res["median_filtered_rmse_cm"] = {"fit": fit_med, "shipped": ship_med}
        print(f"median filtered RMSE over {len(done)} recordings: fit {fit_med:.2f} cm, "
              f"shipped {ship_med:.2f} cm")
    print("(cm against the studio's palm centre, frames where both views track; med: per frame "
          "before the filter; filt: filtered RMSE, mean of filter seeds 0-2; rot: the fit's "
          "orientation against the true hand axes; ms/fr: the fit alone, the anchor BGR->HSV "
          f"{anchor_ms:.3f} ms in this run)")
    if args.json:
        from demograsp.io import write_json
        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
