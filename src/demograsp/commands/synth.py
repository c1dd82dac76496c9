"""`demograsp synth`, `demograsp show`, `demograsp synth-objects`: the demonstration studio."""

from __future__ import annotations

import argparse
from pathlib import Path

from demograsp.errors import DemograspError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WxH (e.g. 320x240), not {text!r}")
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"size must be at least 16x16, not {text!r}")
    return w, h


def _synth(args: argparse.Namespace) -> int:
    from demograsp.synth.studio import render_recording

    out = render_recording(args.out, object=args.object, demos=args.demos, seed=args.seed,
                           size=args.size, fps=args.fps, snr_db=args.snr_db,
                           grasp_type=args.grasp, skin_tone=args.skin, sleeve=args.sleeve,
                           video="png" if args.png else "mp4", progress=not args.quiet)
    if not args.quiet:
        print(f"wrote {out}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from demograsp.synth.sheet import contact_sheet

    frames = None
    if args.frames:
        try:
            frames = [int(v) for v in args.frames.split(",")]
        except ValueError:
            raise DemograspError(f"--frames must be comma-separated frame numbers, not "
                                 f"{args.frames!r}") from None
    out = contact_sheet(args.recording, args.out, frames)
    print(f"wrote {out}")
    return 0


def _synth_objects(args: argparse.Namespace) -> int:
    from demograsp.synth.objects_views import write_object_views

    paths = write_object_views(args.dir, n_views=args.views, size=args.size, seed=args.seed)
    print(f"wrote {len(paths)} views under {Path(args.dir)}")
    return 0


def register(subparsers) -> None:
    from demograsp.scene import GRASP_TYPES, OBJECTS

    p = subparsers.add_parser("synth", help="render a studio recording (stereo video, speech, "
                              "ground truth)")
    p.add_argument("out", help="recording folder to write")
    p.add_argument("--object", choices=list(OBJECTS), default="box")
    p.add_argument("--demos", type=int, default=3, help="number of demonstrations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=_size, default=(640, 480), help="WxH (default 640x480)")
    p.add_argument("--fps", type=float, default=25.0)
    p.add_argument("--snr-db", type=float, default=20.0, help="speech-to-noise ratio (dB)")
    p.add_argument("--grasp", choices=list(GRASP_TYPES), default=None,
                   help="grasp type (default: the object's)")
    p.add_argument("--skin", default=None, help="skin tone: light|medium|tan|brown|dark|r,g,b")
    p.add_argument("--sleeve", default=None, help="sleeve colour: blue|red|green|grey|black|"
                   "white|r,g,b")
    p.add_argument("--png", action="store_true", help="write PNG folders instead of MP4")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_synth)

    p = subparsers.add_parser("show", help="contact sheet of a recording with its truth")
    p.add_argument("recording")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--frames", default=None, help="comma-separated frames (default: chosen)")
    p.set_defaults(func=_show)

    p = subparsers.add_parser("synth-objects", help="training views of the studio's objects")
    p.add_argument("dir")
    p.add_argument("--views", type=int, default=8)
    p.add_argument("--size", type=_size, default=(640, 480))
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_synth_objects)
