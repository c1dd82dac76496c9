"""Benchmark of the 2D hand tracker (issue 3): ours (colour, colour+texture) against OpenCV
CamShift, OpenCV CSRT and MediaPipe Hands, on the same frames, in one run.

Data
  studio   : studio recordings over the skin-hued wooden table (demograsp.synth.studio), left
             view, truth = per-frame hand-mask centroid l_mx, l_my and covariance; every tracker
             starts from the truth ellipse of frame 0 (its 2-sigma box for the box trackers).
  wood     : procedural frames (tracking.procedural): a shaded hand blob whose colour is the
             wood's own hue/saturation over grain -- colour cannot separate them, texture can.
  real     : tests/data/real_hand_video (MediaPipe 0.10.21 labels), our trackers from skin
             initialisation; the box trackers from the same skin detection's 2-sigma box.
             centre inside the labelled box / 2-sigma box IoU >= 0.3 (the hand, not the arm).
  stb      : the real STB stereo pair: skin initialisation (find_hand) in each view against the
             projected ground-truth joints.
Metrics: median centre error (px), lost = the tracker's own flag, off = centre outside the
truth hand's 2-sigma ellipse, cpu ms per frame (time.process_time around the per-frame update,
one thread), and our time / CamShift's time in the same run.

CSRT runs in `.venv-contrib` (opencv-contrib-python-headless) and MediaPipe in `.venv-mp`
(mediapipe 0.10.21, numpy<2), each as a subprocess of this file (`--worker`), so their
packages never meet ours. Missing venvs are reported, not fatal.

    python benchmarks/bench_tracking.py [--quick] [--json OUT] [--cache DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


# ----------------------------------------------------------------------------- workers
# (run in foreign venvs: only cv2 + numpy + mediapipe, never demograsp)
def _read_frames(src: str) -> list[np.ndarray]:
    p = Path(src)
    if p.is_dir():
        return [cv2.imread(str(f)) for f in sorted(p.glob("*.png"))]
    cap = cv2.VideoCapture(str(p))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(f)
    return out


def worker_csrt(frames: list[np.ndarray], box: list[float]) -> dict:
    tr = cv2.TrackerCSRT_create() if hasattr(cv2, "TrackerCSRT_create") else cv2.TrackerCSRT.create()
    tr.init(frames[0], tuple(int(round(v)) for v in box))
    xs, ys, lost, ts = [box[0] + box[2] / 2], [box[1] + box[3] / 2], [False], []
    for f in frames[1:]:
        t0 = time.process_time()
        ok, b = tr.update(f)
        ts.append(time.process_time() - t0)
        xs.append(b[0] + b[2] / 2)
        ys.append(b[1] + b[3] / 2)
        lost.append(not ok)
    return {"x": xs, "y": ys, "lost": lost, "ms": 1000 * float(np.mean(ts))}


def worker_mediapipe(frames: list[np.ndarray], box: list[float]) -> dict:
    import mediapipe as mp
    hands = mp.solutions.hands.Hands(static_image_mode=False, max_num_hands=1,
                                     model_complexity=1, min_detection_confidence=0.5,
                                     min_tracking_confidence=0.5)
    xs, ys, lost, ts = [], [], [], []
    for f in frames:
        rgb = cv2.cvtColor(f, cv2.COLOR_BGR2RGB)
        t0 = time.process_time()
        res = hands.process(rgb)
        ts.append(time.process_time() - t0)
        if res.multi_hand_landmarks:
            lm = res.multi_hand_landmarks[0].landmark
            h, w = f.shape[:2]
            pts = np.array([[lm[i].x * w, lm[i].y * h] for i in (0, 5, 9, 13, 17)])
            xs.append(float(pts[:, 0].mean()))
            ys.append(float(pts[:, 1].mean()))
            lost.append(False)
        else:
            xs.append(float("nan"))
            ys.append(float("nan"))
            lost.append(True)
    return {"x": xs, "y": ys, "lost": lost, "ms": 1000 * float(np.mean(ts[1:] or ts))}


def run_worker(args: argparse.Namespace) -> int:
    cv2.setNumThreads(1)
    frames = _read_frames(args.frames)
    box = [float(v) for v in args.box.split(",")]
    fn = {"csrt": worker_csrt, "mediapipe": worker_mediapipe}[args.worker]
    Path(args.worker_out).write_text(json.dumps(fn(frames, box)))
    return 0


def foreign(kind: str, venv: str, frames_src: str, box: list[float]) -> dict:
    py = ROOT / venv / "bin" / "python"
    if not py.is_file():
        return {"error": f"{venv} not found"}
    with tempfile.TemporaryDirectory() as td:
        out = Path(td) / "out.json"
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        r = subprocess.run([str(py), __file__, "--worker", kind, "--frames", frames_src,
                            "--box", ",".join(f"{v:.2f}" for v in box), "--worker-out", str(out)],
                           capture_output=True, text=True, env=env, timeout=3600)
        if r.returncode != 0 or not out.is_file():
            return {"error": (r.stderr.strip().splitlines() or ["failed"])[-1][:200]}
        return json.loads(out.read_text())


# ----------------------------------------------------------------------------- our side
def ours(frames: list[np.ndarray], features: str, center, cov, mask=None, refine=None,
         **kw) -> dict:
    from demograsp.tracking import EMShiftTracker
    tr = EMShiftTracker(features=features, refine=refine, **kw)
    st = tr.start(frames[0], center=center, cov=cov, mask=mask)
    xs, ys, lost, ts, covs = [st.center[0]], [st.center[1]], [False], [], [st.cov]
    for f in frames[1:]:
        t0 = time.process_time()
        st = tr.update(f)
        ts.append(time.process_time() - t0)
        xs.append(st.center[0])
        ys.append(st.center[1])
        lost.append(st.lost)
        covs.append(st.cov)
    return {"x": xs, "y": ys, "lost": lost, "ms": 1000 * float(np.mean(ts)),
            "cov": np.array(covs)}


def camshift(frames: list[np.ndarray], box: list[float]) -> dict:
    """OpenCV's CamShift sample: hue histogram (16 bins) of the box with S > 60, V > 32."""
    x, y, w, h = (int(round(v)) for v in box)
    hsv = cv2.cvtColor(frames[0], cv2.COLOR_BGR2HSV)
    roi, m = hsv[y:y + h, x:x + w], cv2.inRange(hsv[y:y + h, x:x + w], (0, 60, 32), (180, 255, 255))
    hist = cv2.calcHist([roi], [0], m, [16], [0, 180])
    cv2.normalize(hist, hist, 0, 255, cv2.NORM_MINMAX)
    win = (x, y, w, h)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 1)
    xs, ys, lost, ts, areas = [x + w / 2], [y + h / 2], [False], [], [w * h]
    for f in frames[1:]:
        t0 = time.process_time()
        hsv = cv2.cvtColor(f, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, (0, 60, 32), (180, 255, 255))
        prob = cv2.calcBackProject([hsv], [0], hist, [0, 180], 1)
        prob &= mask
        rect, win = cv2.CamShift(prob, win, crit)
        ts.append(time.process_time() - t0)
        if win[2] <= 0 or win[3] <= 0:
            win = (x, y, w, h)
            lost.append(True)
        else:
            lost.append(False)
        xs.append(rect[0][0])
        ys.append(rect[0][1])
        areas.append(rect[1][0] * rect[1][1])
    return {"x": xs, "y": ys, "lost": lost, "ms": 1000 * float(np.mean(ts)),
            "area_ratio_median": float(np.median(np.array(areas) / (w * h)))}


