"""`demograsp live`: track the hand in 3D from two cameras as they film (or a replay)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from demograsp.commands._stereo_args import add_stereo_source_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("live", help="track the hand in 3D live from two cameras",
                       description="Online stereo hand tracking (EM-shift trackers + causal "
                       "particle filter) from two cameras, or two videos/image folders replayed "
                       "as cameras. Prints the hand's position in the robot frame.")
    add_stereo_source_args(p)
    p.add_argument("--features", choices=("color", "color+texture"), default="color+texture")
    p.add_argument("--out", type=Path, default=None, help="write the track CSV here")
    p.add_argument("--hints", type=Path, default=None,
                   help="a recording.json whose 'tracking' hints (workspace, pairing, "
                        "blob-to-palm offset) describe this scene")
    p.add_argument("--every", type=int, default=25, help="print every N-th frame")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from demograsp.geometry.camera import StereoCamera
    from demograsp.geometry.transforms import load_transform
    from demograsp.io import write_csv
    from demograsp.live import track_stream
    from demograsp.recording import open_stereo

    camera = StereoCamera.load(args.calibration)
    robot_T_left = None if args.robot_T_left is None else load_transform(args.robot_T_left)
    stereo = open_stereo(args.left, args.right, fps=args.fps)

    def show(i, t, st):
        if i % max(1, args.every) == 0:
            if st.started and np.all(np.isfinite(st.p_robot)):
                x, y, z = st.p_robot
                print(f"{t:7.2f} s  hand at x={x:+.3f} y={y:+.3f} z={z:+.3f} m  "
                      f"conf={st.confidence:.2f}", flush=True)
            else:
                print(f"{t:7.2f} s  searching for the hand", flush=True)

    hints = None
    if args.hints is not None:
        from demograsp.io import read_json
        from demograsp.tracking.offline import tracking_hints

        hints = tracking_hints(read_json(args.hints), args.hints)
    cols = track_stream(stereo, camera, robot_T_left, features=args.features,
                        max_frames=args.frames, on_state=show, progress=False, hints=hints)
    if args.out is not None:
        write_csv(args.out, cols)
        print(f"wrote {args.out}")
    return 0
