"""`demograsp show-tracking`: the paper's Fig. 4 (colour vs colour+texture over wood on the same
frames) and Fig. 5 middle column (the tracker's step-2 weight images of the hand region) as PNG.

SOURCE: a recording folder (left view; initial ellipse from truth/frames.csv when present,
else skin detection), a video file / image folder (skin detection), or nothing: procedural
frames of a hand in the wood's own colour over wood grain (tracking.procedural).
"""

from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    from demograsp.tracking.figures import make_figures

    paths = make_figures(args.source, args.out, n_frames=args.frames, seed=args.seed)
    for p in paths:
        print(p)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "show-tracking", help="figures: colour vs colour+texture tracking, weight images",
        description="The paper's Fig. 4 (colour-only vs colour+texture tracking over wood) and "
                    "Fig. 5 middle column (weight images) as PNG files.")
    p.add_argument("source", nargs="?", default=None,
                   help="recording folder, video or image folder (default: procedural wood)")
    p.add_argument("--out", default="tracking-figures", help="output folder")
    p.add_argument("--frames", type=int, default=90, help="frames to track")
    p.add_argument("--seed", type=int, default=21, help="seed of the procedural frames")
    p.set_defaults(func=run)
