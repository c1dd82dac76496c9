"""Benchmark: eigen-hands posture classification, tracker weights vs raw pixels (issue 5, 2).

1. Real hand photos (Sign Language Digits, 10 hand shapes, ~205 each): the EM-like tracker
   is started on each photo's skin pixels and runs one update; its step-2 weight image and
   ellipse give the patch (weights), the same ellipse on the grey photo gives the pixel
   patch. Stratified 5-fold cross-validation, per classifier, eigen-hands on the patch
   ("patch") or on its HOG descriptor ("hog"), rotated to the ellipse's axis or not.
2. Studio recordings (4 grasp types; training and test recordings from different seeds, no
   test recording in training): models trained on the frames in the 0.6 s before each true
   "stop" of the training recordings (hand regions from the real tracker, weights re-seeded
   there, as the bundled model); tested as the pipeline runs: the speech recogniser's
   intervals, the frames in the 0.6 s before each recognised "stop", both views, decided by
   the mean class probability. Per-frame and per-demonstration accuracy and the confusion
   matrix, for weights, pixels and both (`weights+pixels`).

    python benchmarks/bench_posture.py [--quick] [--studio DIR] [--cache DIR] [--json OUT]

DIR holds `train_*` and `test_*` recording folders (rendered there when missing: 12 training
recordings of 3 demonstrations, 8 test recordings of 5). `--cache DIR2` keeps each
recording's hand track and speech intervals (`<name>.pkl`, written when missing) so that a
second run does not track again.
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
        for features in ("patch", "hog"):
            for clf, nc in (("knn", 20), ("knn", 40), ("lda", 40), ("logistic", 40)):
                acc = []
                for tr, te in StratifiedKFold(5, shuffle=True, random_state=0).split(Xi, y):
                    m = EigenHands(n_components=nc, input=inp, rotate=rotate, scale=scale,
                                   classifier=clf, features=features,
                                   n_neighbors=15 if nc == 40 else 5).fit(Xi[tr], y[tr])
                    acc.append(float(np.mean(m.predict(Xi[te]) == y[te])))
                rows.append({"input": inp, "features": features, "rotate": rotate,
                             "scale": scale, "classifier": clf, "components": nc,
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


def cached_track(path: Path, cache: Path | None):
    """(HandTrack, speech intervals) of a recording: the real tracker and the speech
    recogniser, as the pipeline runs them; kept in `cache/<name>.pkl` when given."""
    import pickle

    from demograsp.speech import segment_file
    from demograsp.tracking.stereo import track_recording

    f = None if cache is None else Path(cache) / f"{path.name}.pkl"
    if f is not None and f.is_file():
        with open(f, "rb") as fh:
            d = pickle.load(fh)
        return d["track"], d["intervals"]
    print(f"tracking {path.name} ...", file=sys.stderr, flush=True)
    track = track_recording(path, progress=False)
    intervals, _ = segment_file(path / "audio.wav")
    if f is not None:
        f.parent.mkdir(parents=True, exist_ok=True)
        with open(f, "wb") as fh:
            pickle.dump({"track": track, "intervals": intervals}, fh)
    return track, intervals


def studio_samples(paths: list[Path], cache: Path | None, which: str, rotate: bool,
                   offset: int = 0) -> dict:
    """Weight + grey patches ((n, 2, h, w), `track_patches` with a weights+pixels model) of
    the frames before each "stop": the true stops (`which="truth"`, training) or the
    recognised ones (`which="speech"`, testing; labelled by the nearest true stop)."""
    from demograsp.demonstrations import posture_frames, track_patches, view_images
    from demograsp.posture import EigenHands
    from demograsp.recording import Recording

    probe = EigenHands(input="weights+pixels", reseed=True, rotate=rotate)
    X, y, demo = [], [], []
    for r, path in enumerate(paths):
        rec = Recording.open(path)
        D = rec.truth().demos
        stops = np.asarray(D["stop_s"], float)
        track, intervals = cached_track(path, cache)
        n = len(track)
        if which == "truth":
            pairs = [(k, float(D["start_s"][k]), stops[k]) for k in range(len(stops))]
        else:
            pairs = [(int(np.argmin(np.abs(stops - iv.stop_s))), iv.start_s, iv.stop_s)
                     for iv in intervals]
        spans = []
        for k, a, b in pairs:
            f0 = int(np.clip(round(a * rec.fps), 0, n - 1))
            f1 = int(np.clip(round(b * rec.fps), 0, n - 1))
            spans.append((k, posture_frames(f1, f0, rec.fps)))
        if not spans:
            continue
        images = view_images(rec, np.concatenate([fr for _, fr in spans]))
        for j, (k, fr) in enumerate(spans):
            P, _ = track_patches(probe, track, fr, ("left", "right"), images)
            X.append(P)
            y += [str(D["grasp_type"][k])] * len(P)
            demo += [(offset + r) * 1000 + j] * len(P)
    return {"X": np.concatenate(X), "y": np.array(y), "demo": np.array(demo)}


def _confusion(model, X, y, demo) -> tuple[float, float, dict]:
    P = model.predict_proba(X)
    C = model.classes_
    frame = float(np.mean(C[P.argmax(1)] == y))
    conf: dict = {}
    hits = []
    for d in np.unique(demo):
        s = demo == d
        pred = str(C[int(np.argmax(P[s].mean(0)))])
        conf.setdefault(str(y[s][0]), {}).setdefault(pred, 0)
        conf[str(y[s][0])][pred] += 1
        hits.append(pred == y[s][0])
    return frame, float(np.mean(hits)), conf


def studio_bench(train: list[Path], test: list[Path], cache: Path | None = None,
                 quick: bool = False) -> list[dict]:
    """Rows per (input, features, rotate, classifier): per-frame and per-demonstration
    accuracy on the test recordings (speech intervals, module docstring)."""
    from demograsp.posture import EigenHands

    rows = []
    chans = {"weights": [0], "pixels": [1], "weights+pixels": [0, 1]}
    for rotate in (False,) if quick else (False, True):
        t = time.perf_counter()
        tr = studio_samples(train, cache, "truth", rotate)
        te = studio_samples(test, cache, "speech", rotate, offset=500)
        t_samples = time.perf_counter() - t
        for inp, ch in chans.items():
            Xtr, Xte = tr["X"][:, ch], te["X"][:, ch]
            if len(ch) == 1:
                Xtr, Xte = Xtr[:, 0], Xte[:, 0]
            for features in ("patch", "hog"):
                # (knn, 20, unwhitened): the best weights-only recipe by group CV on the
                # training recordings (whitened minor components hurt knn across seeds)
                for clf, nc, whiten in (("knn", 40, True), ("logistic", 40, True),
                                        ("knn", 20, False)):
                    m = EigenHands(n_components=nc, input=inp, classifier=clf, rotate=rotate,
                                   whiten=whiten,
                                   features=features, n_neighbors=15,
                                   reseed=inp != "pixels").fit(Xtr, tr["y"])
                    fa, da, conf = _confusion(m, Xte, te["y"], te["demo"])
                    rows.append({"input": inp, "features": features, "rotate": rotate,
                                 "classifier": clf, "components": nc, "whiten": whiten,
                                 "frame_accuracy": fa,
                                 "demo_accuracy": da,
                                 "demo_hits": int(round(da * len(np.unique(te["demo"])))),
                                 "confusion": conf, "train_frames": int(len(tr["y"])),
                                 "test_frames": int(len(te["y"])),
                                 "train_demos": int(len(np.unique(tr["demo"]))),
                                 "test_demos": int(len(np.unique(te["demo"]))),
                                 "seconds_samples": t_samples})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="40 photos per digit; 1 training seed, 2-demo test recordings")
    ap.add_argument("--studio", default=str(ROOT / "bench-out" / "studio_posture"))
    ap.add_argument("--no-studio", action="store_true", help="only the real photos")
    ap.add_argument("--cache", default=None,
                    help="folder keeping each studio recording's track + speech intervals")
    ap.add_argument("--train-glob", default=None,
                    help="use these existing recordings in DIR for training (comma-separated "
                         "globs, e.g. 'train_*')")
    ap.add_argument("--test-glob", default=None, help="... and these for testing")
    ap.add_argument("--no-digits", action="store_true", help="skip the real photos")
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args(argv)
    res = {"digits": [] if args.no_digits else digits_bench(40 if args.quick else None)}
    if res["digits"]:
        r0 = res["digits"][0]
        print(f"Sign Language Digits: {r0['n']} real photos, 10 shapes, 5-fold "
              f"(tracker {r0['tracker_ms_per_image']:.1f} ms per photo)")
        print(f"  {'input':8s} {'features':8s} {'rotate':6s} {'scale':>5s} {'classifier':10s} "
              f"{'k':>3s} {'accuracy':>9s}")
        for r in res["digits"]:
            print(f"  {r['input']:8s} {r['features']:8s} {str(r['rotate']):6s} "
                  f"{r['scale']:5.1f} {r['classifier']:10s} {r['components']:3d} "
                  f"{r['accuracy']:6.3f}±{r['std']:.3f}")
    if not args.no_studio:
        if args.train_glob or args.test_glob:
            folder = Path(args.studio)
            def pick(globs):
                return sorted({p for g in globs.split(",") for p in folder.glob(g.strip())})

            train = pick(args.train_glob or "train_*")
            test = pick(args.test_glob or "test_*")
        else:
            train, test = ensure_studio(Path(args.studio), args.quick)
        res["studio"] = studio_bench(train, test, Path(args.cache) if args.cache else None,
                                     args.quick)
        res["studio_recordings"] = {"train": [p.name for p in train],
                                    "test": [p.name for p in test]}
        s0 = res["studio"][0]
        print(f"studio: train {len(train)} recordings ({s0['train_demos']} demos, "
              f"{s0['train_frames']} frames), test {len(test)} other-seed recordings "
              f"({s0['test_demos']} demos by speech, {s0['test_frames']} frames)")
        print(f"  {'input':15s} {'features':8s} {'rotate':6s} {'classifier':10s} {'pca':7s} "
              f"{'per frame':>9s} {'per demo':>9s}")
        for r in res["studio"]:
            pca = f"{r['components']}{'w' if r.get('whiten', True) else ''}"
            print(f"  {r['input']:15s} {r['features']:8s} {str(r['rotate']):6s} "
                  f"{r['classifier']:10s} {pca:7s} {r['frame_accuracy']:9.3f} "
                  f"{r['demo_hits']:4d}/{r['test_demos']:<4d}")
        best = max(res["studio"], key=lambda r: (r["demo_accuracy"], r["frame_accuracy"]))
        print(f"  confusion (true -> predicted demos) of {best['input']} {best['features']} "
              f"rotate={best['rotate']} {best['classifier']}: {best['confusion']}")
        for r in res["studio"]:
            if (r["input"], r["features"], r["rotate"], r["classifier"], r["components"],
                    r["whiten"]) == ("weights", "hog", False, "knn", 20, False):
                print(f"  confusion of weights-only hog knn pca 20 (unwhitened): "
                      f"{r['confusion']}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
