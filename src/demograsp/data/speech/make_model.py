"""Train the shipped keyword model `keyword_model.npz` (development time; deterministic).

Why: `demograsp.speech` classifies voice-activity segments as "start", "stop" or another word
with a small MLP. The shipped weights are trained on synthetic studio tracks built from every
bundled voice (`clips/`), the 84 training-only voices (`train_clips.npz`) and the real Speech
Commands recordings in `tests/data/speech_commands` (CC BY 4.0, Warden 2018; see README.md
here) — so the model has heard many talkers and real people say "stop". Augmentation: speaking
rate ±20 %, vocal-tract-length warp ±15 % (both measured to help held-out voices).
`--lifter 16` (features without the talker's pitch harmonics) with the festival voices and
1200 tracks scored held-out F1 0.90 / 0.80 / 0.68 at 20 / 10 / 5 dB (shipped recipe 0.86 /
0.78 / 0.68) but heard one studio "stop" of the bottle demo as "stock" (9/10 demos), so the
shipped model keeps the recipe below. Held-out scores (voices and speakers never trained on) come from
`benchmarks/bench_speech.py`, which retrains per fold.

    python src/demograsp/data/speech/make_model.py [--tracks 1000] [--hidden 128]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[3]


def main(argv=None) -> int:
    from demograsp import speech as S
    from demograsp.synth.audio import bundled_clips

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracks", type=int, default=1000)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--vtlp", type=float, default=0.15)
    ap.add_argument("--lifter", type=int, default=0,
                    help="cepstral lifter of the features (16 removes pitch harmonics; 0 = off, "
                         "the shipped model)")
    ap.add_argument("--rate-jitter", type=float, default=0.2)
    ap.add_argument("--focus-share", type=float, default=0.4,
                    help="share of tracks spoken by the studio voices and real speakers only")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--real", default=str(ROOT / "tests" / "data" / "speech_commands"))
    ap.add_argument("--out", default=str(HERE / "keyword_model.npz"))
    args = ap.parse_args(argv)
    clips = {**bundled_clips(), **S.training_clips()}
    if Path(args.real).is_dir():
        clips.update(S.load_word_clips(args.real, prefix="sc-"))
    focus = [v for v, _ in clips if not v.startswith(("xe-", "xf-", "xv-"))]
    t0 = time.perf_counter()
    S.train_keyword_model(args.out, voices=None, clips=clips, n_tracks=args.tracks,
                          seed=args.seed, hidden=(args.hidden,), vtlp=args.vtlp,
                          rate_jitter=args.rate_jitter, focus_voices=focus,
                          focus_share=args.focus_share, lifter=args.lifter)
    print(f"trained on {len({v for v, _ in clips})} voices, {args.tracks} tracks in "
          f"{time.perf_counter() - t0:.0f} s -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
