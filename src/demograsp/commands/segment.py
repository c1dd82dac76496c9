"""`demograsp segment AUDIO.wav --out intervals.csv`: demonstration intervals from the spoken
"start" / "stop" words (demograsp.speech). Warnings (unpaired words, bad lengths) go to stderr."""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "segment", help="cut an audio track into demonstrations at spoken start/stop",
        description="Find the spoken start and stop words in a WAV file (any sample rate) and "
                    "pair them into demonstration intervals. Writes start_s,stop_s,start_score,"
                    "stop_score (word onsets, seconds); unpaired words are reported on stderr, "
                    "never turned into intervals.")
    p.add_argument("audio", metavar="AUDIO.wav", help="mono or stereo WAV")
    p.add_argument("--out", default="intervals.csv", help="output CSV (default %(default)s)")
    p.add_argument("--words", default="start,stop",
                   help="the start and stop words, comma-separated (default %(default)s)")
    p.add_argument("--method", choices=("classifier", "sphinx"), default="classifier",
                   help="segment classifier (bundled model) or pocketsphinx grammar "
                        "(any dictionary word)")
    p.add_argument("--model", metavar="NPZ", help="a keyword model trained with "
                   "demograsp.speech.train_keyword_model (default: the bundled one)")
    p.add_argument("--min-s", type=float, default=0.5, help="shortest demonstration (s)")
    p.add_argument("--max-s", type=float, default=60.0, help="longest demonstration (s)")
    p.add_argument("--threshold", type=float, default=None,
                   help="minimum keyword probability (classifier method; default: the "
                        "model's own, 0.7 for an MLP model)")
    from demograsp.speech import GRAMMAR_PENALTY

    p.add_argument("--grammar", type=float, default=GRAMMAR_PENALTY, metavar="NATS",
                   help="penalty per break of start/stop alternation when the words of the "
                        "whole track are decided together (classifier method; default "
                        "%(default)s; 0 = decide each word alone)")
    p.add_argument("--words-out", metavar="CSV", help="also write every detected word "
                   "(word,onset_s,offset_s,score)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from demograsp import speech
    from demograsp.errors import ConfigError
    from demograsp.io import read_wav, write_csv

    words = tuple(w.strip().lower() for w in args.words.split(",") if w.strip())
    if len(words) != 2:
        raise ConfigError(f"--words needs exactly two words (start,stop), got {args.words!r}")
    model = speech.load_keyword_model(args.model) if args.model else None
    x, sr = read_wav(args.audio)
    notes: list[str] = []
    found = speech.detect_words(x, sr, words, method=args.method, model=model,
                                threshold=args.threshold, grammar=args.grammar,
                                notes=notes) if x.size else []
    for n in notes:
        print(f"note: {args.audio}: {n}", file=sys.stderr)
    intervals, warnings = speech.pair_intervals(found, args.min_s, args.max_s,
                                                start_word=words[0], stop_word=words[1])
    for w in warnings:
        print(f"warning: {args.audio}: {w}", file=sys.stderr)
    write_csv(args.out, {"start_s": [i.start_s for i in intervals],
                         "stop_s": [i.stop_s for i in intervals],
                         "start_score": [i.start_score for i in intervals],
                         "stop_score": [i.stop_score for i in intervals]})
    if args.words_out:
        write_csv(args.words_out, {"word": [w.word for w in found],
                                   "onset_s": [w.onset_s for w in found],
                                   "offset_s": [w.offset_s for w in found],
                                   "score": [w.score for w in found]})
    print(f"{len(intervals)} demonstration(s), {len(found)} keyword(s), "
          f"{len(notes)} grammar note(s), {len(warnings)} warning(s); wrote {args.out}")
    return 0