def box_of(center, cov, n: float = 2.0) -> list[float]:
    hx, hy = n * np.sqrt(np.diag(cov))
    return [float(center[0] - hx), float(center[1] - hy), float(2 * hx), float(2 * hy)]


# ----------------------------------------------------------------------------- metrics
def score_truth(res: dict, tc: np.ndarray, tcov: np.ndarray, valid: np.ndarray) -> dict:
    if "error" in res:
        return {"error": res["error"]}
    x, y = np.asarray(res["x"], float), np.asarray(res["y"], float)
    d = np.stack([x - tc[:, 0], y - tc[:, 1]], 1)
    err = np.hypot(d[:, 0], d[:, 1])
    inv = np.linalg.inv(tcov[valid])
    m2 = np.einsum("ni,nij,nj->n", d[valid], inv, d[valid])
    e = err[valid]
    lost = np.asarray(res["lost"], bool)[valid]
    off = ~(m2 < 4.0)  # nan (no answer) counts as off
    out = {"median_err_px": float(np.nanmedian(np.where(lost, np.nan, e))) if (~lost).any()
           else float("nan"),
           "median_err_all_px": float(np.nanmedian(e)) if np.isfinite(e).any() else float("nan"),
           "lost_frac": float(lost.mean()), "off_frac": float(off.mean()), "ms": res["ms"]}
    first_off = np.flatnonzero(off)
    out["first_off_frame"] = int(np.flatnonzero(valid)[first_off[0]]) if first_off.size else -1
    return out


def iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    i = ix * iy
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - i
    return i / u if u > 0 else 0.0


def score_real(res: dict, labels: list[dict], n: int) -> dict:
    if "error" in res:
        return {"error": res["error"]}
    inside, ious, errs = [], [], []
    covs = res.get("cov")
    for i in range(n):
        hands = labels[i]["hands"]
        if not hands:
            continue
        b = hands[0]["bbox"]
        pc = hands[0]["palm_center"]
        x, y = res["x"][i], res["y"][i]
        ok = np.isfinite(x) and not res["lost"][i]
        inside.append(bool(ok and b[0] <= x <= b[2] and b[1] <= y <= b[3]))
        errs.append(np.hypot(x - pc[0], y - pc[1]) if ok else np.nan)
        if covs is not None:
            hx, hy = 2 * np.sqrt(np.diag(covs[i]))
            ious.append(iou((x - hx, y - hy, x + hx, y + hy), b))
    out = {"inside_frac": float(np.mean(inside)), "lost_frac": float(np.mean(res["lost"][:n])),
           "median_err_palm_px": float(np.nanmedian(errs)) if np.isfinite(errs).any() else None,
           "ms": res["ms"]}
    if ious:
        out["iou03_frac"] = float(np.mean(np.array(ious) >= 0.3))
        out["median_iou"] = float(np.median(ious))
    return out


# ----------------------------------------------------------------------------- datasets
def studio_recordings(cache: Path, quick: bool) -> list[Path]:
    from demograsp.synth.studio import render_recording
    specs = [("box", 3, "medium")] if quick else [("box", 3, "medium"), ("bottle", 4, "light"),
                                                   ("book", 5, "tan")]
    out = []
    for obj, seed, tone in specs:
        d = cache / f"studio_{obj}_{seed}_{tone}"
        if not (d / "recording.json").is_file():
            print(f"rendering {d.name} ...", file=sys.stderr)
            render_recording(d, object=obj, demos=1, seed=seed, skin_tone=tone, progress=False)
        out.append(d)
    return out


# the configuration `demograsp track VIDEO` ships (commands/track.py: refine="palm"); the palm
# refinement switches itself off where the start ring is skin-hued (the studio's tables)
SHIPPED = {"refine": "palm"}
# the previous default, for before/after in the same run: reported centre = kernel-bounded
# weight segment, every pixel sampled, refinement neither gated at start nor iteration-capped
BEFORE = {"center_estimate": "weights", "pixel_budget": None, "refine_max_ring_skin": 1.0,
          "refine_max_iter": 12, "refine_pixel_budget": None}


def bench_truth_set(name: str, frames: list[np.ndarray], tc: np.ndarray, tcov: np.ndarray,
                    valid: np.ndarray, frames_src: str, rows: list, mask0=None) -> None:
    c0, v0 = tc[0], tcov[0]
    box = box_of(c0, v0)
    runs = {
        "ours color": ours(frames, "color", c0, v0, mask0, **SHIPPED),
        "ours color+texture": ours(frames, "color+texture", c0, v0, mask0, **SHIPPED),
        "ours c+t before (centre=weights)": ours(frames, "color+texture", c0, v0, mask0,
                                                 **BEFORE),
        "CamShift": camshift(frames, box),
        "CSRT": foreign("csrt", ".venv-contrib", frames_src, box),
        "MediaPipe": foreign("mediapipe", ".venv-mp", frames_src, box),
    }
    for q in ("riu2", "msb"):   # the LBP 256 -> 8 fold (default orient)
        runs[f"ours color+texture lbp={q}"] = ours(frames, "color+texture", c0, v0, mask0,
                                                   lbp_quantiser=q, **SHIPPED)
    cam_ms = runs["CamShift"]["ms"]
    for tracker, res in runs.items():
        r = score_truth(res, tc, tcov, valid)
        r.update(dataset=name, tracker=tracker, frames=len(frames))
        if "ms" in r:
            r["x_camshift"] = r["ms"] / cam_ms
        rows.append(r)


