"""Benchmark: spoken start/stop detection on studio-like tracks (issue 5).

Tracks of 60 s: 4 demonstrations ("start" … 3–6 s … "stop"), distractor words before and
between them (always "star", "top", "stark" among them, plus other bundled words and real
recorded words), pink noise at each SNR. Real "stop" recordings (Speech Commands, CC BY 4.0,
`tests/data/speech_commands`) are mixed in as stop words of the held-out speakers.

Held-out evaluation: the 8 studio voices and the real speakers are split into 4 folds; for each
fold the classifier is trained on the other folds' voices/speakers plus the training-only voices
(`speech.training_clips`) that share no espeak accent, espeak variant or flite voice with a
held-out voice (`train_voices_for`), and tested on this fold's: no voice or speaker, nor a
variant of one, is ever both trained on and tested on. `--no-extra` trains on the studio voices
only (the setup before the training-only voices). The pocketsphinx grammar back-end needs
no training and runs on the same tracks. A hit = the right word within ±0.25 s of its onset.
`classifier-tta` evaluates the fold's classifier with its probabilities averaged over
frequency warps (`--warps`); `--lifter 0` turns the cepstral lifter of the features off;
`--train-clips NPZ` trains on other training-only voices. `classifier-adapt` adds the
second pass on the track's own talker (`speech.adapt_to_talker`); `--one-talker` makes each
track one held-out TTS voice (a real recording has one demonstrator; by default each word
of a track is drawn from any held-out voice or real speaker). `--model-cache DIR` keeps the
fold models, so that variants are compared on the same models and tracks. The error lines
say which keyword of which voice was heard as which word (or missed) and which spoken word
raised a false alarm; the per-voice lines count each voice's misses and false alarms.
Methods named `conv*` train the convolutional network (`speech.ConvKeywordClassifier`) of
each fold on the SAME training tracks as the fold's MLP, through the PyTorch environment
(`data/speech/train_conv.py` as a subprocess, options per method from `--conv-params`);
a suffix `-tNN` evaluates a model at threshold NN / 100 (`classifier-t50`, `conv-t40`), a
suffix `+gP[fF][bB]` (`conv+g2`, `conv+g2f0.2`, `conv+g2b0`, `conv-t40+g2`) the same model
under the start/stop grammar (`speech.decode_grammar`: penalty P nats, floor F and pair bonus
B, which default to the shipped `speech.GRAMMAR_FLOOR` and `GRAMMAR_BONUS`; the shipped
decoder is `conv+g2`); the other methods decide each word alone. `--inside P` also puts a
distractor word inside a share P of the demonstrations (between start and stop), where the
grammar cannot tell a false keyword by its place alone.
Training-set options in a method's conv params (`train_conv.DATA_KEYS`: `end_smooth`, the
end window's front-end smoothing, and `onset_pre`, the first window's lead-in, which the model
carries too; `near_weight`, how often the near-miss distractors are drawn) build that
method's segments from the same tracks.

    python benchmarks/bench_speech.py [--quick] [--json OUT] [--methods classifier,sphinx]
    python benchmarks/bench_speech.py --methods classifier,conv --conv-params \
        '{"conv": {"n_models": 3}}' --model-cache DIR
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from demograsp import speech as S
from demograsp.synth.audio import bundled_clips, compose_speech_track, voices as tts_voices

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT / "tests" / "data" / "speech_commands"
TOL_S = 0.25
SIMILAR = ("star", "top", "stark")


def folds(real: dict) -> list[list[str]]:
    """4 groups of voices: two TTS voices (one flite, one espeak) + a quarter of the real
    speakers (dealt round-robin so every fold has real "stop" speakers)."""
    flite = [v for v in tts_voices() if v.startswith("flite")]
    espeak = [v for v in tts_voices() if v.startswith("espeak")]
    groups = [[f, e] for f, e in zip(flite, espeak)]
    stop_spk = sorted({v for v, w in real if w == "stop"})
    other_spk = sorted({v for v, _ in real} - set(stop_spk))
    for i, v in enumerate(stop_spk + other_spk):
        groups[i % len(groups)].append(v)
    return groups


def voice_tags(voice: str) -> set[str]:
    """What a voice shares with others: its espeak accent and variant, its flite voice (kal and
    kal16 are one diphone voice), or its real speaker id."""
    if voice.startswith("xe-"):                                  # xe-<accent>+<variant>-p..-s..
        acc, var = voice[3:].rsplit("-p", 1)[0].split("+")
        return {f"acc:{acc}", f"var:{var}"}
    if voice.startswith("espeak-"):                              # espeak-<accent>-<variant>
        acc, var = voice[7:].rsplit("-", 1)
        return {f"acc:{'en-gb-scotland' if acc == 'en-scotland' else acc}", f"var:{var}"}
    if voice.startswith(("flite-", "xf-")):
        base = voice.split("-")[1]
        return {f"flite:{'kal' if base.startswith('kal') else base}"}
    if voice.startswith("xv-"):                                  # xv-<festival voice>-d<stretch>
        base = voice[3:].rsplit("-d", 1)[0]
        # festival's kal and slt are the speakers of flite's kal and slt voices
        return {f"flite:{base}"} if base in ("kal", "slt") else {f"festival:{base}"}
    return {f"spk:{voice}"}


def train_voices_for(test_voices, all_voices) -> list[str]:
    """Every voice that shares nothing with a held-out one (no accent, variant, flite voice
    or speaker in common)."""
    banned = set().union(*(voice_tags(v) for v in test_voices))
    return sorted(v for v in all_voices if not voice_tags(v) & banned)


def make_track(rng: np.random.Generator, words: list[str], snr_db, library, voices,
               inside: float = 0.0):
    """One 60 s track: events (onset, word) and the rendered audio with its truth.
    inside: the chance that a demonstration also holds a distractor word between its start
    and its stop (half of them the similar-sounding ones), as a demonstrator who talks while
    grasping; 0 draws nothing more from rng (the same tracks as before the option)."""
    events, t = [], 0.8
    others = [w for w in words if w not in ("start", "stop")]
    similar = list(SIMILAR)
    rng.shuffle(similar)
    for k in range(4):
        d = similar[k % 3] if k < 3 else others[int(rng.integers(len(others)))]
        events.append((t, d))
        t += rng.uniform(1.2, 2.0)
        events.append((t, "start"))
        length = rng.uniform(3.0, 6.0)
        if inside > 0 and rng.uniform() < inside:
            pool = list(SIMILAR) + ["stock", "step"] if rng.uniform() < 0.5 else others
            pool = [w for w in pool if w in words] or others
            events.append((t + rng.uniform(1.2, length - 1.2),
                           pool[int(rng.integers(len(pool)))]))
        t += length
        events.append((t, "stop"))
        t += rng.uniform(1.2, 2.0)
        events.append((t, others[int(rng.integers(len(others)))]))
        t += rng.uniform(1.2, 2.0)
    return compose_speech_track(60.0, events, snr_db=snr_db, rng=rng, clips=library,
                                voices=voices)


def score(found: list[S.Word], truth: list[dict]) -> dict:
    used: set[int] = set()
    tp = fp = 0
    errs = []
    for w in found:
        cand = [i for i, e in enumerate(truth) if e["word"] == w.word and i not in used
                and abs(e["onset_s"] - w.onset_s) <= TOL_S]
        if cand:
            i = min(cand, key=lambda i: abs(truth[i]["onset_s"] - w.onset_s))
            used.add(i)
            tp += 1
            errs.append(w.onset_s - truth[i]["onset_s"])
        else:
            fp += 1
    kw = [i for i, e in enumerate(truth) if e["word"] in ("start", "stop")]
    # what each error was: a keyword heard as another word, or missed; a false alarm on which
    # spoken word
    conf = []
    for w in found:
        near = [e for e in truth if abs(e["onset_s"] - w.onset_s) <= TOL_S]
        if not any(e["word"] == w.word for e in near):
            e = near[0] if near else None
            conf.append((e["word"] if e else "-", _kind(e["voice"]) if e else "-", w.word))
    for i in kw:
        if i not in used and not any(c[0] == truth[i]["word"] for c in conf):
            conf.append((truth[i]["word"], _kind(truth[i]["voice"]), "missed"))
    real_stop = [i for i in kw if truth[i]["voice"].startswith("sc-")]
    return {"tp": tp, "fp": fp, "fn": len([i for i in kw if i not in used]), "errs": errs,
            "confusions": conf,
            "real_stop": len(real_stop), "real_stop_hit": len([i for i in real_stop
                                                               if i in used])}


def _kind(voice: str) -> str:
    return "real" if voice.startswith("sc-") else voice


def interval_hits(intervals: list[S.Interval], truth: list[dict]) -> tuple[int, int, int]:
    starts = [e["onset_s"] for e in truth if e["word"] == "start"]
    stops = [e["onset_s"] for e in truth if e["word"] == "stop"]
    true_iv = list(zip(starts, stops))
    used, tp = set(), 0
    for iv in intervals:
        m = [k for k, (a, b) in enumerate(true_iv) if k not in used
             and abs(a - iv.start_s) <= TOL_S and abs(b - iv.stop_s) <= TOL_S]
        if m:
            used.add(m[0])
            tp += 1
    return tp, len(intervals) - tp, len(true_iv) - tp


def summarise(rows: list[dict]) -> dict:
    tp = sum(r["tp"] for r in rows)
    fp = sum(r["fp"] for r in rows)
    fn = sum(r["fn"] for r in rows)
    errs = np.concatenate([r["errs"] for r in rows]) if rows else np.zeros(0)
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    itp = sum(x["itp"] for x in rows)
    ifp = sum(x["ifp"] for x in rows)
    ifn = sum(x["ifn"] for x in rows)
    return {"precision": p, "recall": r, "f1": 2 * p * r / (p + r) if p + r else 0.0,
            "median_abs_err_ms": float(np.median(np.abs(errs)) * 1000) if errs.size else None,
            "median_err_ms": float(np.median(errs) * 1000) if errs.size else None,
            "real_stop_recall": (sum(x["real_stop_hit"] for x in rows)
                                 / max(1, sum(x["real_stop"] for x in rows))),
            "real_stops": sum(x["real_stop"] for x in rows),
            "interval_f1": 2 * itp / (2 * itp + ifp + ifn) if itp + ifp + ifn else 1.0,
            "audio_s": sum(x["audio_s"] for x in rows),
            "x_realtime": sum(x["audio_s"] for x in rows) / max(1e-9, sum(x["sec"] for x in rows)),
            "keywords": tp + fn}


def detect(audio: np.ndarray, method: str, models: dict, args) -> list[S.Word]:
    """method: "sphinx", "classifier", "classifier-tNN" (the fold's classifier with threshold
    NN / 100 instead of 0.7) or "classifier-tta" (its probabilities averaged over the
    frequency warps `--warps`), "classifier-adapt" (its second pass on the track's own
    talker, `speech.adapt_to_talker` with its defaults) or "classifier-adwhole" (the same
    comparing whole words); "conv", "conv-tNN" the fold's conv model. These decide each
    utterance alone; a suffix "+gP[fF][bB]" (`conv+g2`) decides under the start/stop grammar
    (`speech.decode_grammar`, penalty P, floor F, pair bonus B; F and B default to the
    shipped ones)."""
    if "+g" in method:
        base, _, pen = method.partition("+g")
        pen, _, bonus = pen.partition("b")
        pen, _, floor = pen.partition("f")
        name, _, thr = base.rpartition("-t")
        if not (name and thr.isdigit()):
            name, thr = base, ""
        model = models[name] if name.startswith("conv") else models.get("classifier")
        return S.detect_words(audio, S.SR, model=model, grammar=float(pen),
                              grammar_floor=float(floor) if floor else S.GRAMMAR_FLOOR,
                              grammar_bonus=float(bonus) if bonus else S.GRAMMAR_BONUS,
                              threshold=int(thr) / 100 if thr else None)
    kw = {"grammar": None}
    if method.startswith("classifier-t") and method[12:].isdigit():  # classifier-t50: 0.50
        return S.detect_words(audio, S.SR, model=models.get("classifier"),
                              threshold=int(method[12:]) / 100, **kw)
    if method == "classifier-adapt":
        return S.detect_words(audio, S.SR, model=models.get("classifier"), adapt=True, **kw)
    if method == "classifier-adwhole":   # the second pass comparing whole words
        return S.detect_words(audio, S.SR, model=models.get("classifier"),
                              adapt={"window": "whole", "factor": 1.6}, **kw)
    if method.startswith("conv"):         # a conv keyword model of this fold (--conv-params)
        base, _, thr = method.rpartition("-t")
        if base and thr.isdigit():         # conv-t50: that model with threshold 0.50
            return S.detect_words(audio, S.SR, model=models[base], threshold=int(thr) / 100,
                                  **kw)
        return S.detect_words(audio, S.SR, model=models[method], **kw)
    if method == "classifier-tta":
        return S.detect_words(audio, S.SR, model=models.get("classifier"),
                              warps=tuple(float(w) for w in args.warps.split(",")), **kw)
    return S.detect_words(audio, S.SR, method=method, model=models.get(method), **kw)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 folds, 2 tracks per SNR")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--methods", default="classifier,sphinx")
    ap.add_argument("--snr", default="20,10,5")
    ap.add_argument("--tracks", type=int, default=None, help="tracks per fold and SNR")
    ap.add_argument("--train-tracks", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--inside", type=float, default=0.0,
                    help="chance of a distractor word inside each demonstration (default 0: "
                         "distractors only between demonstrations)")
    # defaults = the shipped model's recipe (data/speech/make_model.py), fewer tracks
    ap.add_argument("--vtlp", type=float, default=0.15,
                    help="vocal-tract-length warp range of the training tracks")
    ap.add_argument("--rate-jitter", type=float, default=0.2)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--lifter", type=int, default=0,
                    help="cepstral lifter of the classifier's features (0 = none)")
    ap.add_argument("--focus-share", type=float, default=0.4,
                    help="share of training tracks spoken by the fold's studio voices and "
                         "real speakers only (as make_model.py does with all of them)")
    ap.add_argument("--no-extra", action="store_true",
                    help="train folds on the 8 studio voices + real speakers only (the old "
                         "setup), not also on the training-only voices of train_clips.npz")
    ap.add_argument("--train-clips", metavar="NPZ",
                    help="training-only voices from this file (default: the bundled one)")
    ap.add_argument("--warps", default="0.9,1.0,1.1",
                    help="frequency warps averaged by the classifier-tta method")
    ap.add_argument("--no-shipped", action="store_true",
                    help="skip the (not held-out) evaluation of the shipped model")
    ap.add_argument("--model", metavar="NPZ", help="evaluate this model as 'shipped*' "
                    "(default: the bundled keyword_model.npz)")
    ap.add_argument("--one-talker", action="store_true",
                    help="every track spoken by ONE of the fold's TTS voices (alternating), "
                         "as a real recording is; default: each word from any held-out voice "
                         "or real speaker")
    ap.add_argument("--model-cache", metavar="DIR",
                    help="load each fold's classifier from DIR/fold<g>.npz when there (same "
                         "recipe flags!), else train it and save it there")
    ap.add_argument("--conv-params", default="{}", metavar="JSON",
                    help="options of each conv method's trainer (data/speech/train_conv.py "
                         "DEFAULTS), e.g. '{\"conv\": {}, \"conv-wide\": {\"channels\": "
                         "[16, 32, 32]}}'; a method named conv* trains its fold models through "
                         "the PyTorch environment on the same training tracks as the MLP")
    ap.add_argument("--torch-python", default=None,
                    help="python of the PyTorch environment (default .venv-torch/bin/python)")
    ap.add_argument("--only-shipped", action="store_true",
                    help="only the shipped model (no held-out folds)")
    args = ap.parse_args(argv)

    snrs = [float(s) for s in args.snr.split(",")]
    methods = args.methods.split(",")
    n_tracks = args.tracks or (2 if args.quick else 4)
    n_train = args.train_tracks or (150 if args.quick else 600)
    real = S.load_word_clips(REAL, prefix="sc-") if REAL.is_dir() else {}
    library = {**bundled_clips(), **real}
    extra = {} if args.no_extra else S.training_clips(args.train_clips)
    train_library = {**library, **extra}
    groups = folds(real)
    if args.quick:
        groups = groups[:2]
    if args.only_shipped:
        groups, methods = [], ["classifier"]
    rows: dict[tuple[str, float], list[dict]] = {}
    per_fold: dict[tuple[str, float, int], list[dict]] = {}
    noise_only = {}
    t_train = []
    rng = np.random.default_rng(args.seed)
    # anchor: a fixed numpy workload timed in the same run (the machine is shared and loaded)
    t0 = time.perf_counter()
    for _ in range(20):
        np.fft.rfft(np.ones(2 ** 20))
    anchor_s = time.perf_counter() - t0
    for g, test_voices in enumerate(groups):
        train_voices = train_voices_for(test_voices, {v for v, _ in train_library})
        assert not set(train_voices) & set(test_voices)
        models = {}
        focus_voices = [v for v in train_voices if not v.startswith(("xe-", "xf-", "xv-"))]
        if any(m.startswith("classifier") for m in methods):
            t0 = time.perf_counter()
            kw = {"vtlp": args.vtlp, "rate_jitter": args.rate_jitter,
                  "hidden": (args.hidden,), "focus_share": args.focus_share,
                  "lifter": args.lifter,
                  "focus_voices": focus_voices}
            cached = Path(args.model_cache) / f"fold{g + 1}.npz" if args.model_cache else None
            if cached is not None and cached.is_file():
                models["classifier"] = S.load_keyword_model(cached)
            else:
                models["classifier"] = S.train_keyword_model(
                    voices=train_voices, clips=train_library, **kw, n_tracks=n_train,
                    seed=args.seed + g, out=cached)
                t_train.append(time.perf_counter() - t0)
        conv_methods = sorted({m.rpartition("-t")[0] if m.rpartition("-t")[2].isdigit()
                               else m for m in (mm.partition("+g")[0] for mm in methods)
                               if m.startswith("conv")})
        if conv_methods:
            import importlib.util

            spec = importlib.util.spec_from_file_location(
                "train_conv", ROOT / "src" / "demograsp" / "data" / "speech" / "train_conv.py")
            TC = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(TC)
            conv_params = json.loads(args.conv_params)
            XYs: dict[tuple, tuple] = {}
            for m in conv_methods:
                cached = Path(args.model_cache) / f"fold{g + 1}_{m}.npz" \
                    if args.model_cache else None
                if cached is not None and cached.is_file():
                    models[m] = S.load_keyword_model(cached)
                    continue
                t0 = time.perf_counter()
                # training-set options make other training segments from the same tracks
                data_kw, params = TC.split_params(conv_params.get(m, {}))
                key = tuple(sorted(data_kw.items()))
                if key not in XYs:   # the same training tracks as the fold's MLP
                    XYs[key] = S.make_training_set(
                        n_train, voices=train_voices, clips=train_library, seed=args.seed + g,
                        vtlp=args.vtlp, rate_jitter=args.rate_jitter,
                        focus_voices=focus_voices, focus_share=args.focus_share,
                        features="windows", **data_kw)
                out = cached or Path(tempfile.mkdtemp(prefix="kwconv-")) / f"fold{g + 1}.npz"
                TC.train_subprocess(*XYs[key], out, python=args.torch_python,
                                    **{"seed": args.seed + g, **params})
                models[m] = S.load_keyword_model(out)
                t_train.append(time.perf_counter() - t0)
        fold_words = sorted({w for v, w in library if v in set(test_voices)} | set(SIMILAR))
        for snr in snrs:
            for k in range(n_tracks):
                talkers = [test_voices[k % 2]] if args.one_talker else test_voices
                words = sorted({w for v, w in library if v == talkers[0]} | set(SIMILAR)) \
                    if args.one_talker else fold_words
                audio, truth = make_track(rng, words, snr, library, talkers, args.inside)
                for m in methods:
                    t0 = time.perf_counter()
                    found = detect(audio, m, models, args)
                    sec = time.perf_counter() - t0
                    r = score(found, truth)
                    iv, _ = S.pair_intervals(found)
                    r["itp"], r["ifp"], r["ifn"] = interval_hits(iv, truth)
                    r["sec"], r["audio_s"] = sec, len(audio) / S.SR
                    rows.setdefault((m, snr), []).append(r)
                    per_fold.setdefault((m, snr, g), []).append(r)
        if g == 0:
            nz, _ = compose_speech_track(60.0, [], snr_db=0.0, rng=rng)
            for m in methods:
                found = detect(nz, m, models, args)
                noise_only[m] = {"words": len(found), "intervals": len(S.pair_intervals(found)[0])}
        print(f"fold {g + 1}/{len(groups)} done (held out: {', '.join(test_voices[:2])} + "
              f"{len(test_voices) - 2} real speakers)", file=sys.stderr, flush=True)

    shipped = S.load_keyword_model(args.model) if args.model else S.default_model()
    if "classifier" in methods and not args.no_shipped:
        # the shipped model on tracks of every voice and speaker: NOT held out (it was trained
        # on these voices/speakers, with other noise, rates and word orders) — what studio
        # recordings, which use the same bundled voices, get
        all_words = sorted({w for _, w in library})
        for snr in snrs:
            for _ in range(2 * n_tracks):
                audio, truth = make_track(rng, all_words, snr, library, None, args.inside)
                t0 = time.perf_counter()
                found = S.detect_words(audio, S.SR, model=shipped)
                sec = time.perf_counter() - t0
                r = score(found, truth)
                iv, _ = S.pair_intervals(found)
                r["itp"], r["ifp"], r["ifn"] = interval_hits(iv, truth)
                r["sec"], r["audio_s"] = sec, len(audio) / S.SR
                rows.setdefault(("shipped*", snr), []).append(r)
        nz, _ = compose_speech_track(60.0, [], snr_db=0.0, rng=rng)
        found = S.detect_words(nz, S.SR, model=shipped)
        noise_only["shipped*"] = {"words": len(found),
                                  "intervals": len(S.pair_intervals(found)[0])}

    results = {f"{m}@{snr:g}dB": summarise(r) for (m, snr), r in rows.items()}
    print(f"\nspeech benchmark: {len(groups)} held-out folds x {n_tracks} tracks x 60 s per "
          f"SNR, pink noise, hit = right word within ±{TOL_S:g} s, "
          f"{'one talker per track' if args.one_talker else 'voices mixed in each track'}")
    print(f"{'method':<19}{'SNR':>5}{'kw':>5}{'prec':>7}{'recall':>7}{'F1':>7}{'|err|ms':>8}"
          f"{'bias ms':>8}{'realstop':>9}{'ivF1':>6}{'xRT':>7}")
    for (m, snr) in sorted(rows, key=lambda k: (k[0], -k[1])):
        s = results[f"{m}@{snr:g}dB"]
        print(f"{m:<19}{snr:>5g}{s['keywords']:>5}{s['precision']:>7.3f}{s['recall']:>7.3f}"
              f"{s['f1']:>7.3f}{(s['median_abs_err_ms'] or -1):>8.0f}"
              f"{(s['median_err_ms'] or 0):>8.0f}{s['real_stop_recall']:>9.2f}"
              f"{s['interval_f1']:>6.2f}{s['x_realtime']:>7.0f}")
    if per_fold:
        print("held-out F1 per fold (test voices): " + "; ".join(
            f"{m}@{snr:g}dB fold{g + 1}={summarise(r)['f1']:.2f}"
            for (m, snr, g), r in sorted(per_fold.items())))
        for g, grp in enumerate(groups):
            print(f"  fold{g + 1}: {', '.join(grp[:2])} + {len(grp) - 2} real speakers")
    for m in methods:
        c: dict[tuple, int] = {}
        for (mm, snr, g), rs in per_fold.items():
            for r in rs if mm == m else []:
                for x in r["confusions"]:
                    c[(snr,) + tuple(x)] = c.get((snr,) + tuple(x), 0) + 1
        top = sorted(c.items(), key=lambda kv: -kv[1])[:12]
        if top:
            print(f"{m} errors (SNR, said, voice, heard as: count): " + "; ".join(
                f"{k[0]:g} {k[1]}/{k[2]}->{k[3]}: {n}" for k, n in top))
    for m in methods:  # per voice: keywords missed / words wrongly reported as a keyword
        pv: dict[str, list[int]] = {}
        for (mm, snr, g), rs in per_fold.items():
            for r in rs if mm == m else []:
                for said, voice, heard in r["confusions"]:
                    pv.setdefault(voice, [0, 0])[0 if heard == "missed" else 1] += 1
        if pv:
            print(f"{m} per voice (missed / false): " + "; ".join(
                f"{v} {a}/{b}" for v, (a, b) in sorted(pv.items(), key=lambda kv: -sum(kv[1]))))
    print("shipped* = the bundled model on all voices/speakers it was trained on (not held "
          "out); classifier/sphinx rows are held out")
    for m, v in noise_only.items():
        print(f"noise only (60 s pink): {m}: {v['words']} words, {v['intervals']} intervals")
    print(f"training: {n_train} tracks per fold, training-only voices "
          f"{'off' if args.no_extra else 'on'}, vtlp ±{args.vtlp:g}, rate ±{args.rate_jitter:g}, "
          f"hidden {args.hidden}, focus share {args.focus_share:g}, lifter {args.lifter}, "
          f"train clips {args.train_clips or 'bundled'}")
    print(f"anchor (20 x rfft 2^20): {anchor_s:.2f} s; classifier training "
          f"{np.mean(t_train) if t_train else 0:.1f} s per fold")
    if args.json:
        out = {"results": results, "noise_only": noise_only, "anchor_s": anchor_s,
               "per_fold": {f"{m}@{snr:g}dB/fold{g + 1}": summarise(r)
                            for (m, snr, g), r in per_fold.items()},
               "train_s_per_fold": float(np.mean(t_train)) if t_train else None,
               "folds": groups, "tracks_per_fold_snr": n_tracks, "train_tracks": n_train,
               "one_talker": args.one_talker,
               "recipe": {"extra_voices": not args.no_extra, "vtlp": args.vtlp,
                          "rate_jitter": args.rate_jitter, "hidden": args.hidden,
                          "focus_share": args.focus_share, "lifter": args.lifter,
                          "train_clips": args.train_clips, "warps": args.warps}}
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
