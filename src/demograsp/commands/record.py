"""`demograsp record`: capture two cameras (+ a microphone) into a recording folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from demograsp.commands._stereo_args import add_stereo_source_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record two cameras and a microphone into a recording",
                       description="Capture a stereo recording from two cameras (OpenCV indices) "
                       "or two video files/image folders (replay), with audio from a microphone "
                       "(sounddevice) or a WAV file (replay).")
    p.add_argument("out", type=Path, help="recording folder to write")
    add_stereo_source_args(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--mic", default=None, help="microphone device (sounddevice name or index)")
    g.add_argument("--mic-replay", type=Path, default=None,
                   help="replay this WAV file as the microphone (testing without hardware)")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long")
    p.add_argument("--png", action="store_true", help="write PNG folders instead of MP4")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from demograsp.geometry.camera import StereoCamera
    from demograsp.geometry.transforms import load_transform
    from demograsp.io import read_wav
    from demograsp.live import ReplayMicrophone, SoundDeviceMicrophone, record
    from demograsp.recording import open_stereo

    camera = StereoCamera.load(args.calibration)
    robot_T_left = None if args.robot_T_left is None else load_transform(args.robot_T_left)
    stereo = open_stereo(args.left, args.right, fps=args.fps)
    mic = None
    if args.mic_replay is not None:
        mic = ReplayMicrophone(*read_wav(args.mic_replay, target_sr=16000))
    elif args.mic is not None:
        mic = SoundDeviceMicrophone(int(args.mic) if str(args.mic).isdigit() else args.mic)
    out = record(args.out, stereo, camera, robot_T_left, mic, max_frames=args.frames,
                 seconds=args.seconds, video="png" if args.png else "mp4")
    print(f"wrote {out}")
    return 0
