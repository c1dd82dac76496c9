"""The whole job: recordings -> hand tracks -> demonstrations -> skills -> execution -> report.

Each stage is callable alone (the functions below) and, inside `run_pipeline`, runs under a
`StageRunner`: results are written as they are made, and a re-run keeps what an interrupted run
finished. Accuracy against the studio's ground truth is measured whenever a recording has it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from demograsp.errors import DemograspError
from demograsp.io import read_json, write_json
from demograsp.recording import Recording
from demograsp.stages import StageRunner


@dataclass
class PipelineResult:
    out: Path
    skills: dict[str, Path] = field(default_factory=dict)
    executions: dict[str, list[dict]] = field(default_factory=dict)
    evaluation: dict[str, dict] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    report: Path | None = None


# --------------------------------------------------------------------------- stages
def _open(recording: "str | Path | Recording") -> Recording:
    return recording if isinstance(recording, Recording) else Recording.open(recording)


def build_studio_objects_db(folder: str | Path, views: int = 8, seed: int = 0) -> Path:
    """An object database of the studio's objects, trained on rendered views of them that
    look like the robot head's view: 35-55 degrees down, small in the frame, detail resampled
    to the scene's scale, and three times as many azimuths round the cylinder (its label
    shows only a strip from any one side)."""
    from demograsp.objects import ObjectDatabase
    from demograsp.synth.objects_views import write_object_views

    folder = Path(folder)
    views_dir = folder.parent / f"{folder.name}-views"
    write_object_views(views_dir, n_views=views, seed=seed, cylinder_views=3 * views,
                       elevation_deg=(35.0, 55.0), distance_scale=(1.6, 1.9), resample=2.0)
    db = ObjectDatabase(folder)
    for d in sorted(p for p in views_dir.iterdir() if p.is_dir()):
        db.add(d.name, sorted(d.glob("*.png")), replace=True)
    return folder


def analyse_recording(recording: str | Path, out_dir: str | Path, objects_db,
                      posture_model=None, progress: bool = True) -> list[str]:
    """Track the hand in 3D, cut the demonstrations, classify the posture, assign the objects.

    Writes `out_dir/track.csv`, `out_dir/demos.json` (+ demo_XX.csv) and `out_dir/postures.npz`
    (the tracker's weight image and the left image around the hand at each "stop", for the
    report). Returns the warnings."""
    from demograsp.demonstrations import extract_demonstrations, write_demonstrations
    from demograsp.tracking.offline import track_recording

    rec = _open(recording)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    track = track_recording(rec.path, progress=progress)
    demos = extract_demonstrations(rec, objects_db, posture_model, track=track,
                                   progress=progress)
    _save_posture_examples(rec, track, demos, out_dir / "postures.npz")
    track.write_csv(out_dir / "track.csv")
    write_demonstrations(out_dir / "demos.json", demos, demos.warnings, source=rec.path)
    return list(demos.warnings)


def _save_posture_examples(rec: Recording, track, demos, path: Path) -> None:
    """Per demonstration: the weight image and the image crop at the stop frame (left view)."""
    from demograsp.io import atomic_path

    frames = [int(d.stop_frame) for d in demos]
    crops, weights, names = [], [], []
    if frames:
        lefts, _ = rec.read_frames(sorted(set(frames)))
        by_frame = dict(zip(sorted(set(frames)), lefts))
        for d in demos:
            f = int(d.stop_frame)
            st = None
            for g in range(f, max(-1, f - 15), -1):   # the last tracked state at or before stop
                s = track.states_left[g] if g < len(track.states_left) else None
                if s is not None and not s.lost:
                    st = s
                    break
            if st is None:
                continue
            x0, y0, x1, y1 = st.region
            weights.append(_fit(np.asarray(st.weights, np.float32), 64))
            crops.append(_fit(by_frame[f][y0:y1, x0:x1], 64))
            names.append(f"{d.index}:{d.grasp_type}")
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, weights=np.array(weights, np.float32).reshape(-1, 64, 64),
                            crops=np.array(crops, np.uint8).reshape(-1, 64, 64, 3),
                            names=np.array(names))


def _fit(img: np.ndarray, size: int) -> np.ndarray:
    import cv2

    if img.size == 0:
        return np.zeros((size, size) + img.shape[2:], img.dtype)
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)


def learn_skills(demo_files: Sequence[str | Path], library: str | Path,
                 min_demos: int = 2) -> tuple[dict[str, Path], list[str]]:
    """One skill per object from the demonstrations of all given demos.json files."""
    from demograsp.demonstrations import read_demonstrations
    from demograsp.learning.skill import SkillLibrary, learn_skill

    by_object: dict[str, list] = {}
    warnings: list[str] = []
    for f in demo_files:
        for d in read_demonstrations(f):
            if d.object is None:
                warnings.append(f"{f}: demonstration {d.index} has no object; not learned from")
                continue
            by_object.setdefault(d.object, []).append(d)
    lib = SkillLibrary(library)
    written: dict[str, Path] = {}
    for obj, ds in sorted(by_object.items()):
        if len(ds) < min_demos:
            warnings.append(f"object {obj}: only {len(ds)} demonstration(s); need {min_demos}")
            continue
        grasps = [d.grasp_type for d in ds if d.grasp_type]
        grasp = max(set(grasps), key=grasps.count) if grasps else None
        barrett = next((d.barrett for d in ds if d.grasp_type == grasp and d.barrett), None)
        poses = np.array([[d.object_pose[k] for k in ("x", "y", "z", "yaw")] for d in ds
                          if d.object_pose])
        pose = None
        if len(poses):
            med = np.median(poses, axis=0)
            pose = dict(zip(("x", "y", "z", "yaw"), map(float, med)))
        skill = learn_skill([np.asarray(d.trajectory, float) for d in ds], obj,
                            grasp_type=grasp, object_pose=pose, barrett=barrett)
        written[obj] = lib.put(skill)
    return written, warnings


def execute_skills(skills: dict[str, Path], out_dir: str | Path, poses: dict | None = None,
                   trials: int = 1, seed: int = 0) -> dict[str, list[dict]]:
    """Execute each skill on the simulated robot; writes `out_dir/<object>.json` and a PNG of
    the grasp moment of the first trial."""
    from demograsp.robot.execute import execute

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[dict]] = {}
    for obj, path in sorted(skills.items()):
        res = []
        for k in range(trials):
            pose = None if poses is None else poses.get(obj)
            r = execute(path, pose, seed=seed + k,
                        frame_png=out_dir / f"{obj}.png" if k == 0 else None)
            res.append(r.to_dict())
        write_json(out_dir / f"{obj}.json", {"object": obj, "trials": res,
                                              "success_rate": float(np.mean(
                                                  [r["success"] for r in res]))})
        results[obj] = res
    return results


def evaluate_recording(recording: str | Path, analysis_dir: str | Path) -> dict:
    """Accuracy of the analysis against the studio's ground truth (empty without truth)."""
    from demograsp.demonstrations import read_demonstrations
    from demograsp.io import read_csv

    rec = _open(recording)
    if not rec.has_truth:
        return {}
    truth = rec.truth()
    analysis_dir = Path(analysis_dir)
    track = read_csv(analysis_dir / "track.csv", ("frame", "x", "y", "z"))
    tf = truth.frames
    n = min(len(track["frame"]), len(tf["frame"]))
    both = (np.asarray(tf["visible_left"][:n]) > 0) & (np.asarray(tf["visible_right"][:n]) > 0)
    est = np.stack([track[k][:n] for k in ("x", "y", "z")], axis=1)
    gt = np.stack([tf[k][:n] for k in ("x", "y", "z")], axis=1)
    ok = both & np.all(np.isfinite(est), axis=1)
    err = np.linalg.norm(est[ok] - gt[ok], axis=1)
    demos = read_demonstrations(analysis_dir / "demos.json")
    td = truth.demos
    matched, start_err, stop_err, obj_ok, grasp_ok = 0, [], [], 0, 0
    for d in demos:
        j = int(np.argmin(np.abs(np.asarray(td["start_s"], float) - d.start_s)))
        ds, dp = abs(td["start_s"][j] - d.start_s), abs(td["stop_s"][j] - d.stop_s)
        if ds <= 0.5 and dp <= 0.5:
            matched += 1
            start_err.append(ds)
            stop_err.append(dp)
            obj_ok += int(d.object == td["object"][j])
            grasp_ok += int(d.grasp_type == td["grasp_type"][j])
    return {"recording": str(rec.path), "frames": int(n), "tracked_frames": int(ok.sum()),
            "track_rmse_m": float(np.sqrt(np.mean(err ** 2))) if len(err) else float("nan"),
            "track_max_m": float(err.max()) if len(err) else float("nan"),
            "demos_truth": int(len(td["start_s"])), "demos_found": len(demos),
            "demos_matched": matched,
            "interval_err_max_s": float(max(start_err + stop_err)) if start_err else float("nan"),
            "objects_right": obj_ok, "grasps_right": grasp_ok}


