"""Re-measure the studio hand's learned palm-offset correction on calibration recordings.

The segment centre -> palm centre offset of the studio hand (`synth.studio`: a hand-built part
in the segment cloud's principal frame, a curl term, then a linear correction from the cloud's
shape, `HAND_OFFSET_LINEAR_*`, and a constant left-frame remainder, `HAND_PALM_OFFSET_LEFT`)
must be re-measured when the tracker, the pairing or the studio's hand changes. This script
does the last two steps from scratch:

1. tracks each calibration recording with the studio's shipped hints less the kNN correction
   (skin initialisation, `bench_stereo.product_hints`) and records, per frame, the segment
   centre, the hand-built offset the tracker applied before the learned correction and the
   cloud's `cloud_descriptors` (every group);
2. fits the linear correction (`tracking.offset_model.fit_linear_offset`: ridge on the
   standardised descriptors, Huber-reweighted) of truth - centre - hand-built offset (robot
   frame), and with `--knn` the kNN correction of the same targets (`offset_model.KnnOffset`,
   every group: the studio's `demograsp/data/hand_offset_knn.npz` is this file);
3. tracks again with the new corrections, filters (`filter_centres`) and takes the median of
   truth - filtered output (left frame) where both views track: the constant remainder.

It prints both and writes them as JSON (`--out`), in the recording.json hints' format
(`palm_offset_linear`, `palm_offset_left`, `palm_offset_knn`). Nothing here is evaluated on
the recordings it is fitted on: put the values into `synth.studio` (and the kNN file into
demograsp/data) and run `bench_stereo.py --product-only` on other seeds for that. The shipped
linear correction is the default seeds' fit (`--clip 0.02`); the shipped kNN file is

    python benchmarks/calibrate_hand_offset.py --seeds 11-13,40-47,60-67 --clip 0.02 \
        --k 15 --knn hand_offset_knn.npz --out /tmp/hand_offset.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("MUJOCO_GL", "egl")

from bench_stereo import STUDIO_CALIB, product_hints, studio_recordings  # noqa: E402

from demograsp.tracking.offset_model import KnnOffset, fit_linear_offset  # noqa: E402

CACHE = Path(os.environ.get("DEMOGRASP_BENCH_CACHE", "/tmp/demograsp_bench_stereo"))


def parse_seeds(text: str) -> list[int]:
    """"11-13,40-43" -> [11, 12, 13, 40, 41, 42, 43]."""
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.strip().partition("-")
        try:
            lo, hi = int(a), int(b or a)
        except ValueError:
            raise SystemExit(f"--seeds: expected ranges like 11-13,40-43, got {text!r}") from None
        if lo > hi or lo < 0:
            raise SystemExit(f"--seeds: bad range {part!r}")
        out += range(lo, hi + 1)
    return out


def capture(path: Path, hints: dict, features: list[str] | None = None) -> dict:
    """Track one recording as shipped and record, per frame, what the linear correction sees:
    {"frame", "p" (segment centre), "handbuilt" (offset before the correction), "x"
    (descriptors)} in the left camera frame (m)."""
    import demograsp.recording as recording_mod
    from demograsp.tracking import stereo

    rows: dict[int, tuple] = {}
    now = {"i": -1}
    frames = recording_mod.Recording.frames
    palm_offset = stereo.StereoHandTracker._palm_offset

    def frames_counted(self, *a, **k):
        for item in frames(self, *a, **k):
            now["i"] = item[0]
            yield item

    def palm_offset_recorded(self, p, cov, tracking, points=None):
        R, off, extra = self.hand_built_offset(p, cov)
        if self.hand_offset_linear is not None and np.all(np.isfinite(off)):
            feats = features or self.hand_offset_linear[0]
            x = stereo.cloud_descriptors(p[None] if points is None or len(points) == 0 else points,
                                         p, cov, self.robot_T_left, feats, axes=R,
                                         curl_extent=self.hand_curl_extent)
            if np.all(np.isfinite(x)):
                rows[now["i"]] = (np.array(p, float), off + extra, x)   # the frame's last call
        return palm_offset(self, p, cov, tracking, points)

    with mock.patch.object(recording_mod.Recording, "frames", frames_counted), \
            mock.patch.object(stereo.StereoHandTracker, "_palm_offset", palm_offset_recorded):
        # hand_offset_knn=None: a recording rendered since the studio ships the kNN correction
        # names it in its own hints, which would otherwise fill in what `hints` leaves out
        kw = {"hand_offset_knn": None, **stereo.hint_tracker_kwargs(hints)}
        tr = stereo.track_recording(path, progress=False, keep_states=False, back_frames=0,
                                    palm_offset=np.asarray(hints["palm_offset_left"], float),
                                    **kw)
    tracked = ~tr.lost_left & ~tr.lost_right
    idx = np.array(sorted(i for i in rows if 0 <= i < len(tr) and tracked[i]), int)
    if len(idx) == 0:
        return {"frame": idx, "p": np.zeros((0, 3)), "handbuilt": np.zeros((0, 3)),
                "x": np.zeros((0, 0))}
    return {"frame": idx, "p": np.array([rows[i][0] for i in idx]),
            "handbuilt": np.array([rows[i][1] for i in idx]),
            "x": np.array([rows[i][2] for i in idx])}


def group_columns(groups: list[str], wanted: list[str]) -> list[int]:
    """The columns of the `wanted` descriptor groups in descriptors of `groups` (in order)."""
    from demograsp.tracking.stereo import CLOUD_DESCRIPTORS

    start, at = 0, {}
    for g in groups:
        at[g] = range(start, start + CLOUD_DESCRIPTORS[g])
        start += CLOUD_DESCRIPTORS[g]
    return [c for g in wanted for c in at[g]]


def remainder(paths: list, hints: dict) -> np.ndarray:
    """Median truth - filtered output (left frame, m) over the recordings, where both views
    track, tracked with `hints` (its palm_offset_left taken out again)."""
    from demograsp.recording import Recording
    from demograsp.tracking.stereo import filter_centres, hint_tracker_kwargs, track_recording

    res = []
    for path in paths:
        rec = Recording.open(path)
        f = rec.truth().frames
        truth_l = np.c_[f["xl"], f["yl"], f["zl"]]
        tr = track_recording(path, progress=False, keep_states=False, palm_offset=None,
                             **{"hand_offset_knn": None, **hint_tracker_kwargs(hints)})
        P, _c, _i = filter_centres(rec.camera, tr.left_measured, tr.right_measured,
                                   tr.scores_left, tr.scores_right, tr.lost_left, tr.lost_right,
                                   rec.fps, rec.robot_T_left, depth_scale=tr.depth_scale)
        T = np.asarray(rec.robot_T_left, float)
        P_l = (P - T[:3, 3]) @ T[:3, :3]
        both = ~tr.lost_left & ~tr.lost_right
        res.append((truth_l - P_l)[both])
    return np.nanmedian(np.concatenate(res), axis=0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="11-13,40-47",
                    help="calibration seeds (default 11-13,40-47, the shipped constants' "
                         "recordings: box 11, bottle 12 and book 13, then box, bottle and "
                         "book at each of 40-47; bench_stereo.STUDIO_CALIB_SEEDS)")
    ap.add_argument("--sizes", default="320,640", help="image widths (default 320,640)")
    ap.add_argument("--alpha", type=float, default=3.0, help="ridge alpha (standardised)")
    ap.add_argument("--features", help="descriptor groups, comma-separated (default: the "
                         "shipped model's; see tracking.offset_model.CLOUD_DESCRIPTORS)")
    ap.add_argument("--clip", type=float, default=None,
                    help="also store each descriptor's [q, 1-q] quantile range for this tail "
                         "fraction q (e.g. 0.005); the tracker clips descriptors into it")
    ap.add_argument("--save-frames", type=Path,
                    help="save the captured descriptors and targets here (.npz)")
    ap.add_argument("--knn", type=Path,
                    help="also fit the kNN correction (every descriptor group; "
                         "offset_model.KnnOffset) and write it here (.npz): the hints' "
                         "palm_offset_knn")
    ap.add_argument("--k", type=int, default=10, help="neighbours of the kNN correction")
    ap.add_argument("--out", type=Path, help="write the hints (JSON) here")
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    try:
        widths = [int(w) for w in args.sizes.split(",")]
    except ValueError:
        raise SystemExit(f"--sizes: expected widths like 320,640, got {args.sizes!r}") from None
    if args.alpha <= 0:
        raise SystemExit(f"--alpha must be > 0, not {args.alpha}")
    if args.k < 1:
        raise SystemExit(f"--k must be >= 1, not {args.k}")
    if args.clip is not None and not 0 <= args.clip < 0.5:
        raise SystemExit(f"--clip must be a tail fraction in [0, 0.5), not {args.clip}")
    from demograsp.tracking.stereo import CLOUD_DESCRIPTORS

    if args.features and not set(args.features.split(",")) <= set(CLOUD_DESCRIPTORS):
        raise SystemExit(f"--features: groups are {', '.join(CLOUD_DESCRIPTORS)}; got "
                         f"{args.features!r}")
    # the first calibration seeds hold one object each (bench_stereo.STUDIO_CALIB), the others
    # all three
    one = {seed: obj for obj, seed, _d in STUDIO_CALIB}
    specs = [(one[s], s, 2) for s in seeds if s in one] + [
        (o, s, 2) for s in seeds if s not in one for o in ("box", "bottle", "book")]
    from demograsp.recording import Recording

    recs = []
    for w in widths:
        recs += studio_recordings(CACHE, False, specs, sizes=((w, w * 3 // 4),))
    X, Y, t0 = [], [], time.perf_counter()
    feats = (args.features.split(",") if args.features
             else product_hints((640, 480))["palm_offset_linear"]["features"])
    groups = list(CLOUD_DESCRIPTORS)           # every group: the kNN's; the linear takes its own
    for name, path, size in recs:
        h = product_hints(size)
        h.pop("palm_offset_knn", None)     # frames as the linear correction alone tracks them
        cap = capture(path, h, groups)
        rec = Recording.open(path)
        f = rec.truth().frames
        truth_l = np.c_[f["xl"], f["yl"], f["zl"]][cap["frame"]]
        T = np.asarray(rec.robot_T_left, float)
        resid = truth_l - np.asarray(h["palm_offset_left"], float) - cap["p"] - cap["handbuilt"]
        X.append(cap["x"])
        Y.append(resid @ T[:3, :3].T)                  # robot frame
        print(f"{name:<18} {len(cap['frame']):4d} frames  ({time.perf_counter() - t0:.0f} s)",
              flush=True)
    X_all, Y_all = np.concatenate(X), np.concatenate(Y)
    if args.save_frames:
        tmp = args.save_frames.with_name(args.save_frames.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(fh, X=X_all, Y=Y_all, features=np.array(groups))
        tmp.replace(args.save_frames)
    model, stats = fit_linear_offset(X_all[:, group_columns(groups, feats)], Y_all, feats,
                                     args.alpha, clip=args.clip)
    knn = None
    if args.knn:
        knn = KnnOffset(args.k).fit(X_all, Y_all, groups)
        knn.save(args.knn)
        print(f"kNN correction: {len(knn.Y_)} frames, k {knn.k}, gate distance "
              f"{knn.max_distance_:.2f}; wrote {args.knn}")
    print(f"linear correction: {stats['frames']} frames, residual {stats['rms_before_cm']:.2f} "
          f"-> {stats['rms_after_cm']:.2f} cm RMS, {100 * stats['downweighted']:.0f} % "
          "downweighted")
    left = []
    for size in sorted({s for _n, _p, s in recs}):
        h = {**product_hints(size), "palm_offset_linear": model}
        h.pop("palm_offset_knn", None)
        if knn is not None:
            h["palm_offset_knn"] = knn
        left.append(remainder([p for _n, p, s in recs if s == size], h))
    rem = np.mean(left, axis=0)
    print("palm_offset_left (m):", np.round(rem, 4).tolist())
    out = {"palm_offset_linear": model, "palm_offset_left": np.round(rem, 4).tolist(),
           "calibration": {"recordings": [n for n, _p, _s in recs], "alpha": args.alpha,
                           **stats}}
    if args.knn:
        out["palm_offset_knn"] = str(args.knn.resolve())
    if args.out:
        tmp = args.out.with_suffix(args.out.suffix + ".tmp")
        tmp.write_text(json.dumps(out, indent=1))
        tmp.replace(args.out)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