def run_bench(args: argparse.Namespace) -> dict:
    from demograsp.io import read_csv
    from demograsp.tracking import find_hand
    from demograsp.tracking.procedural import TAN_SKIN_BGR, make_sequence

    cv2.setNumThreads(1)
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []

    # studio recordings over wood
    if not args.skip_studio:
        for rec in studio_recordings(cache, args.quick):
            T = read_csv(rec / "truth" / "frames.csv")
            frames = _read_frames(str(rec / "left.mp4"))
            n = len(frames)
            tc = np.stack([T["l_mx"], T["l_my"]], 1)[:n]
            tcov = np.stack([np.stack([T["l_cov_xx"], T["l_cov_xy"]], 1),
                             np.stack([T["l_cov_xy"], T["l_cov_yy"]], 1)], 1)[:n]
            valid = (T["visible_left"][:n] > 0) & np.isfinite(tc).all(1)
            valid[0] = False
            bench_truth_set(f"studio:{rec.name}", frames, tc, tcov, valid,
                            str(rec / "left.mp4"), rows)

    # procedural wood, hand in the wood's own colour bins
    seq = make_sequence(60 if args.quick else 150, seed=21, background="wood",
                        skin_bgr=TAN_SKIN_BGR)
    pdir = cache / ("wood_q" if args.quick else "wood")
    pdir.mkdir(exist_ok=True)
    for i, f in enumerate(seq.frames):
        p = pdir / f"{i:06d}.png"
        if not p.is_file():
            cv2.imwrite(str(p), f)
    valid = seq.visible.copy()
    valid[0] = False
    bench_truth_set("procedural-wood", seq.frames, seq.center, seq.cov, valid, str(pdir), rows,
                    mask0=seq.masks[0])

    # real video, skin initialisation
    vdir = SHARED / "real_hand_video" if (SHARED / "real_hand_video").is_dir() \
        else ROOT / "tests" / "data" / "real_hand_video"
    labels = json.loads((vdir / "labels.json").read_text())["frames"]
    frames = _read_frames(str(vdir / "video.mp4"))
    n = 200 if args.quick else len(frames)
    frames = frames[:n]
    det = find_hand(frames[:5][::-1])
    box = box_of(det.center, det.cov)
    real_src = str(vdir / "video.mp4")
    runs = {
        "ours color": ours(frames, "color", None, None, det.mask, **SHIPPED),
        "ours color+texture": ours(frames, "color+texture", None, None, det.mask, **SHIPPED),
        "ours c+t before (centre=weights)": ours(frames, "color+texture", None, None, det.mask,
                                                 refine="palm", **BEFORE),
        "ours color+texture no refine": ours(frames, "color+texture", None, None, det.mask),
        # the EM iteration cap under the palm refinement (shipped: 2; 5 until Dec 2026)
        "ours c+t refine, EM iter<=1": ours(frames, "color+texture", None, None, det.mask,
                                            **SHIPPED, refine_max_iter=1),
        "ours c+t refine, EM iter<=5": ours(frames, "color+texture", None, None, det.mask,
                                            **SHIPPED, refine_max_iter=5),
        "CamShift": camshift(frames, box),
        "CSRT": foreign("csrt", ".venv-contrib", real_src, box),
        "MediaPipe (labeller itself)": foreign("mediapipe", ".venv-mp", real_src, box),
    }
    if n < len(labels):
        for k in ("CSRT", "MediaPipe (labeller itself)"):
            if "x" in runs[k]:
                runs[k] = {kk: (vv[:n] if isinstance(vv, list) else vv) for kk, vv in runs[k].items()}
    cam_ms = runs["CamShift"]["ms"]
    for tracker, res in runs.items():
        r = score_real(res, labels, n)
        r.update(dataset="real-video", tracker=tracker, frames=n)
        if "ms" in r:
            r["x_camshift"] = r["ms"] / cam_ms
        rows.append(r)

    # STB stereo pair: skin initialisation against the projected joints
    stb = SHARED / "stb_stereo_hand"
    stb_rows = []
    if stb.is_dir():
        import scipy.io as sio
        P = sio.loadmat(str(stb / "B1Counting_BB.mat"))["handPara"][:, :, 0]  # (3, 21) mm
        cam = json.loads((stb / "camera_params.json").read_text())["BB2Stereo"]
        for view, shift in (("left", 0.0), ("right", cam["baseline"])):
            img = cv2.imread(str(stb / f"BB_{view}_0.png"))
            u = cam["fx"] * (P[0] - shift) / P[2] + cam["tx"]
            v = cam["fy"] * P[1] / P[2] + cam["ty"]
            jb = (u.min(), v.min(), u.max(), v.max())
            t0 = time.process_time()
            # a single still image: no motion to find the hand by, so the skin-blob rule
            # (find_hand returns None for one frame over a mostly skin-coloured scene)
            d = find_hand(img, motion_path=False)
            ms = 1000 * (time.process_time() - t0)
            if d is None:
                stb_rows.append({"view": view, "found": False})
                continue
            inside = bool(jb[0] <= d.center[0] <= jb[2] and jb[1] <= d.center[1] <= jb[3])
            hx, hy = 2 * np.sqrt(np.diag(d.cov))
            bb = (d.center[0] - hx, d.center[1] - hy, d.center[0] + hx, d.center[1] + hy)
            pc = d.palm_center if d.palm_center is not None else d.center
            stb_rows.append({"view": view, "found": True, "inside_joint_box": inside,
                             "iou_joint_box": iou(bb, jb),
                             "palm_err_px": float(np.hypot(d.center[0] - u[0], d.center[1] - v[0])),
                             "palm_centre_err_px": float(np.hypot(pc[0] - u[0], pc[1] - v[0])),
                             "ms": ms})
    return {"rows": rows, "stb": stb_rows, "quick": bool(args.quick)}


