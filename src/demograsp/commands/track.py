"""`demograsp track`: the 2D hand tracker on a video / image folder, or 3D on a recording.

VIDEO (file or image folder) -> CSV `frame,x,y,cov_xx,cov_xy,cov_yy,score,lost,iterations`
(one row per frame; before the hand is found x, y, cov are empty, lost = 1).
RECORDING (a folder with recording.json) -> both views, triangulated and filtered by
`demograsp.tracking.offline.track_recording` -> `frame,t,x,y,z,confidence,lost_left,...`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from demograsp.errors import ConfigError

TRACK_COLUMNS = ("frame", "x", "y", "cov_xx", "cov_xy", "cov_yy", "score", "lost", "iterations")


def _parse_box(text: str | None) -> tuple[float, float, float, float] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4 or vals[2] <= 0 or vals[3] <= 0:
        raise ConfigError(f"--init: expected X,Y,W,H with positive W, H, got {text!r}")
    return vals  # type: ignore[return-value]


def track_video(source: str | Path, features: str = "color+texture",
                init_box: tuple[float, float, float, float] | None = None,
                refine: str | None = "palm", max_frames: int | None = None) -> dict[str, np.ndarray]:
    """Run the 2D tracker over a video file or image folder; returns the CSV columns."""
    from itertools import islice

    from demograsp.recording import open_source
    from demograsp.tracking.emshift import track_sequence

    src = open_source(str(source))
    frames = iter(src) if max_frames is None else islice(iter(src), max_frames)
    rows: dict[str, list] = {k: [] for k in TRACK_COLUMNS}
    for i, st in enumerate(track_sequence(frames, features=features, init_box=init_box,
                                          refine=refine)):
        rows["frame"].append(i)
        if st is None:
            for k in ("x", "y", "cov_xx", "cov_xy", "cov_yy"):
                rows[k].append(np.nan)
            rows["score"].append(0.0)
            rows["lost"].append(1)
            rows["iterations"].append(0)
            continue
        rows["x"].append(st.center[0])
        rows["y"].append(st.center[1])
        rows["cov_xx"].append(st.cov[0, 0])
        rows["cov_xy"].append(st.cov[0, 1])
        rows["cov_yy"].append(st.cov[1, 1])
        rows["score"].append(st.score)
        rows["lost"].append(int(st.lost))
        rows["iterations"].append(st.iterations)
    return {"frame": np.asarray(rows["frame"], int),
            **{k: np.asarray(rows[k], float) for k in ("x", "y", "cov_xx", "cov_xy", "cov_yy",
                                                       "score")},
            "lost": np.asarray(rows["lost"], int), "iterations": np.asarray(rows["iterations"], int)}


def run(args: argparse.Namespace) -> int:
    from demograsp.io import write_csv

    src = Path(args.source)
    if src.is_dir() and (src / "recording.json").is_file():
        from demograsp.tracking.offline import track_recording  # the 3D stage (stereo engineer)

        from demograsp.errors import RecordingError

        kw = {}
        if args.palm_fit is not None:
            from demograsp.recording import Recording
            from demograsp.tracking.offline import has_segment_cloud, tracking_hints

            if not 0.0 <= args.palm_fit <= 1.0:
                raise RecordingError(f"--palm-fit must be a weight in [0, 1], not "
                                     f"{args.palm_fit:g}", src)
            hints = tracking_hints(Recording.open(src).meta, src / "recording.json")
            if args.palm_fit > 0 and not has_segment_cloud(hints):
                raise RecordingError("--palm-fit needs the dense segment cloud: the recording's "
                                     "tracking hints must set hand_point 'segment' and "
                                     "correspondence 'dense'", src / "recording.json")
            kw["palm_fit"] = args.palm_fit
        if args.palm_fit_every is not None:
            if args.palm_fit_every < 1:
                raise RecordingError(f"--palm-fit-every must be a whole number >= 1, not "
                                     f"{args.palm_fit_every}", src)
            kw["palm_fit_every"] = args.palm_fit_every
        track = track_recording(src, features=args.features, raw=args.raw, progress=True, **kw)
        track.write_csv(args.out)
        print(f"wrote {args.out}", file=sys.stderr)
        return 0
    if not src.exists():
        from demograsp.errors import RecordingError
        raise RecordingError("no such video file, image folder or recording", src)
    cols = track_video(src, features=args.features, init_box=_parse_box(args.init),
                       refine=None if args.refine == "none" else args.refine,
                       max_frames=args.max_frames)
    write_csv(args.out, cols)
    n = len(cols["frame"])
    lost = int(cols["lost"].sum())
    print(f"wrote {args.out}: {n} frames, {lost} lost", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track", help="track the hand: 2D in a video, 3D in a recording folder",
        description="Track the demonstrator's hand. VIDEO (file or image folder): EM-like "
                    "mean shift on colour (+ LBP texture) histograms, one CSV row per frame. "
                    "RECORDING (folder with recording.json): both views + triangulation.")
    p.add_argument("source", help="video file, image folder, or recording folder")
    p.add_argument("--out", required=True, help="output CSV")
    p.add_argument("--features", choices=("color", "color+texture"), default="color+texture")
    p.add_argument("--init", metavar="X,Y,W,H", default=None,
                   help="initial hand box in frame 0 (default: skin detection)")
    p.add_argument("--refine", choices=("palm", "none"), default="palm",
                   help="re-centre on the palm of the skin blob each frame (skipped over "
                        "skin-coloured backgrounds)")
    p.add_argument("--max-frames", type=int, default=None, help="track only the first N frames")
    p.add_argument("--raw", action="store_true",
                   help="recording mode: triangulated points without the particle filter")
    p.add_argument("--palm-fit", metavar="W", type=float, default=None,
                   help="recording mode, segment hand point: average the palm of a hand model "
                        "fitted to the hand's dense stereo cloud in at weight W (0-1; default: "
                        "the recording's hint palm_fit_weight, else off)")
    p.add_argument("--palm-fit-every", metavar="N", type=int, default=None,
                   help="recording mode, with the hand-model fit: fit every N frames and keep "
                        "its shift in between (default: the recording's hint palm_fit_every, "
                        "else 1: every frame)")
    p.set_defaults(func=run)
