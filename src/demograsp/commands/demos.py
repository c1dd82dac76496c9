"""`demograsp demos RECORDING --objects DIR --out demos.json [--posture MODEL]`: one record
per spoken start/stop demonstration (demograsp.demonstrations)."""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demos", help="cut a recording into demonstration records (demos.json + demo_XX.csv)",
        description="Track the hand in 3D, find the spoken start/stop intervals, classify the "
                    "grasp from the frames before 'stop', locate the known objects and assign "
                    "each demonstration to the object nearest the hand at 'stop'.")
    p.add_argument("recording", metavar="RECORDING")
    p.add_argument("--objects", required=True, metavar="DIR", help="object database folder")
    p.add_argument("--posture", metavar="MODEL", default=None,
                   help="posture model .npz (default: the bundled studio-trained model)")
    p.add_argument("--out", default="demos.json", help="output JSON (default %(default)s); "
                                                       "demo_XX.csv are written beside it")
    p.add_argument("--barrett", metavar="TOML", default=None,
                   help="grasp type -> Barrett table (default: packaged / $DEMOGRASP_BARRETT)")
    p.add_argument("--words", default="start,stop", help="the start and stop words")
    p.add_argument("--grasp-window", type=float, default=0.6,
                   help="seconds before 'stop' whose postures decide the grasp")
    p.add_argument("--speech-method", default=None, choices=("classifier", "sphinx"),
                   help="keyword recogniser (default: demograsp.speech's default)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from demograsp.demonstrations import extract_demonstrations, write_demonstrations
    from demograsp.errors import DemograspError

    words = tuple(w.strip() for w in args.words.split(","))
    if len(words) != 2 or not all(words):
        raise DemograspError(f"--words needs two words, e.g. start,stop, not {args.words!r}")
    demos = extract_demonstrations(args.recording, args.objects, args.posture,
                                   barrett_path=args.barrett, words=words,
                                   grasp_window_s=args.grasp_window,
                                   speech_method=args.speech_method,
                                   progress=not args.quiet)
    for w in demos.warnings:
        print(f"warning: {w}", file=sys.stderr)
    write_demonstrations(args.out, demos, demos.warnings, source=args.recording)
    print(f"{'#':>2s} {'start':>7s} {'stop':>7s} {'object':10s} {'dist':>5s} {'grasp':12s} "
          f"{'conf':>5s} points")
    for d in demos:
        print(f"{d.index:2d} {d.start_s:7.2f} {d.stop_s:7.2f} {str(d.object):10s} "
              f"{d.object_distance_m:5.2f} {str(d.grasp_type):12s} {d.grasp_confidence:5.2f} "
              f"{len(d.trajectory)}")
    print(f"{len(demos)} demonstration(s) -> {args.out}")
    return 0
