"""Benchmark of the stereo stage: calibration, 3D accuracy (raw triangulation vs the particle
filter), the real STB pair, the filter on real motion capture, and throughput.

    python benchmarks/bench_stereo.py [--quick] [--json OUT] [--studio DIR] [--data DIR]
                                      [--more-seeds A-B] [--palm-fit W] [--segment-connect V]
                                      [--product-only]

Tables on stdout. Studio recordings are rendered once into --studio (cached). Trackers are
initialised from skin detection (the product path; reported as found / not) and, to measure the
3D stage itself, from the true hand-mask ellipse of the first frame (`init="truth"`).
Errors are against the studio's palm centre (truth/frames.csv x, y, z); the tracked point is
the hand blob's centre (or, with dense pairing, the visible hand surface's centre), so the
table also gives the error after removing a constant offset learned on the OTHER recordings
of the same size (leave-one-out), after the constant offset measured on calibration
recordings that are never evaluated (box 11, bottle 12, book 13), and the error of the true
mask centroids triangulated (what perfect 2D centroid tracking would give). Pairings:
centroid (the paper), match (NCC), dense (StereoSGBM over the hand region). The shipped-path
table runs `track_recording` as the pipeline does, with the hints a studio recording carries
now (skin initialisation, palm offset applied), filtered vs raw, on the held-out recordings and
six more held-out seeds (14-19, `STUDIO_MORE`), with a count per image size of the recordings
where tracking failed outright (> 3 cm RMSE) and the median per object; `--more-seeds 20-25`
adds fresh 640x480 recordings of each object for those seeds (nothing was fitted on them).
The shipped path at 640x480 averages in the hand-model fit every 3rd frame (`tracking.handfit`,
hints `palm_fit_weight` 0.5 and `palm_fit_every` 3, which the studio writes for recordings at
least 480 wide); `--palm-fit W` runs the shipped-path table again with the fit's weight set to
W at every size (`--palm-fit 0`: without the fit) and counts the recordings where that is
better or worse; `--segment-connect V` does the same with the segment's 3D connectivity voxel
set to V m (`--segment-connect 0`: without that step, `tracking.stereo.largest_component`);
`--product-only` skips every other section. The throughput table times the
fit every frame, every 2nd and every 3rd frame (shipped), after building the hand model once.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from demograsp.geometry.calibration import calibrate_stereo  # noqa: E402
from demograsp.geometry.camera import StereoCamera  # noqa: E402
from demograsp.geometry.transforms import apply_transform  # noqa: E402
from demograsp.tracking.filter import ParticleFilter3D, rts_smooth  # noqa: E402
from demograsp.tracking.skin import find_hand  # noqa: E402
from demograsp.tracking.stereo import (StereoHandTracker, epipolar_distance,  # noqa: E402
                                       filter_centres, track_recording)


def data_dir(args) -> Path:
    for d in (args.data, "/work/shared/data", str(ROOT / "tests" / "data")):
        if d and Path(d, "opencv_stereo_calib").is_dir():
            return Path(d)
    raise SystemExit("no data folder with opencv_stereo_calib found")


# --------------------------------------------------------------------------- calibration
def bench_calibration(data: Path) -> dict:
    d = data / "opencv_stereo_calib"
    L, R = sorted(glob.glob(str(d / "left*.jpg"))), sorted(glob.glob(str(d / "right*.jpg")))
    t0 = time.perf_counter()
    cam, rep = calibrate_stereo(L, R, board=(9, 6), square=0.025)
    dt = time.perf_counter() - t0
    out = {"pairs": len(rep.pairs), "rms_px": rep.rms, "rms_left_px": rep.rms_left,
           "rms_right_px": rep.rms_right, "worst_pair": rep.pairs[int(np.argmax(
               rep.pair_errors.max(1)))], "worst_pair_px": float(rep.pair_errors.max()),
           "baseline_squares": float(cam.baseline / 0.025), "seconds": dt}
    print("\n## Calibration (OpenCV sample, 13 real pairs, 9x6)")
    print(f"{'pairs':>6} {'stereo RMS px':>14} {'left px':>8} {'right px':>8} "
          f"{'worst pair px':>14} {'baseline (squares)':>19} {'s':>6}")
    print(f"{out['pairs']:>6} {out['rms_px']:>14.3f} {out['rms_left_px']:>8.3f} "
          f"{out['rms_right_px']:>8.3f} {out['worst_pair_px']:>14.3f} "
          f"{out['baseline_squares']:>19.2f} {dt:>6.2f}")
    return out


# --------------------------------------------------------------------------- STB
def bench_stb(data: Path) -> dict:
    import scipy.io as sio

    d = data / "stb_stereo_hand"
    P = json.loads((d / "camera_params.json").read_text())["BB2Stereo"]
    K = np.array([[P["fx"], 0, P["tx"]], [0, P["fy"], P["ty"]], [0, 0, 1.0]])
    cam = StereoCamera(K, np.zeros(5), K, np.zeros(5), np.eye(3),
                       [-P["baseline"] / 1000.0, 0, 0], (640, 480))
    left, right = cv2.imread(str(d / "BB_left_0.png")), cv2.imread(str(d / "BB_right_0.png"))
    joints = sio.loadmat(str(d / "B1Counting_BB.mat"))["handPara"][:, :, 0].T / 1000.0
    palm, mean21 = joints[0], joints.mean(0)
    out: dict = {}
    print("\n## STB real stereo pair (B1Counting frame 0): triangulated hand centre")
    print(f"{'method':<34} {'started':>7} {'epi px':>7} {'to palm mm':>11} "
          f"{'to 21-joint mean mm':>20} {'depth err mm':>13}")
    # a still has no motion: the tracker's own start (which needs motion over skin-coloured
    # scenes) is tried as is, and with the skin-blob rule for stills (`motion_path=False`)
    stills = [find_hand(im, motion_path=False) for im in (left, right)]
    inits = (None, None) if None in stills else tuple((d.center, d.cov) for d in stills)
    for name, n_upd, corr, init in (
            ("skin init (mask centroid)", 0, "centroid", (None, None)),
            ("EM-shift, centroid pairing", 3, "centroid", (None, None)),
            ("EM-shift, matched pairing", 3, "match", (None, None)),
            ("still skin init (mask centroid)", 0, "centroid", inits),
            ("still init, EM-shift, centroid", 3, "centroid", inits),
            ("still init, EM-shift, matched", 3, "match", inits)):
        if name.startswith("still") and inits[0] is None:
            out[name] = {"started": False, "reason": "no skin blob in a still"}
            print(f"{name:<34} {'no':>7}  no skin blob in a still")
            continue
        tr = StereoHandTracker(cam, filter=False, correspondence=corr)
        st = tr.start(left, right, init_left=inits[0] if init[0] is not None else None,
                      init_right=inits[1] if init[1] is not None else None)
        for _ in range(n_upd):
            if st.started:
                st = tr.update(left, right)
        if not st.started:
            out[name] = {"started": False, "reason": tr.last_rejection}
            print(f"{name:<34} {'no':>7}  {tr.last_rejection}")
            continue
        p = st.p_left
        epi = float(epipolar_distance(cam, st.left.center, st.right.center)[0])
        r = {"started": True, "epipolar_px": epi,
             "to_palm_mm": float(np.linalg.norm(p - palm) * 1000),
             "to_mean21_mm": float(np.linalg.norm(p - mean21) * 1000),
             "depth_err_mm": float((p[2] - palm[2]) * 1000)}
        out[name] = r
        print(f"{name:<34} {'yes':>7} {epi:>7.1f} {r['to_palm_mm']:>11.1f} "
              f"{r['to_mean21_mm']:>20.1f} {r['depth_err_mm']:>13.1f}")
    return out


# --------------------------------------------------------------------------- mocap filter
def load_mocap(path: Path) -> np.ndarray:
    lines = path.read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("Frame\t"))
    j = lines[head].split("\t").index("hand_top X")
    return np.asarray([ln.split("\t")[j:j + 3] for ln in lines[head + 1:] if ln.strip()],
                      float) / 1000.0


def bench_mocap(data: Path, quick: bool) -> dict:
    p = load_mocap(data / "dfki_hand_mocap" / "recording.tsv")[::4]
    p = p[:300] if quick else p
    p = p - p.mean(0)
    truth = p[:, [1, 2, 0]] * np.array([1.0, -1.0, 1.0]) + np.array([0.0, 0.05, 1.0])
    cam = StereoCamera.ideal((640, 480), 60.0, 0.10)
    rows = {}
    print(f"\n## Filter on real motion (DFKI hand_top, {len(truth)} frames at 25 Hz, ~1 m, "
          "640x480 virtual pair, white pixel noise)")
    print(f"{'noise px':>8} {'raw cm':>8} {'filter cm':>10} {'RTS cm':>8} {'ms/frame':>9}")
    for sigma in (0.5, 1.5):
        res = []
        for seed in range(1 if quick else 3):
            rng = np.random.default_rng(seed)
            ul = cam.project(truth, "left") + rng.normal(0, sigma, (len(truth), 2))
            ur = cam.project(truth, "right") + rng.normal(0, sigma, (len(truth), 2))
            raw = cam.triangulate(ul, ur)
            pf = ParticleFilter3D(cam, pixel_sigma=sigma, dt=0.04, seed=seed)
            t0 = time.perf_counter()
            est = [pf.step(a, b) for a, b in zip(ul, ur)]
            ms = (time.perf_counter() - t0) / len(est) * 1000
            m = np.array([np.r_[e.p_left, e.v_left] for e in est])
            sm, _ = rts_smooth(m, np.array([e.cov6 for e in est]), 0.04, pf.accel_sigma,
                               velocity_tau=pf.velocity_tau)

            def rm(a):
                return float(np.sqrt(np.mean(np.sum((a[10:] - truth[10:]) ** 2, 1))) * 100)
            res.append((rm(raw), rm(m[:, :3]), rm(sm[:, :3]), ms))
        r = np.mean(res, axis=0)
        rows[str(sigma)] = {"raw_cm": r[0], "filter_cm": r[1], "rts_cm": r[2], "ms": r[3]}
        print(f"{sigma:>8.1f} {r[0]:>8.2f} {r[1]:>10.2f} {r[2]:>8.2f} {r[3]:>9.2f}")
    return rows


# --------------------------------------------------------------------------- studio
STUDIO_QUICK = [("box", 1, 1)]
# how the two views' points are paired: the two tracked centres (paper), the left centre and
# its NCC match in the right image, and the tracker's palm re-centring (skin.hand_in_blob);
# the studio section compares pairings without the hand-model fit (palm_fit=0.0), whatever
# hints the cached render carries (the studio writes the fit for 640x480 since it is shipped)
PAIRINGS = [("centroid", {"correspondence": "centroid"}), ("match", {"correspondence": "match"}),
            ("dense", {"correspondence": "dense"})]
try:
    import inspect

    from demograsp.tracking.emshift import EMShiftTracker
    if "refine" in inspect.signature(EMShiftTracker).parameters:
        PAIRINGS.append(("palm", {"tracker_kw": {"refine": "palm"}}))
except ImportError:           # pragma: no cover
    pass
STUDIO_FULL = [("box", 1, 1), ("bottle", 3, 2), ("book", 4, 2)]
# recordings rendered only to measure calibration constants (the blob -> palm offset); never
# evaluated (synth.studio.HAND_PALM_OFFSET_LEFT was measured on these)
STUDIO_CALIB = [("box", 11, 2), ("bottle", 12, 2), ("book", 13, 2)]
# more calibration-only seeds (box, bottle and book each): the learned palm-offset correction
# (synth.studio.HAND_OFFSET_LINEAR_*) is fitted on these and the three above
# (benchmarks/calibrate_hand_offset.py); never evaluated
STUDIO_CALIB_SEEDS = tuple(range(40, 48))
# and these as well for the kNN correction (demograsp/data/hand_offset_knn.npz): more frames
# helped it on the development recordings (calibrate_hand_offset.py --seeds 11-13,40-47,60-67
# --k 15 --knn); never evaluated
STUDIO_CALIB_KNN_SEEDS = tuple(range(60, 68))
# more held-out seeds for the shipped path only: how often tracking fails outright (the three
# above understated it; nothing was fitted on these)
STUDIO_MORE = [("box", 14, 2), ("bottle", 15, 2), ("book", 16, 2), ("box", 17, 2),
               ("bottle", 18, 2), ("book", 19, 2)]


# seeds looked at while developing (the hand-model fit's weight, the dense re-acquisition, the
# offset residual study): not fresh any more, so `--more-seeds` refuses them
STUDIO_DEV_SEEDS = tuple(range(30, 36))
# bottles only, at 640x480: the frames > 5 cm while the hand reaches behind the bottle
# (`tracking.stereo.OCCLUSION_LATERAL` was chosen on them)
STUDIO_DEV_BOTTLE_SEEDS = tuple(range(50, 60))


def more_seeds(text: str | None) -> list[tuple[str, int, int]]:
    """`--more-seeds A-B` -> (object, seed, 2 demos) for box, bottle and book at each seed."""
    if not text:
        return []
    a, _, b = text.partition("-")
    try:
        lo, hi = int(a), int(b or a)
    except ValueError:
        raise SystemExit(f"--more-seeds: expected A-B (e.g. 20-25), got {text!r}") from None
    if not 0 <= lo <= hi:
        raise SystemExit(f"--more-seeds: expected 0 <= A <= B, got {text!r}")
    taken = ({s for _o, s, _d in STUDIO_FULL + STUDIO_CALIB + STUDIO_MORE}
             | set(STUDIO_DEV_SEEDS) | set(STUDIO_DEV_BOTTLE_SEEDS) | set(STUDIO_CALIB_SEEDS)
             | set(STUDIO_CALIB_KNN_SEEDS))
    if taken & set(range(lo, hi + 1)):
        raise SystemExit(f"--more-seeds {text}: seeds {sorted(taken)} are already used "
                         "(calibration, development or the fixed held-out set)")
    return [(obj, seed, 2) for seed in range(lo, hi + 1) for obj in ("box", "bottle", "book")]


def studio_recordings(root: Path, quick: bool, specs: list | None = None,
                      sizes: tuple | None = None) -> list[tuple[str, Path, tuple[int, int]]]:
    from demograsp.synth.studio import render_recording

    out = []
    for size in sizes or (((640, 480),) if quick else ((320, 240), (640, 480))):
        for obj, seed, demos in (specs or (STUDIO_QUICK if quick else STUDIO_FULL)):
            name = f"{obj}{seed}_d{demos}_{size[0]}"
            path = root / name
            if not (path / "recording.json").is_file():
                print(f"rendering {name} ...", file=sys.stderr, flush=True)
                render_recording(path, object=obj, demos=demos, seed=seed, size=size,
                                 progress=False)
            out.append((name, path, size))
    return out


def bench_studio(root: Path, quick: bool) -> dict:
    from demograsp.recording import Recording

    recs = studio_recordings(root, quick)
    calib = studio_recordings(root, quick, STUDIO_CALIB[:1] if quick else STUDIO_CALIB)
    results: dict = {}
    cache: dict = {}
    calib_off = _calibration_offsets(calib)
    print("\n## Studio recordings: 3D error vs the palm-centre truth (robot frame)")
    print("init=skin: does skin initialisation start the trackers (frame)?  The rest uses "
          "init=truth (first frame's true hand-mask ellipse).")
    for name, path, size in recs:
        rec = Recording.open(path)
        f = rec.truth().frames
        truth = np.c_[f["x"], f["y"], f["z"]]
        blob = apply_transform(rec.robot_T_left, rec.camera.triangulate(
            np.c_[f["l_mx"], f["l_my"]], np.c_[f["r_mx"], f["r_my"]]))
        dist = np.linalg.norm(np.c_[f["xl"], f["yl"], f["zl"]], axis=1)
        skin = track_recording(path, raw=True, progress=False, keep_states=False,
                               max_frames=60, palm_fit=0.0)
        started = np.flatnonzero(np.isfinite(skin.p_robot[:, 0]))
        skin_err = _err(skin.p_robot, truth[:len(skin)], ~skin.lost_left & ~skin.lost_right)
        for corr, kw in PAIRINGS:
            t0 = time.perf_counter()
            tr = track_recording(path, raw=True, progress=False, init="truth",
                                 keep_states=False, palm_fit=0.0, **kw)
            secs = time.perf_counter() - t0
            P, conf, info = filter_centres(rec.camera, tr.left_measured, tr.right_measured,
                                           tr.scores_left, tr.scores_right, tr.lost_left,
                                           tr.lost_right, rec.fps, rec.robot_T_left,
                                           depth_scale=tr.depth_scale)
            both = ~tr.lost_left & ~tr.lost_right
            cache[(name, corr)] = dict(raw=tr.p_robot, filt=P, truth=truth, both=both,
                                       size=size)
            results[f"{name}/{corr}"] = {
                "frames": len(tr), "both_tracked": float(both.mean()),
                "hand_distance_m": [float(dist.min()), float(dist.max())],
                "skin_init_frame": int(started[0]) if started.size else None,
                "skin_init_first60_raw": skin_err,
                "pixel_sigma": info["pixel_sigma"], "pairs_per_s_incl_decode": len(tr) / secs,
                "raw": _err(tr.p_robot, truth, both), "filtered": _err(P, truth, both),
                "filtered_vs_blob_truth": _err(P, blob, both),
                "calib_offset_cm": (calib_off[(corr, size)] * 100).tolist(),
                "raw_calib_offset": _err(tr.p_robot + calib_off[(corr, size)], truth, both),
                "filtered_calib_offset": _err(P + calib_off[(corr, size)], truth, both),
                "true_mask_centroids": _err(blob, truth, np.isfinite(blob[:, 0]))}
    # leave-one-out constant offset (blob centre -> palm centre), same size, same pairing
    for (name, corr), c in cache.items():
        others = [o for (n, k), o in cache.items()
                  if k == corr and n != name and o["size"] == c["size"]]
        if not others:
            continue
        d = np.concatenate([(o["truth"] - o["filt"])[o["both"]] for o in others])
        off = np.nanmedian(d, axis=0)
        results[f"{name}/{corr}"]["filtered_loo_offset"] = _err(c["filt"] + off, c["truth"],
                                                                c["both"])
        results[f"{name}/{corr}"]["loo_offset_cm"] = (off * 100).tolist()
    hdr = (f"{'recording':<18} {'pairing':<9} {'dist m':>9} {'skin@':>5} {'both%':>6} "
           f"{'raw rmse':>8} {'raw max':>7} {'filt rmse':>9} {'filt max':>8} "
           f"{'+LOO off':>8} {'raw+cal':>7} {'max':>5} {'filt+cal':>8} {'max':>5} "
           f"{'vs blob':>7} {'mask bound':>10} {'skin60':>6}")
    print(hdr)
    for key, r in results.items():
        name, corr = key.split("/")
        loo = r.get("filtered_loo_offset", {}).get("rmse_cm", float("nan"))
        d0, d1 = r["hand_distance_m"]
        print(f"{name:<18} {corr:<9} {d0:>4.2f}-{d1:<4.2f}"
              f" {str(r['skin_init_frame']):>5} {100 * r['both_tracked']:>6.1f} "
              f"{r['raw']['rmse_cm']:>8.2f} {r['raw']['max_cm']:>7.2f} "
              f"{r['filtered']['rmse_cm']:>9.2f} {r['filtered']['max_cm']:>8.2f} "
              f"{loo:>8.2f} {r['raw_calib_offset']['rmse_cm']:>7.2f} "
              f"{r['raw_calib_offset']['max_cm']:>5.1f} "
              f"{r['filtered_calib_offset']['rmse_cm']:>8.2f} "
              f"{r['filtered_calib_offset']['max_cm']:>5.1f} "
              f"{r['filtered_vs_blob_truth']['rmse_cm']:>7.2f} "
              f"{r['true_mask_centroids']['rmse_cm']:>10.2f} "
              f"{r['skin_init_first60_raw']['rmse_cm']:>6.2f}")
    print("(cm; max = worst frame while both views track; '+LOO off' = filtered after the "
          "constant offset of the other recordings; '+cal' = after the constant offset "
          "measured on the calibration recordings (box 11, bottle 12, book 13, same size and "
          "pairing, never evaluated); 'vs blob' = filtered vs triangulated "
          "true mask centroids; 'mask bound' = true mask centroids vs palm; 'skin60' = raw rmse of "
          "the first 60 frames when skin initialisation starts the trackers)")
    return results


def _calibration_offsets(calib: list) -> dict:
    """(pairing, size) -> the median truth - filtered offset (robot frame, m) over the
    calibration recordings (init=truth, both views tracked)."""
    from demograsp.recording import Recording

    diffs: dict = {}
    for _name, path, size in calib:
        rec = Recording.open(path)
        f = rec.truth().frames
        truth = np.c_[f["x"], f["y"], f["z"]]
        for corr, kw in PAIRINGS:
            tr = track_recording(path, raw=True, progress=False, init="truth",
                                 keep_states=False, palm_fit=0.0, **kw)
            P, _c, _i = filter_centres(rec.camera, tr.left_measured, tr.right_measured,
                                       tr.scores_left, tr.scores_right, tr.lost_left,
                                       tr.lost_right, rec.fps, rec.robot_T_left,
                                       depth_scale=tr.depth_scale)
            both = ~tr.lost_left & ~tr.lost_right
            diffs.setdefault((corr, size), []).append((truth - P)[both])
    return {k: np.nanmedian(np.concatenate(v), axis=0) for k, v in diffs.items()}


def bgr2hsv_anchor_ms(frames: list) -> float:
    """The speed anchor, timed in the same run: ms per BGR->HSV conversion of these frames."""
    t0 = time.perf_counter()
    for img in frames:
        cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    return (time.perf_counter() - t0) / len(frames) * 1000


def product_hints(size: tuple[int, int], palm_fit: float | None = None) -> dict:
    """The hints a studio recording of this size carries (`studio_tracking_hints`), or with the
    hand-model fit's weight set to `palm_fit` at every size (0: off; the fit every
    `PALM_FIT_HINTS["palm_fit_every"]` frames, as shipped)."""
    from demograsp.synth.studio import PALM_FIT_HINTS, studio_tracking_hints

    h = studio_tracking_hints(size)
    if palm_fit is not None:
        for k in PALM_FIT_HINTS:
            h.pop(k, None)
        if palm_fit > 0:
            h.update(PALM_FIT_HINTS, palm_fit_weight=float(palm_fit))
    return h


def bench_product(root: Path, quick: bool, extra: list | None = None,
                  palm_fit: float | None = None, same_as: dict | None = None,
                  segment_connect: float | None = None) -> dict:
    """The shipped path: `track_recording` with the hints a studio recording carries now
    (`product_hints`: pairing, palm offset, workspace; at 640x480 the hand-model fit), skin
    initialisation, filtered vs raw (the raw points get the same palm offset). `extra`: more
    (object, seed, demos) recordings at 640x480 (`--more-seeds`). `palm_fit` not None: the
    same with the hand-model fit's weight set to it at every size (0: off); a recording whose
    hints that leaves as shipped takes its numbers from `same_as` (the shipped run), if given.
    `segment_connect` not None: the same with the segment's connectivity voxel (m) set to it
    (`StereoHandTracker(segment_connect=...)`; 0: the whole window's hand points)."""
    from demograsp.recording import Recording
    from demograsp.tracking.stereo import hint_tracker_kwargs

    h640 = product_hints((640, 480), palm_fit)
    out: dict = {"hints_640": {k: v for k, v in h640.items() if k != "workspace_robot"}}
    frame = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    out["anchor_bgr2hsv_ms"] = bgr2hsv_anchor_ms([frame] * 200)
    fit = "" if palm_fit is None else (f", hand-model fit at weight {palm_fit:g} at every size"
                                       if palm_fit > 0 else ", without the hand-model fit")
    track_kw = {} if segment_connect is None else {"segment_connect": float(segment_connect)}
    if segment_connect is not None:
        fit += (f", segment connectivity voxel {100 * segment_connect:g} cm"
                if segment_connect > 0 else ", without the segment's connectivity step")
    compared = palm_fit is not None or segment_connect is not None
    print(f"\n## {'Compared' if compared else 'Shipped'} path: track_recording with the "
          f"studio's hints (pairing {h640.get('correspondence')}, hand point "
          f"{h640.get('hand_point', 'visible')}, palm offset {h640.get('palm_offset_left')}, "
          f"at 640 wide palm fit {h640.get('palm_fit_weight', 0):g} every "
          f"{h640.get('palm_fit_every', 1)} frames{fit}), skin initialisation")
    print(f"{'recording':<18} {'both%':>6} {'raw rmse':>8} {'raw max':>7} {'filt rmse':>9} "
          f"{'filt max':>8} {'pairs/s':>8} {'3-seed rmse':>11} {'max':>5} {'>5cm':>5}")
    recs = studio_recordings(root, quick)
    if not quick:
        recs += studio_recordings(root, quick, STUDIO_MORE)
    if extra:
        recs += studio_recordings(root, quick, extra, sizes=((640, 480),))
    frames_by_size: dict = {}          # per size: (error m, confidence) of every tracked frame
    for name, path, size in recs:
        h = product_hints(size, palm_fit)
        if same_as is not None and name in same_as and h == product_hints(size) \
                and not track_kw:
            out[name] = same_as[name]
            fs = out[name]["filtered_seeds"]
            print(f"{name:<18} (hints as shipped: the shipped run's numbers) "
                  f"{fs['rmse_cm']:>11.2f} {fs['max_cm']:>5.1f} {fs['over_5cm']:>5.1f}")
            continue
        rec = Recording.open(path)
        f = rec.truth().frames
        truth = np.c_[f["x"], f["y"], f["z"]]
        kw = {**hint_tracker_kwargs(h), **track_kw}
        t0 = time.perf_counter()
        tr = track_recording(path, progress=False, keep_states=False,
                             palm_offset=np.asarray(h["palm_offset_left"], float), **kw)
        secs = time.perf_counter() - t0
        both = ~tr.lost_left & ~tr.lost_right
        r = {"both_tracked": float(both.mean()), "raw": _err(tr.p_raw_robot + tr.offset,
                                                                truth, both),
             "filtered": _err(tr.p_robot, truth, both), "pairs_per_s_incl_decode": len(tr) / secs}
        # the worst frame varies with the filter's seed alone: the mean over 3 seeds
        seeds = []
        for seed in range(3):
            P, _c, _i = filter_centres(rec.camera, tr.left_measured, tr.right_measured,
                                       tr.scores_left, tr.scores_right, tr.lost_left,
                                       tr.lost_right, rec.fps, rec.robot_T_left, seed=seed,
                                       depth_scale=tr.depth_scale)
            e = _err(P + tr.offset, truth, both)
            e["over_5cm"] = int(np.sum(both & (np.linalg.norm(P + tr.offset - truth, axis=1)
                                               > 0.05)))
            seeds.append(e)
        r["filtered_seeds"] = {k: float(np.mean([e[k] for e in seeds]))
                               for k in ("rmse_cm", "max_cm", "over_5cm")}
        out[name] = r
        err = np.linalg.norm(tr.p_robot - truth, axis=1)
        ok = both & np.isfinite(err)
        frames_by_size.setdefault(size[0], []).append((err[ok], tr.confidence[ok]))
        fs = r["filtered_seeds"]
        print(f"{name:<18} {100 * r['both_tracked']:>6.1f} {r['raw']['rmse_cm']:>8.2f} "
              f"{r['raw']['max_cm']:>7.2f} {r['filtered']['rmse_cm']:>9.2f} "
              f"{r['filtered']['max_cm']:>8.2f} {r['pairs_per_s_incl_decode']:>8.1f} "
              f"{fs['rmse_cm']:>11.2f} {fs['max_cm']:>5.1f} {fs['over_5cm']:>5.1f}")
    print("(cm, robot frame, frames where both views track; max = worst such frame; 3-seed: "
          "filtered again with filter seeds 0-2, mean)")
    for size in sorted({s[0] for _n, _p, s in recs}):
        rm = [out[n]["filtered_seeds"]["rmse_cm"] for n, _p, s in recs if s[0] == size]
        summary = {"recordings": len(rm), "median_rmse_cm": float(np.median(rm)),
                   "at_most_1cm": int(np.sum(np.array(rm) <= 1.0)),
                   "over_1_5cm": int(np.sum(np.array(rm) > 1.5)),
                   "over_3cm": int(np.sum(np.array(rm) > 3.0))}
        out[f"summary_{size}"] = summary
        print(f"{size} wide: {summary['recordings']} recordings, median filtered RMSE "
              f"{summary['median_rmse_cm']:.2f} cm; <= 1 cm {summary['at_most_1cm']}, "
              f"> 1.5 cm {summary['over_1_5cm']}, > 3 cm (tracking failed) "
              f"{summary['over_3cm']}")
        # the objects differ (the hand curls round the bottle): a median per object
        by_obj = {}
        for n, _p, s in recs:
            if s[0] == size:
                by_obj.setdefault(re.match(r"[a-z]+", n).group(), []).append(
                    out[n]["filtered_seeds"]["rmse_cm"])
        out[f"by_object_{size}"] = {o: {"recordings": len(v), "median_rmse_cm":
                                        float(np.median(v))} for o, v in by_obj.items()}
        print(f"{size} wide, median filtered RMSE by object: " + ", ".join(
            f"{o} {np.median(v):.2f} cm ({len(v)})" for o, v in sorted(by_obj.items())))
        if size in frames_by_size:
            e, c = (np.concatenate(v) for v in zip(*frames_by_size[size]))
            cq = confidence_quality(e, c)
            out[f"summary_{size}"]["confidence"] = cq
            print(f"{size} wide, the track's confidence against its error ({cq['frames']} frames "
                  f"both views track): " + "; ".join(
                      f"> {k} cm: {q['frames']} frames, AUC {q['auc']:.2f}, "
                      f"{q['in_lowest_tenth']} in the lowest-confidence tenth"
                      for k, q in cq["over"].items()))
        pps = [out[n]["pairs_per_s_incl_decode"] for n, _p, s in recs if s[0] == size]
        out[f"summary_{size}"]["median_pairs_per_s"] = float(np.median(pps))
        print(f"{size} wide: median {np.median(pps):.1f} pairs/s including decoding, one "
              f"pair = {1000 / np.median(pps) / out['anchor_bgr2hsv_ms']:.0f}x the anchor "
              f"(BGR->HSV of a 640x480 frame, {out['anchor_bgr2hsv_ms']:.3f} ms in this run)")
    return out


def confidence_quality(err_m: np.ndarray, confidence: np.ndarray,
                       thresholds_cm: tuple = (3, 5)) -> dict:
    """How well the track's own confidence points at its bad frames: for each threshold, how
    many frames are off by more (cm), the ROC AUC of low confidence for them (0.5: no better
    than chance; NaN when no or every frame is) and how many of them lie in the tenth of
    the frames with the lowest confidence."""
    from sklearn.metrics import roc_auc_score

    e = np.asarray(err_m, float) * 100
    c = np.asarray(confidence, float)
    low = c <= np.quantile(c, 0.1) if len(c) else np.zeros(0, bool)
    over = {}
    for t in thresholds_cm:
        y = e > t
        auc = float(roc_auc_score(y, -c)) if 0 < y.sum() < len(y) else float("nan")
        over[str(t)] = {"frames": int(y.sum()), "auc": auc,
                        "in_lowest_tenth": int(np.sum(y & low))}
    return {"frames": int(len(e)), "over": over}


def compare_runs(shipped: dict, other: dict, label: str) -> dict:
    """Per recording, where `other`'s 3-seed filtered RMSE is lower / higher than the shipped
    run's by more than 0.02 cm; printed."""
    names = [n for n, v in shipped.items() if isinstance(v, dict) and "filtered_seeds" in v]
    d = np.array([other[n]["filtered_seeds"]["rmse_cm"] - shipped[n]["filtered_seeds"]
                  ["rmse_cm"] for n in names])
    print(f"{label} against shipped, filtered RMSE per recording: better (by > 0.02 cm) on "
          f"{np.sum(d < -0.02)}, worse on {np.sum(d > 0.02)} of {len(d)}")
    return {"better": int(np.sum(d < -0.02)), "worse": int(np.sum(d > 0.02)),
            "recordings": len(d)}


def _err(P: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> dict:
    e = np.linalg.norm(P - truth, axis=1)
    ok = np.asarray(valid, bool) & np.isfinite(e)
    if not ok.any():
        return {"rmse_cm": float("nan"), "max_cm": float("nan"), "n": 0}
    return {"rmse_cm": float(np.sqrt(np.mean(e[ok] ** 2)) * 100),
            "median_cm": float(np.median(e[ok]) * 100), "max_cm": float(e[ok].max() * 100),
            "n": int(ok.sum())}


# --------------------------------------------------------------------------- throughput
def bench_throughput(root: Path, quick: bool) -> dict:
    from demograsp.recording import Recording
    from demograsp.tracking.stereo import hint_tracker_kwargs

    recs = studio_recordings(root, True)
    name, path, _ = recs[0]
    rec = Recording.open(path)
    n = 60 if quick else 150
    L, R = rec.read_frames(list(range(min(n, rec.n_frames))))
    f = rec.truth().frames
    c = lambda v: (np.array([f[f"{v}_mx"][0], f[f"{v}_my"][0]]),  # noqa: E731
                   np.array([[f[f"{v}_cov_xx"][0], f[f"{v}_cov_xy"][0]],
                             [f[f"{v}_cov_xy"][0], f[f"{v}_cov_yy"][0]]]))
    # anchor: BGR->HSV of one 640x480 frame (FIELD-NOTES: 0.43 ms on an unloaded core)
    anchor_ms = bgr2hsv_anchor_ms(L)
    out = {"anchor_bgr2hsv_ms": anchor_ms, "frames": len(L), "cv2_threads": cv2.getNumThreads()}
    # the hand model's surfaces and nearest-point grids are built once per process: timed
    # apart, so that the rows below are what a long recording runs at
    from demograsp.tracking.handfit import CANDIDATES, SurfaceModels
    t0 = time.perf_counter()
    models = SurfaceModels.shared()
    for k in range(len(CANDIDATES)):
        models.near(k, np.zeros((1, 3)))
    out["hand_model_build_s"] = time.perf_counter() - t0
    print(f"\n## Throughput, 640x480, frames in memory ({name}), one core "
          f"(cv2 threads = {cv2.getNumThreads()})")
    print(f"{'configuration':<40} {'pairs/s':>8} {'ms/pair':>8} {'x anchor':>9}")
    for label, kw in (("2 trackers + filter (centroid)", dict(correspondence="centroid")),
                      ("2 trackers + filter (matched pairing)", dict(correspondence="match")),
                      ("2 trackers + filter (dense pairing)", dict(correspondence="dense")),
                      ("  + segment hand point (shipped 320)",
                       hint_tracker_kwargs(product_hints((640, 480), 0.0))),
                      ("  + hand-model fit, every frame",
                       {**hint_tracker_kwargs(product_hints((640, 480))), "palm_fit_every": 1}),
                      ("  + fit every 2nd frame",
                       {**hint_tracker_kwargs(product_hints((640, 480))), "palm_fit_every": 2}),
                      ("  + fit every 3rd frame (shipped 640)",
                       hint_tracker_kwargs(product_hints((640, 480)))),
                      ("  the same, linear offset only (no kNN)",
                       {k: v for k, v in hint_tracker_kwargs(product_hints((640, 480))).items()
                        if k != "hand_offset_knn"}),
                      ("  the same, no score-drop rescue", dict(correspondence="dense",
                                                               rescue=False)),
                      ("2 trackers, raw triangulation", dict(filter=False))):
        tr = StereoHandTracker(rec.camera, rec.robot_T_left, **kw)
        st = tr.start(L[0], R[0], c("l"), c("r"))
        t0 = time.perf_counter()
        for a, b in zip(L[1:], R[1:]):
            tr.update(a, b) if tr.started else tr.start(a, b)
        ms = (time.perf_counter() - t0) / (len(L) - 1) * 1000
        out[label] = {"pairs_per_s": 1000 / ms, "ms": ms, "ratio_to_anchor": ms / anchor_ms}
        print(f"{label:<40} {1000 / ms:>8.1f} {ms:>8.2f} {ms / anchor_ms:>9.1f}")
        del st
    print(f"anchor: BGR->HSV {anchor_ms:.3f} ms/frame in this run; the hand model (9 "
          f"postures' surfaces and grids) built once before the rows, in "
          f"{out['hand_model_build_s']:.1f} s")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short run (one studio recording)")
    ap.add_argument("--json", metavar="OUT", help="write the results as JSON")
    ap.add_argument("--studio", default="/tmp/demograsp_bench_stereo",
                    help="folder for (cached) studio recordings")
    ap.add_argument("--data", default=None, help="data folder (default /work/shared/data)")
    ap.add_argument("--more-seeds", metavar="A-B", default=None,
                    help="also run the shipped path on fresh 640x480 recordings of box, bottle "
                         "and book for each seed A..B (e.g. 20-25; rendered once into --studio)")
    ap.add_argument("--palm-fit", metavar="W", type=float, default=None,
                    help="also run the shipped path with the hand-model fit's weight set to W "
                         "at every size (0-1, hint palm_fit_weight; 0: without the fit) on "
                         "the same recordings, and compare")
    ap.add_argument("--segment-connect", metavar="V", type=float, default=None,
                    help="also run the shipped path with the segment's 3D connectivity voxel "
                         "set to V metres (0: without the connectivity step) on the same "
                         "recordings, and compare")
    ap.add_argument("--product-only", action="store_true",
                    help="only the shipped-path sections (no calibration, STB, mocap, studio "
                         "pairing or throughput sections)")
    args = ap.parse_args(argv)
    if args.palm_fit is not None and not 0.0 <= args.palm_fit <= 1.0:
        raise SystemExit(f"--palm-fit: expected a weight in [0, 1], got {args.palm_fit}")
    if args.segment_connect is not None and not args.segment_connect >= 0.0:
        raise SystemExit(f"--segment-connect: expected a voxel size >= 0, got "
                         f"{args.segment_connect}")
    extra = more_seeds(args.more_seeds)           # a bad range fails before the long runs
    cv2.setNumThreads(1)
    data = data_dir(args)
    root = Path(args.studio)
    root.mkdir(parents=True, exist_ok=True)
    res = {"quick": args.quick, "data": str(data)}
    if not args.product_only:
        res["calibration"] = bench_calibration(data)
        res["stb"] = bench_stb(data)
        res["mocap_filter"] = bench_mocap(data, args.quick)
        res["studio"] = bench_studio(root, args.quick)
    res["product"] = bench_product(root, args.quick, extra)
    if args.palm_fit is not None:
        res["product_palm_fit"] = bench_product(root, args.quick, extra, args.palm_fit,
                                                same_as=res["product"])
        res["palm_fit_vs_shipped"] = compare_runs(
            res["product"], res["product_palm_fit"],
            f"palm fit {args.palm_fit:g} at every size")
    if args.segment_connect is not None:
        res["product_segment_connect"] = bench_product(root, args.quick, extra,
                                                       segment_connect=args.segment_connect)
        res["segment_connect_vs_shipped"] = compare_runs(
            res["product"], res["product_segment_connect"],
            f"segment connectivity voxel {args.segment_connect:g} m")
    if not args.product_only:
        res["throughput"] = bench_throughput(root, args.quick)
    if args.json:
        from demograsp.io import write_json
        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
