"""`demograsp demo` (the paper's experiment on bundled data) and `demograsp run` (the same
pipeline on a user's own recordings)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

DEMO_OBJECTS = ("bottle", "box", "book")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole job on bundled data -> DIR/report.html",
                       description="Reproduce the paper's experiment on bundled studio data: "
                       "three objects (bottle, box, book), ten demonstrations each; learn one "
                       "skill per object, execute each on the simulated robot, write "
                       "DIR/report.html and DIR/skills/.")
    p.add_argument("--out", type=Path, default=Path("demo-out"))
    p.add_argument("--demos", type=int, default=10, help="demonstrations per object")
    p.add_argument("--render", action="store_true",
                   help="render fresh studio recordings instead of using the bundled ones")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--size", default="320x240", help="image size when rendering")
    p.add_argument("--no-resume", action="store_true", help="redo every stage")
    p.set_defaults(func=run_demo)

    r = sub.add_parser("run", help="the whole pipeline on your own recordings",
                       description="Track, segment, recognise, learn and (optionally) execute: "
                       "one skill per object found in the recordings.")
    r.add_argument("recordings", nargs="+", type=Path, help="recording folders")
    r.add_argument("--objects", type=Path, required=True, help="object database folder")
    r.add_argument("--library", type=Path, required=True, help="skill library folder")
    r.add_argument("--out", type=Path, default=None,
                   help="work folder for tracks, demos, report (default LIBRARY/../run-out)")
    r.add_argument("--posture", type=Path, default=None, help="posture model (.npz)")
    r.add_argument("--no-execute", action="store_true", help="do not run the simulated robot")
    r.add_argument("--trials", type=int, default=1)
    r.add_argument("--no-resume", action="store_true")
    r.set_defaults(func=run_run)


def bundled_recordings() -> list[Path]:
    """The pre-rendered studio recordings shipped with the package (may be empty)."""
    from importlib import resources

    root = Path(str(resources.files("demograsp") / "data" / "demo"))
    return [root / o for o in DEMO_OBJECTS if (root / o / "recording.json").is_file()]


def run_demo(args: argparse.Namespace) -> int:
    from demograsp.pipeline import run_pipeline

    os.environ.setdefault("MUJOCO_GL", "egl")
    recs = [] if args.render else bundled_recordings()
    if len(recs) != len(DEMO_OBJECTS):
        from demograsp.synth.studio import render_recording

        w, h = (int(v) for v in args.size.lower().split("x"))
        src = args.out / "studio"
        recs = []
        for k, obj in enumerate(DEMO_OBJECTS):
            path = src / obj
            if args.no_resume or not (path / "recording.json").is_file():
                render_recording(path, object=obj, demos=args.demos, seed=args.seed + k,
                                 size=(w, h))
            recs.append(path)
    res = run_pipeline(recs, args.out, resume=not args.no_resume,
                       title="demograsp — the paper's experiment on studio data")
    _summary(res)
    return 0


def run_run(args: argparse.Namespace) -> int:
    from demograsp.objects import ObjectDatabase
    from demograsp.pipeline import run_pipeline

    ObjectDatabase.open(args.objects)            # a clear error before any work
    out = args.out or (args.library.parent / f"{args.library.name}-run")
    res = run_pipeline(args.recordings, out, objects_db=args.objects,
                       posture_model=args.posture, library=args.library,
                       execute=not args.no_execute, trials=args.trials,
                       resume=not args.no_resume)
    _summary(res)
    return 0


def _summary(res) -> None:
    for obj, path in sorted(res.skills.items()):
        trials = res.executions.get(obj, [])
        ok = sum(bool(t["success"]) for t in trials)
        print(f"{obj}: skill {path}" + (f", executed {ok}/{len(trials)} lifted" if trials
                                         else ""))
    for w in res.warnings:
        print(f"warning: {w}")
    if res.report:
        print(f"report: {res.report}")
