"""Benchmark: eigen-hands posture classification, tracker weights vs raw pixels (issue 5, 2).

1. Real hand photos (Sign Language Digits, 10 hand shapes, ~205 each): the EM-like tracker
   is started on each photo's skin pixels and runs one update; its step-2 weight image and
   ellipse give the patch (weights), the same ellipse on the grey photo gives the pixel
   patch. Stratified 5-fold cross-validation, per classifier.
2. Studio recordings (4 grasp types; training and test recordings from different seeds):
   per-frame and per-demonstration accuracy (the frames in the 0.6 s before each "stop",
   both views, decided by the mean class probability), weights vs pixels.

    python benchmarks/bench_posture.py [--quick] [--studio DIR] [--json OUT]

DIR holds `train_<grasp>_s<seed>` and `test_<grasp>_s<seed>` recording folders (rendered
there when missing: 12 training recordings of 3 demonstrations, 8 test recordings of 5).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED_DIGITS = Path("/work/shared/data/sign_language_digits/Dataset")
TEST_DIGITS = ROOT / "tests" / "data" / "sign_language_digits"
GRASPS = ("cylindrical", "spherical", "pinch", "lateral")
OBJECTS = ("bottle", "box", "book")


def digit_samples(per_class: int | None) -> tuple[dict, np.ndarray, float]:
    from demograsp.posture import EigenHands
    from demograsp.tracking.emshift import EMShiftTracker
    from demograsp.tracking.skin import skin_mask

    root = SHARED_DIGITS if SHARED_DIGITS.is_dir() else TEST_DIGITS
    imgs, ys, states = [], [], []
    t = time.perf_counter()
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        files = sorted(d.glob("*.JPG"))
        for f in files[:per_class] if per_class else files:
            im = cv2.imread(str(f))
            if im is None:
                continue
            im = cv2.resize(im, (100, 100), interpolation=cv2.INTER_AREA)
            tr = EMShiftTracker(reacquire=False)
            try:
                tr.start(im, mask=skin_mask(im))
            except ValueError:                      # no skin pixels: centre ellipse
                tr.start(im, center=np.array([50.0, 50.0]), cov=np.diag([400.0, 400.0]))
            states.append(tr.update(im))
            imgs.append(im)
            ys.append(d.name)
    dt = (time.perf_counter() - t) / max(len(imgs), 1)
    X = {}
    for rotate in (True, False):
        for scale in (1.5, 2.0):
            m = EigenHands(rotate=rotate, scale=scale)
            X[("weights", rotate, scale)] = np.array([
                m.patch(s.weights, s.center, s.cov, s.region[:2]) for s in states])
            X[("pixels", rotate, scale)] = np.array([m.patch(im, s.center, s.cov)
                                                     for s, im in zip(states, imgs)])
    return X, np.array(ys), dt


def digits_bench(per_class: int | None) -> list[dict]:
    from sklearn.model_selection import StratifiedKFold

    from demograsp.posture import EigenHands

    X, y, dt = digit_samples(per_class)
    rows = []
    for (inp, rotate, scale), Xi in X.items():
        for clf, nc in (("knn", 20), ("lda", 40), ("logistic", 40)):
            acc = []
            for tr, te in StratifiedKFold(5, shuffle=True, random_state=0).split(Xi, y):
                m = EigenHands(n_components=nc, input=inp, rotate=rotate, scale=scale,
                               classifier=clf).fit(Xi[tr], y[tr])
                acc.append(float(np.mean(m.predict(Xi[te]) == y[te])))
            rows.append({"input": inp, "rotate": rotate, "scale": scale, "classifier": clf,
                         "components": nc,
                         "accuracy": float(np.mean(acc)), "std": float(np.std(acc)),
                         "n": int(len(y)), "tracker_ms_per_image": 1000 * dt})
    return rows


def ensure_studio(folder: Path, quick: bool) -> tuple[list[Path], list[Path]]:
    """train_<grasp>_s<seed> (3 demos) and test_<grasp>_s<seed> (5 demos) recordings."""
    from demograsp.synth.studio import render_recording

    folder.mkdir(parents=True, exist_ok=True)
    jobs = []
    for k, g in enumerate(GRASPS):
        # training: each grasp type on each of the three objects (seeds 101-103);
        # test: other seeds (201-202), five demonstrations each
        for j, seed in enumerate((101,) if quick else (101, 102, 103)):
            jobs.append((f"train_{g}_s{seed}", dict(object=OBJECTS[(k + j) % 3], demos=3,
                                                    seed=seed + 10 * k, grasp_type=g)))
        for j, seed in enumerate((201,) if quick else (201, 202)):
            jobs.append((f"test_{g}_s{seed}", dict(object=OBJECTS[(k + 2 - j) % 3],
                                                   demos=2 if quick else 5,
                                                   seed=seed + 10 * k, grasp_type=g)))
    for name, kw in jobs:
        if not (folder / name / "recording.json").is_file():
            print(f"rendering {name} ...", file=sys.stderr, flush=True)
            render_recording(folder / name, progress=False, **kw)
    train = sorted(folder / n for n, _ in jobs if n.startswith("train_"))
    test = sorted(folder / n for n, _ in jobs if n.startswith("test_"))
    return train, test


def studio_bench(train: list[Path], test: list[Path], track: bool = True,
                 augment: int = 0, train_regions: str = "track") -> list[dict]:
    """Models trained on the tracked hand regions of the training recordings (the real
    tracker, as the bundled model is; `train_regions="truth"`: the tracker's weights re-seeded
    on the true ellipse, `augment` jittered copies). Tested on the true regions (the posture
    stage alone) and, with `track`, on the tracked regions (the pipeline: weights re-seeded on
    the tracked ellipse, pixels under it)."""
    from demograsp.posture import EigenHands
    from demograsp.posture.training import PostureSamples, per_demo_accuracy, recording_samples
    from demograsp.tracking.stereo import track_recording

    def samples(paths, offset, ellipse, aug=0):
        parts = []
        for k, p in enumerate(paths):
            tr = track_recording(p, progress=False) if ellipse == "track" else None
            parts.append(recording_samples(p, ("weights", "pixels"), track=tr,
                                           index=offset + k, ellipse=ellipse, augment=aug,
                                           reseed=True))
        return PostureSamples.concat(parts)

    rows = []
    t = time.perf_counter()
    tr = samples(train, 0, train_regions, augment)
    for ellipse in ("truth", "track") if track else ("truth",):
        te = samples(test, 100, ellipse)
        t_samples = time.perf_counter() - t
        for inp in ("weights", "pixels"):
            for clf, nc in (("logistic", 10), ("logistic", 20), ("lda", 20), ("knn", 10)):
                m = EigenHands(n_components=nc, input=inp, classifier=clf,
                               reseed=inp == "weights").fit(tr.X[inp], tr.y)
                fa, da = per_demo_accuracy(m, te.X[inp], te.y, te.demo)
                rows.append({"test_regions": ellipse, "input": inp, "classifier": clf,
                             "components": nc, "frame_accuracy": fa, "demo_accuracy": da,
                             "train_frames": int(len(tr)), "test_frames": int(len(te)),
                             "train_demos": int(len(set(tr.demo))),
                             "test_demos": int(len(set(te.demo))), "augment": augment,
                             "seconds": t_samples})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="40 photos per digit; 1 training seed, 2-demo test recordings")
    ap.add_argument("--studio", default=str(ROOT / "bench-out" / "studio_posture"))
    ap.add_argument("--no-studio", action="store_true", help="only the real photos")
    ap.add_argument("--no-track", action="store_true",
                    help="studio: only the true hand regions (no tracking of the test set)")
    ap.add_argument("--train-glob", default=None,
                    help="use these existing recordings in DIR for training (e.g. 'train_*')")
    ap.add_argument("--test-glob", default=None, help="... and these for testing")
    ap.add_argument("--augment", type=int, default=0,
                    help="jittered copies of each training patch (--train-regions truth)")
    ap.add_argument("--train-regions", choices=("track", "truth"), default="track",
                    help="training hand regions: the real tracker's (default, as the bundled "
                         "model) or the studio's true ellipse")
    ap.add_argument("--no-digits", action="store_true", help="skip the real photos")
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args(argv)
    res = {"digits": [] if args.no_digits else digits_bench(40 if args.quick else None)}
    if res["digits"]:
        r0 = res["digits"][0]
        print(f"Sign Language Digits: {r0['n']} real photos, 10 shapes, 5-fold "
              f"(tracker {r0['tracker_ms_per_image']:.1f} ms per photo)")
        print(f"  {'input':8s} {'rotate':6s} {'scale':>5s} {'classifier':10s} {'k':>3s} "
              f"{'accuracy':>9s}")
        for r in res["digits"]:
            print(f"  {r['input']:8s} {str(r['rotate']):6s} {r['scale']:5.1f} "
                  f"{r['classifier']:10s} {r['components']:3d} "
                  f"{r['accuracy']:6.3f}±{r['std']:.3f}")
    if not args.no_studio:
        if args.train_glob or args.test_glob:
            folder = Path(args.studio)
            train = sorted(folder.glob(args.train_glob or "train_*"))
            test = sorted(folder.glob(args.test_glob or "test_*"))
        else:
            train, test = ensure_studio(Path(args.studio), args.quick)
        res["studio"] = studio_bench(train, test, track=not args.no_track,
                                     augment=args.augment, train_regions=args.train_regions)
        res["studio_recordings"] = {"train": [p.name for p in train],
                                    "test": [p.name for p in test]}
        s0 = res["studio"][0]
        print(f"studio: train {len(train)} recordings ({s0['train_demos']} demos, "
              f"{s0['train_frames']} frames), test {len(test)} recordings "
              f"({s0['test_demos']} demos, {s0['test_frames']} frames), other seeds")
        print(f"  (trained on the {args.train_regions} hand regions, {args.augment} jittered "
              "copies; tested on "
              "true regions = posture stage alone, on tracked regions = with the tracker)")
        print(f"  {'test on':8s} {'input':8s} {'classifier':10s} {'k':>3s} {'per frame':>9s} "
              f"{'per demo':>9s}")
        for r in res["studio"]:
            print(f"  {r['test_regions']:8s} {r['input']:8s} {r['classifier']:10s} "
                  f"{r['components']:3d} {r['frame_accuracy']:9.3f} {r['demo_accuracy']:9.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