# --------------------------------------------------------------------------- the job
def run_pipeline(recordings: Sequence[str | Path], out: str | Path, *, objects_db=None,
                 posture_model=None, library: str | Path | None = None,
                 execute: bool = True, trials: int = 1, resume: bool = True,
                 progress: bool = True, report: bool = True,
                 log: Callable[[str], None] | None = print,
                 title: str = "demograsp report") -> PipelineResult:
    """Run every stage over `recordings`, writing under `out` (see module docstring)."""
    out = Path(out)
    if not recordings:
        raise DemograspError("no recording given")
    recordings = [Path(r) for r in recordings]
    # open each once, and fail early, before anything is written, on a bad recording
    opened = [Recording.open(r) for r in recordings]
    runner = StageRunner(out, resume=resume, log=log)
    result = PipelineResult(out)
    if objects_db is None:
        db_dir = out / "objects"
        runner.run("objects", [db_dir], lambda: build_studio_objects_db(db_dir),
                   key=runner.key_of("studio-objects-v2"))
        objects_db = db_dir
    demo_files = []
    names = _unique_names(recordings)
    for rec_path, rec, name in zip(recordings, opened, names):
        adir = out / "recordings" / name
        warn_file = adir / "warnings.json"

        def analyse(rec=rec, adir=adir, warn_file=warn_file):
            w = analyse_recording(rec, adir, objects_db, posture_model, progress)
            write_json(warn_file, w)
        runner.run(f"analyse {name}", [adir / "demos.json", adir / "track.csv", warn_file],
                   analyse, key=runner.key_of(str(rec_path.resolve()), str(objects_db),
                                              str(posture_model)))
        result.warnings += read_json(warn_file)
        demo_files.append(adir / "demos.json")
        if rec.has_truth:
            result.evaluation[name] = evaluate_recording(rec, adir)
    library = Path(library) if library is not None else out / "skills"
    skills_index = out / "skills.json"

    def learn():
        written, w = learn_skills(demo_files, library)
        write_json(skills_index, {"skills": {k: str(v) for k, v in written.items()},
                                  "warnings": w})
    runner.run("learn", [skills_index], learn,
               key=runner.key_of([str(f) for f in demo_files],
                                 [f.stat().st_mtime for f in demo_files]))
    idx = read_json(skills_index)
    result.skills = {k: Path(v) for k, v in idx["skills"].items()}
    result.warnings += idx.get("warnings", [])
    if execute and result.skills:
        poses = _truth_poses(opened)
        ex_dir = out / "executions"
        for obj, path in result.skills.items():
            runner.run(f"execute {obj}", [ex_dir / f"{obj}.json"],
                       lambda obj=obj, path=path: execute_skills(
                           {obj: path}, ex_dir, poses, trials=trials),
                       key=runner.key_of(str(path), Path(path).stat().st_mtime, trials))
            result.executions[obj] = read_json(ex_dir / f"{obj}.json")["trials"]
    result.timings = runner.timings()
    write_json(out / "evaluation.json", {"evaluation": result.evaluation,
                                         "executions": result.executions,
                                         "timings": result.timings,
                                         "warnings": result.warnings})
    if report:
        from demograsp.report_pipeline import write_pipeline_report

        t0 = time.perf_counter()
        result.report = write_pipeline_report(result, recordings, title=title)
        result.timings["report"] = time.perf_counter() - t0
    return result


def _unique_names(paths: Sequence[Path]) -> list[str]:
    names, seen = [], {}
    for p in paths:
        n = p.resolve().name or "recording"
        seen[n] = seen.get(n, 0) + 1
        names.append(n if seen[n] == 1 else f"{n}-{seen[n]}")
    return names


def _truth_poses(recordings: Sequence[Recording]) -> dict | None:
    """Where each object stands now: the studio's truth when the recordings carry it (the
    robot's own perception of the object would go here on a real system)."""
    poses = {}
    for rec in recordings:
        if rec.has_truth:
            t = rec.truth()
            for name in t.objects["object"]:
                poses[str(name)] = t.object_pose(str(name))
    return poses or None

