"""Options every command reading two cameras shares (record, live). Not a command module:
the CLI skips names starting with '_'."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_stereo_source_args(p: argparse.ArgumentParser) -> None:
    """--left/--right (camera index, video or image folder), --calibration, --robot-T-left,
    --fps and --frames."""
    p.add_argument("--left", required=True, help="left camera index, video file or image folder")
    p.add_argument("--right", required=True, help="right camera index, video file or folder")
    p.add_argument("--calibration", type=Path, required=True,
                   help="calibration.yaml of this camera pair (demograsp calibrate)")
    p.add_argument("--robot-T-left", type=Path, default=None,
                   help="JSON file with the 4x4 robot_T_left (default: identity)")
    p.add_argument("--fps", type=float, default=25.0)
    p.add_argument("--frames", type=int, default=None, help="stop after this many pairs")
