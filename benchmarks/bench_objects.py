"""Benchmark: SIFT object recognition and 3D location (issue 5, item 3).

1. Real photographs (OpenCV samples): train on box.png, find it in box_in_scene.png; and
   the false-positive check on images without the box (the stereo chessboards, mirrored box).
2. Studio recordings: train on `demograsp synth-objects` views, find and locate the three
   objects in the recording's frames: recognition precision / recall (a detection is right
   when its name is on the table and its 3D position is within 5 cm of the truth), 3D
   position error (base centre, robot frame), and whether every demonstration is given its
   object (nearest located object to the true hand position at "stop").

    python benchmarks/bench_objects.py [--quick] [--studio DIR] [--json OUT]

Studio recordings are read from DIR (every sub-folder with truth/); missing ones are rendered
there first (`--render N` recordings, seeds 500...).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"


def real_pair() -> dict:
    from demograsp.objects import ObjectDatabase, find_objects

    with tempfile.TemporaryDirectory() as d:
        db = ObjectDatabase(d)
        db.add("box", [DATA / "opencv_objects" / "box.png"])
        scene = cv2.imread(str(DATA / "opencv_objects" / "box_in_scene.png"))
        t = time.perf_counter()
        dets = find_objects(scene, db, upscale=1.0)
        dt = time.perf_counter() - t
        t = time.perf_counter()
        dets2 = find_objects(scene, db)
        dt2 = time.perf_counter() - t
        negatives = [cv2.imread(str(p)) for p in sorted((DATA / "opencv_stereo_calib")
                                                        .glob("left0*.jpg"))]
        negatives.append(cv2.flip(cv2.imread(str(DATA / "opencv_objects" / "box.png")), 1))
        fp = sum(len(find_objects(im, db)) for im in negatives)
    d0 = dets[0] if dets else None
    return {"found": bool(dets), "inliers": d0.inliers if d0 else 0,
            "matches": d0.matches if d0 else 0, "ms": 1000 * dt,
            "found_upscaled": bool(dets2), "inliers_upscaled": dets2[0].inliers if dets2 else 0,
            "ms_upscaled": 1000 * dt2, "negatives": len(negatives), "false_positives": fp}


def ensure_studio(folder: Path, n: int, demos: int) -> list[Path]:
    from demograsp.synth.studio import render_recording

    folder.mkdir(parents=True, exist_ok=True)
    recs = sorted(p for p in folder.iterdir() if (p / "truth" / "frames.csv").is_file()
                  and (p / "recording.json").is_file())
    objs = ("bottle", "box", "book")
    k = 0
    while len(recs) < n:
        out = folder / f"objects_s{500 + k}"
        if not out.exists():
            render_recording(out, object=objs[k % 3], demos=demos, seed=500 + k,
                             progress=False)
        recs = sorted(p for p in folder.iterdir() if (p / "truth" / "frames.csv").is_file())
        k += 1
    return recs[:n] if n else recs


# training views like the head camera's (see objects.py / pipeline.build_studio_objects_db)
VIEW_RECIPE = dict(cylinder_views=24, elevation_deg=(35.0, 55.0), distance_scale=(1.6, 1.9),
                   resample=2.0)


def studio(recs: list[Path], frames_per_rec: int, views_dir: Path, n_views: int) -> dict:
    from demograsp.objects import (ObjectDatabase, locate_in_recording, locate_objects,
                                   nearest_object)
    from demograsp.recording import Recording
    from demograsp.synth.objects_views import write_object_views

    if not any(views_dir.glob("*/*.png")):
        write_object_views(views_dir, n_views=n_views, **VIEW_RECIPE)
    db = ObjectDatabase(Path(tempfile.mkdtemp()) / "db")
    for d in sorted(p for p in views_dir.iterdir() if p.is_dir()):
        db.add(d.name, sorted(d.glob("*.png")))
    tp = fp = fn = 0
    errs: dict[str, list[float]] = {}
    times = []
    assigned = total = 0
    per_rec: dict[str, dict[str, float | None]] = {}
    for r in recs:
        rec = Recording.open(r)
        tr = rec.truth()
        names = list(tr.objects["object"])
        truth_xyz = {n: np.array([tr.objects[k][i] for k in "xyz"]) for i, n in enumerate(names)}
        idx = np.unique(np.linspace(0, rec.n_frames - 1, frames_per_rec).round().astype(int))
        L, R = rec.read_frames(list(idx))
        first = locate_in_recording(rec, db)           # the pipeline's way: rest frames
        per_rec[r.name] = {n: None for n in names}
        for l in first:
            if l.name in truth_xyz:
                per_rec[r.name][l.name] = float(np.hypot(*(l.position - truth_xyz[l.name])[:2]))
        for j, (a, b) in enumerate(zip(L, R)):
            t = time.perf_counter()
            locs = locate_objects(a, b, rec.camera, rec.robot_T_left, db)
            times.append(time.perf_counter() - t)
            seen = set()
            for l in locs:
                if l.name in truth_xyz:
                    e = float(np.linalg.norm(l.position - truth_xyz[l.name]))
                    if e < 0.05:
                        tp += 1
                        seen.add(l.name)
                        errs.setdefault(l.name, []).append(e)
                        continue
                fp += 1
            fn += len(set(names) - seen)
        # demonstration -> object: the objects located in the first frame, the true hand
        # position at "stop"
        F = tr.frames
        hand = np.c_[F["x"], F["y"], F["z"]]
        for k in range(len(tr.demos["stop_s"])):
            f = int(np.clip(round(float(tr.demos["stop_s"][k]) * rec.fps), 0, rec.n_frames - 1))
            near, _ = nearest_object(first or [], hand[f])
            assigned += int(near is not None and near.name == str(tr.demos["object"][k]))
            total += 1
    all_e = np.concatenate([np.array(v) for v in errs.values()]) if errs else np.zeros(0)
    return {"recordings": len(recs), "frames": len(times), "tp": tp, "fp": fp, "fn": fn,
            "precision": tp / max(tp + fp, 1), "recall": tp / max(tp + fn, 1),
            "err_median_m": float(np.median(all_e)) if all_e.size else float("nan"),
            "err_p90_m": float(np.percentile(all_e, 90)) if all_e.size else float("nan"),
            "err_max_m": float(all_e.max()) if all_e.size else float("nan"),
            "err_by_object_m": {k: float(np.median(v)) for k, v in errs.items()},
            "demos_assigned": assigned, "demos": total, "rest_xy_err_m": per_rec,
            "ms_per_frame": 1000 * float(np.median(times)) if times else float("nan")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 recordings, 2 frames each")
    ap.add_argument("--studio", default=str(ROOT / "bench-out" / "studio_objects"),
                    help="folder of studio recordings (rendered there when missing)")
    ap.add_argument("--render", type=int, default=None,
                    help="how many recordings to use (rendered when missing)")
    ap.add_argument("--frames", type=int, default=None, help="frames looked at per recording")
    ap.add_argument("--views", type=int, default=8, help="training views per box object "
                    "(cylinders: 24)")
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args(argv)
    n = args.render if args.render is not None else (3 if args.quick else 0)
    frames = args.frames or (2 if args.quick else 5)
    res = {"real": real_pair()}
    r = res["real"]
    print("real photographs (OpenCV box -> box_in_scene)")
    print(f"  found {r['found']}  inliers {r['inliers']}/{r['matches']} matches  "
          f"{r['ms']:.1f} ms;  upscaled x2: {r['inliers_upscaled']} inliers {r['ms_upscaled']:.1f} ms")
    print(f"  false positives on {r['negatives']} images without the box: {r['false_positives']}")
    recs = ensure_studio(Path(args.studio), n if n else 0, 2)
    if not recs:
        recs = ensure_studio(Path(args.studio), 3, 2)
    views = Path(args.studio) / "_object_views_v2"
    res["studio"] = studio(recs, frames, views, args.views)
    s = res["studio"]
    print(f"studio: {s['recordings']} recordings, {s['frames']} frames, "
          f"{args.views} training views per object")
    print(f"  {'precision':>9s} {'recall':>7s} {'err med':>8s} {'err p90':>8s} {'err max':>8s}"
          f" {'demos ok':>9s} {'ms/frame':>9s}")
    print(f"  {s['precision']:9.3f} {s['recall']:7.3f} {100 * s['err_median_m']:6.2f}cm "
          f"{100 * s['err_p90_m']:6.2f}cm {100 * s['err_max_m']:6.2f}cm "
          f"{s['demos_assigned']:4d}/{s['demos']:<4d} {s['ms_per_frame']:9.0f}")
    print("  median error by object: " + ", ".join(f"{k} {100 * v:.2f} cm" for k, v in
                                                   sorted(s["err_by_object_m"].items())))
    print("  located from the rest frames (locate_in_recording), x-y error:")
    for name, row in s["rest_xy_err_m"].items():
        print(f"    {name:24s} " + "  ".join(
            f"{k} {'missed' if v is None else f'{100 * v:.1f} cm'}" for k, v in sorted(row.items())))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