def print_table(result: dict) -> None:
    hdr = f"{'dataset':34s} {'tracker':32s} {'med err':>8s} {'lost':>6s} {'off':>6s} " \
          f"{'in box':>6s} {'IoU.3':>6s} {'ms/fr':>7s} {'xCamS':>6s}"
    print(hdr)
    print("-" * len(hdr))

    def f(v, fmt):
        return format(v, fmt) if isinstance(v, (int, float)) and v is not None and np.isfinite(v) \
            else "-"
    for r in result["rows"]:
        if "error" in r:
            print(f"{r['dataset']:34s} {r['tracker']:32s} ERROR: {r['error']}")
            continue
        med = r.get("median_err_px", r.get("median_err_palm_px"))
        print(f"{r['dataset']:34s} {r['tracker']:32s} {f(med, '8.2f')} "
              f"{f(r.get('lost_frac'), '6.1%')} {f(r.get('off_frac'), '6.1%')} "
              f"{f(r.get('inside_frac'), '6.1%')} {f(r.get('iou03_frac'), '6.1%')} "
              f"{f(r.get('ms'), '7.2f')} {f(r.get('x_camshift'), '6.2f')}")
    for s in result["stb"]:
        print(f"STB {s['view']}: skin init " + (", ".join(f"{k}={v:.3g}" if isinstance(v, float)
                                                        else f"{k}={v}" for k, v in s.items()
                                                        if k != "view")))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (1 studio recording, "
                    "60 procedural and 200 real frames)")
    ap.add_argument("--json", default=None, help="write the results as JSON here")
    ap.add_argument("--cache", default=str(ROOT / "bench-out" / "tracking"),
                    help="where rendered recordings and frames are kept between runs")
    ap.add_argument("--skip-studio", action="store_true")
    ap.add_argument("--worker", choices=("csrt", "mediapipe"), help=argparse.SUPPRESS)
    ap.add_argument("--frames", help=argparse.SUPPRESS)
    ap.add_argument("--box", help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return run_worker(args)
    result = run_bench(args)
    print_table(result)
    if args.json:
        from demograsp.io import write_json
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
