"""`demograsp calibrate LEFT_GLOB RIGHT_GLOB --board 9x6 --square M --out calibration.yaml`:
stereo calibration from chessboard pairs (demograsp.geometry.calibration)."""

from __future__ import annotations

import argparse
import glob
import warnings

from demograsp.errors import CalibrationError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", help="stereo calibration from chessboard image pairs",
        description="Find a chessboard in each left/right pair (sorted by file name), calibrate "
                    "both cameras and their relative pose, write an OpenCV FileStorage YAML "
                    "and print the RMS and per-pair reprojection errors.")
    p.add_argument("left_glob", metavar="LEFT_GLOB", help="left images, e.g. 'calib/left*.jpg'")
    p.add_argument("right_glob", metavar="RIGHT_GLOB", help="right images, same count/order")
    p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    p.add_argument("--square", type=float, default=0.025,
                   help="chessboard square edge in metres (default 0.025)")
    p.add_argument("--out", default="calibration.yaml", help="output YAML (default %(default)s)")
    p.add_argument("--skip-bad", action="store_true",
                   help="skip pairs where the board is not found in both images (warn) "
                        "instead of failing")
    p.add_argument("--json", metavar="OUT", help="also write the report as JSON")
    p.set_defaults(func=run)


def _expand(pattern: str) -> list[str]:
    files = sorted(glob.glob(pattern))
    if not files:
        raise CalibrationError(f"no files match {pattern!r}")
    return files


def run(args: argparse.Namespace) -> int:
    from demograsp.geometry.calibration import calibrate_stereo, parse_board
    from demograsp.io import write_json

    board = parse_board(args.board)
    left, right = _expand(args.left_glob), _expand(args.right_glob)
    if len(left) != len(right):
        raise CalibrationError(f"{len(left)} files match {args.left_glob!r} but {len(right)} "
                               f"match {args.right_glob!r}; calibration needs pairs")
    with warnings.catch_warnings(record=True):
        cam, report = calibrate_stereo(left, right, board=board, square=args.square,
                                       skip_bad=args.skip_bad)
    cam.save(args.out)
    print(report.table())
    print(f"baseline {cam.baseline:.4f} m; wrote {args.out}")
    if args.json:
        write_json(args.json, report.to_dict())
    return 0
