"""Train the shipped keyword model `keyword_model.npz` (development time; deterministic).

Why: `demograsp.speech` classifies voice-activity segments as "start", "stop" or another word
with a small MLP. The shipped weights are trained on synthetic studio tracks built from every
bundled voice (`clips/`) plus the real Speech Commands recordings in
`tests/data/speech_commands` (CC BY 4.0, Warden 2018; see README.md here) — so the model has
heard real people say "stop". Held-out scores (voices and speakers never trained on) come from
`benchmarks/bench_speech.py`, which retrains per fold.

    python src/demograsp/data/speech/make_model.py [--tracks 1000] [--hidden 64]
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
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--real", default=str(ROOT / "tests" / "data" / "speech_commands"))
    ap.add_argument("--out", default=str(HERE / "keyword_model.npz"))
    args = ap.parse_args(argv)
    clips = dict(bundled_clips())
    if Path(args.real).is_dir():
        clips.update(S.load_word_clips(args.real, prefix="sc-"))
    t0 = time.perf_counter()
    S.train_keyword_model(args.out, voices=None, clips=clips, n_tracks=args.tracks,
                          seed=args.seed, hidden=(args.hidden,))
    print(f"trained on {len({v for v, _ in clips})} voices, {args.tracks} tracks in "
          f"{time.perf_counter() - t0:.0f} s -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
