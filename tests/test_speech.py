"""Speech: the studio's speech track, keyword detection, start/stop pairing, the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from demograsp import speech as S
from demograsp.cli import main as cli_main
from demograsp.errors import DemograspError
from demograsp.io import read_csv, write_wav
from demograsp.synth.audio import (active_bounds, bundled_clips, compose_speech_track,
                                   distractor_words, voices)

REAL = Path(__file__).parent / "data" / "speech_commands"


def _active_rms(x, events, sr):
    m = np.zeros(len(x), bool)
    for e in events:
        m[int(e["onset_s"] * sr):int(e["offset_s"] * sr)] = True
    return np.sqrt(np.mean(np.asarray(x, float)[m] ** 2))


# ------------------------------------------------------------------ compose_speech_track

def test_bundled_clips_cover_keywords_and_similar_distractors():
    clips = bundled_clips()
    assert len(voices()) >= 6
    for v in voices():
        assert (v, "start") in clips and (v, "stop") in clips
    d = distractor_words()
    assert {"star", "top", "stark"} <= set(d) and not {"start", "stop"} & set(d)
    size = sum(p.stat().st_size for p in (Path(S.__file__).parent / "data" / "speech" /
                                          "clips").glob("*.wav"))
    assert size < 2_000_000


def test_training_only_voices_are_many_and_not_studio_voices():
    tc = S.training_clips()
    tv = {v for v, _ in tc}
    assert len(tv) >= 60 and not tv & set(voices())
    for w in ("start", "stop", "star", "top", "stark", "stock", "step"):
        assert sum(1 for _, ww in tc if ww == w) == len(tv)
    lengths = np.array([len(x) for x in tc.values()]) / 16000
    assert 0.1 < lengths.min() and lengths.max() < 2.0
    assert all(x.dtype == np.float32 and 0.5 < np.abs(x).max() <= 1.0 for x in tc.values())
    data = Path(S.__file__).parent / "data" / "speech"
    total = sum(p.stat().st_size for p in data.rglob("*") if p.suffix in (".wav", ".npz"))
    assert total < 6_000_000
    # the studio still speaks with its own voices only
    _, ev = compose_speech_track(8.0, [(0.5 + i, "start") for i in range(7)], rng=1)
    assert {e["voice"] for e in ev} <= set(voices())


def test_training_clips_load_from_xz_and_plain_mulaw_alike(tmp_path):
    import lzma

    rng = np.random.default_rng()
    lengths = rng.integers(2000, 6000, 3)
    codes = rng.integers(-127, 128, int(lengths.sum())).astype(np.int8)
    meta = dict(voices=np.array(["xv-a-d1", "xv-a-d1", "xv-b-d1"]),
                words=np.array(["start", "stop", "start"]), lengths=lengths)
    np.savez_compressed(tmp_path / "plain.npz", mulaw=codes, **meta)
    np.savez_compressed(tmp_path / "xz.npz", **meta, mulaw_xz=np.frombuffer(
        lzma.compress(codes.tobytes()), np.uint8))
    a = S.training_clips(tmp_path / "plain.npz")
    b = S.training_clips(tmp_path / "xz.npz")
    assert set(a) == {("xv-a-d1", "start"), ("xv-a-d1", "stop"), ("xv-b-d1", "start")}
    assert all(np.array_equal(a[k], b[k]) and len(a[k]) == n for k, n in zip(a, lengths))
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(DemograspError, match="bad.npz"):
        S.training_clips(tmp_path / "bad.npz")


def _vowel(f0: float, rng: np.random.Generator, sr: int = 16000) -> np.ndarray:
    """1 s of a voiced vowel (pulse train at f0 through three formant resonators) in the
    middle of 3 s of faint noise."""
    from scipy.signal import lfilter

    x = np.zeros(sr)
    x[::int(sr / f0)] = 1.0
    for f, bw in ((700 * rng.uniform(0.9, 1.1), 110), (1200, 120), (2600, 160)):
        r, th = np.exp(-np.pi * bw / sr), 2 * np.pi * f / sr
        x = lfilter([1.0], [1.0, -2 * r * np.cos(th), r * r], x)
    out = rng.standard_normal(3 * sr) * 1e-3
    out[sr:2 * sr] += x / np.abs(x).max() * 0.3
    return out.astype(np.float32)


def test_cepstral_lifter_makes_features_less_dependent_on_the_talkers_pitch():
    rng = np.random.default_rng()
    f0 = rng.uniform(85, 125)
    seed = int(rng.integers(1 << 30))
    low, high = (_vowel(f, np.random.default_rng(seed)) for f in (f0, 2.1 * f0))
    gaps = {}
    for lifter in (0, 16):
        a, b = (S.floor_normalised(x, lifter=lifter)[120:180].mean(axis=0) for x in (low, high))
        assert a.shape == (S.N_MELS,) and a.max() > 20  # the vowel stands out of the floor
        d = a - b
        gaps[lifter] = float(np.abs(d - d.mean()).mean())
    assert gaps[16] < 0.8 * gaps[0]


def test_vocal_tract_warp_moves_a_tone_to_the_band_of_a_higher_tone():
    rng = np.random.default_rng()
    sr, warp = 16000, float(rng.uniform(1.05, 1.15))
    f = float(rng.uniform(500, 3000))
    t = np.arange(sr // 2) / sr
    warped = S.log_mel(np.sin(2 * np.pi * f * t), warp=warp).mean(axis=0)
    higher = S.log_mel(np.sin(2 * np.pi * f * warp * t)).mean(axis=0)
    plain = S.log_mel(np.sin(2 * np.pi * f * t)).mean(axis=0)
    assert np.argmax(warped) == np.argmax(higher)
    assert np.argmax(warped) >= np.argmax(plain)


@pytest.mark.parametrize("snr", [20.0, 10.0, 5.0])
def test_track_has_requested_snr_onsets_and_no_digital_zeros(snr):
    seed = int(np.random.default_rng().integers(1 << 30))
    events = [(1.0, "start"), (4.2, "stop"), (6.5, "star"), (8.0, "bottle")]
    clean, ev0 = compose_speech_track(10.0, events, snr_db=None, rng=seed)
    noisy, ev1 = compose_speech_track(10.0, events, snr_db=snr, rng=seed)
    assert noisy.dtype == np.float32 and noisy.shape == (160000,)
    assert ev0 == ev1 and [e["word"] for e in ev1] == [w for _, w in events]
    for (t, _), e in zip(events, ev1):
        assert abs(e["onset_s"] - t) < 1e-3 and 0.1 < e["offset_s"] - e["onset_s"] < 1.2
        assert e["voice"] in voices()
    # both tracks may have been scaled to a 0.99 peak, each by its own gain: fit the gain of
    # the speech inside the noisy track before taking the noise out
    c = clean.astype(float)
    g = float(np.dot(noisy.astype(float), c) / np.dot(c, c))
    noise = noisy.astype(float) - g * c
    measured = 20 * np.log10(g * _active_rms(clean, ev1, 16000) / np.sqrt(np.mean(noise ** 2)))
    # measured here: +0.4..+0.6 dB above the request over 60 seeds (the composer's speech
    # level comes out ~6 % below this active-RMS estimate); 1 dB still catches a wrong scale
    assert abs(measured - snr) < 1.0, (seed, measured)
    assert np.count_nonzero(clean == 0) < 10 and np.count_nonzero(noisy == 0) < 10
    assert np.abs(noisy).max() <= 1.0


def test_track_is_deterministic_resamples_and_rejects_unknown_words():
    a, _ = compose_speech_track(3.0, [(0.5, "go")], rng=np.random.default_rng(3))
    b, _ = compose_speech_track(3.0, [(0.5, "go")], rng=np.random.default_rng(3))
    assert np.array_equal(a, b)
    c, ev = compose_speech_track(3.0, [(0.5, "go")], rng=3, sr=22050, noise="babble")
    assert c.shape == (66150,) and abs(ev[0]["onset_s"] - 0.5) < 1e-3
    with pytest.raises(DemograspError, match="no clip for word"):
        compose_speech_track(3.0, [(0.5, "banana")], rng=0)
    with pytest.raises(DemograspError, match="no clips for voices"):
        compose_speech_track(3.0, [(0.5, "go")], rng=0, voices=["nobody"])


def test_active_bounds_finds_a_tone_inside_silence():
    sr = 16000
    x = np.zeros(sr)
    x[4000:9000] = np.sin(np.arange(5000) * 0.3)
    a, b = active_bounds(x, sr)
    assert abs(a - 4000) <= 160 and abs(b - 9000) <= 160


# ------------------------------------------------------------------ segmentation + detection

def test_voice_activity_marks_each_word_at_10db():
    events = [(0.7 + 1.6 * i, w) for i, w in enumerate(["start", "book", "stop", "okay",
                                                         "top", "start"])]
    audio, truth = compose_speech_track(11.0, events, snr_db=10.0, rng=5)
    segs = S.voice_activity(S.floor_normalised(audio))
    assert len(segs) == len(truth)
    for (a, _), e in zip(segs, truth):
        assert abs(a * S.HOP / S.SR - e["onset_s"]) < 0.1


def test_noise_only_gives_no_words_no_intervals(tmp_path):
    rng = np.random.default_rng()
    for snr in (0.0, 20.0):
        nz, _ = compose_speech_track(30.0, [], snr_db=snr, rng=rng)
        assert S.detect_words(nz, 16000) == []
    write_wav(tmp_path / "noise.wav", nz, 16000)
    assert S.segment_file(tmp_path / "noise.wav") == ([], [])
    write_wav(tmp_path / "empty.wav", np.zeros(0), 16000)
    iv, warn = S.segment_file(tmp_path / "empty.wav")
    assert iv == [] and warn


def _demo_track(seed, snr, voices=None):
    ev, t = [], 0.8
    rng = np.random.default_rng(seed)
    for k in range(4):
        ev += [(t, ("star", "stark", "top", "okay")[k]), (t + 1.6, "start"), (t + 6.0, "stop")]
        t += 8.0 + rng.uniform(0, 1)
    return compose_speech_track(t + 1.0, ev, snr_db=snr, rng=seed, voices=voices)


def test_detects_start_stop_in_a_studio_track_and_pairs_them():
    audio, truth = _demo_track(7, 20.0)
    found = S.detect_words(audio, 16000)
    true_kw = [e for e in truth if e["word"] in ("start", "stop")]
    assert [w.word for w in found] == [e["word"] for e in true_kw]
    err = np.array([w.onset_s - e["onset_s"] for w, e in zip(found, true_kw)])
    assert np.median(np.abs(err)) < 0.1
    iv, warn = S.pair_intervals(found)
    assert len(iv) == 4 and warn == []
    assert all(0 < i.start_score <= 1 and 0 < i.stop_score <= 1 for i in iv)


def test_any_input_rate_and_stereo_give_the_same_words():
    from scipy.signal import resample_poly

    audio, _ = _demo_track(11, 20.0)
    ref = S.detect_words(audio, 16000)
    x441 = resample_poly(audio, 441, 160).astype(np.float32)
    stereo = np.stack([x441, x441], axis=1)
    got = S.detect_words(stereo, 44100)
    assert [w.word for w in got] == [w.word for w in ref]
    assert np.allclose([w.onset_s for w in got], [w.onset_s for w in ref], atol=0.03)


@pytest.mark.skipif(not REAL.is_dir(), reason="tests/data/speech_commands missing")
def test_real_recorded_stop_clips_are_found_in_moderate_noise():
    """Real people (Speech Commands). The shipped model has heard these speakers (other noise,
    rates and gains); the held-out score per speaker is in benchmarks/bench_speech.py."""
    real = S.load_word_clips(REAL, prefix="sc-")
    stops = sorted(v for v, w in real if w == "stop")
    assert len(stops) == 10
    ev = [(1.0 + 2.0 * i, "stop") for i in range(len(stops))]
    lib = {k: v for k, v in real.items() if k[1] == "stop"}
    audio, truth = compose_speech_track(2.0 * len(stops) + 1.0, ev, snr_db=20.0, rng=2,
                                        clips=lib)
    # ten stops in a row: the classifier's hearing, without the start/stop grammar
    found = [w for w in S.detect_words(audio, 16000, grammar=None) if w.word == "stop"]
    hits = sum(any(abs(w.onset_s - e["onset_s"]) < 0.25 for w in found) for e in truth)
    assert hits >= 8
    assert len(found) <= len(truth)


def test_unknown_words_need_a_model_that_knows_them():
    audio, _ = _demo_track(1, 20.0)
    with pytest.raises(DemograspError, match="train one"):
        S.detect_words(audio, 16000, words=("begin", "end"))
    with pytest.raises(DemograspError, match="unknown speech method"):
        S.detect_words(audio, 16000, method="magic")


def test_sphinx_backend_runs_offline_on_clean_speech():
    """The pocketsphinx grammar back-end (no training): most keywords of the flite voices in
    clean speech, at the right time, and no keyword made up from a distractor."""
    hits = wrong = 0
    for k, v in enumerate(["flite-rms", "flite-slt", "flite-awb", "flite-kal16"]):
        ev = [(0.8, "start"), (2.6, "book"), (4.2, "stop"), (6.0, "okay")]
        audio, truth = compose_speech_track(7.5, ev, snr_db=None, rng=k, voices=[v])
        found = S.detect_words(audio, 16000, method="sphinx")
        for w in found:
            ok = any(e["word"] == w.word and abs(e["onset_s"] - w.onset_s) < 0.1
                     for e in truth)
            hits += ok
            wrong += not ok
    assert hits >= 6 and wrong == 0


# ------------------------------------------------------------------ classifier

def test_keyword_classifier_fit_predict_save_load(tmp_path):
    rng = np.random.default_rng()
    X = np.concatenate([rng.normal(0, 1, (60, 5)), rng.normal(3, 1, (60, 5)),
                        rng.normal(-3, 1, (60, 5))])
    y = np.array(["other"] * 60 + ["start"] * 60 + ["stop"] * 60)
    m = S.KeywordClassifier(hidden=(16,), max_iter=500, lifter=16).fit(X, y)
    assert (m.predict(X) == y).mean() > 0.9
    m.save(tmp_path / "m.npz")
    m2 = S.KeywordClassifier.load(tmp_path / "m.npz")
    assert m2.lifter == 16  # the front end travels with the weights
    assert np.allclose(m2.predict_proba(X), m.predict_proba(X), atol=5e-3)
    with pytest.raises(DemograspError, match="not found"):
        S.KeywordClassifier.load(tmp_path / "missing.npz")


def test_training_set_labels_follow_the_truth():
    X, y = S.make_training_set(4, seed=1, track_s=8.0)
    assert X.shape[0] == y.shape[0] and X.shape[1] == S.segment_features(
        np.zeros((200, S.N_MELS)), [(10, 50)]).shape[1]
    assert {"start", "stop"} <= set(y) and np.isfinite(X).all()


# ------------------------------------------------------------------ pairing

def W(word, t, score=0.9):
    return S.Word(word, t, t + 0.4, score)


def test_pairing_rules_warn_and_never_invent():
    words = [W("stop", 0.5), W("start", 1.0), W("start", 3.0), W("stop", 6.0),
             W("start", 10.0), W("stop", 10.2), W("start", 20.0), W("stop", 95.0),
             W("start", 100.0)]
    iv, warn = S.pair_intervals(words, min_s=0.5, max_s=60.0)
    assert iv == [S.Interval(3.0, 6.0, 0.9, 0.9)]
    text = "\n".join(warn)
    assert "without an open" in text and "repeated" in text and "shorter" in text
    assert "longer" in text and "never closed" in text and len(warn) == 5


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["start", "stop"]),
                          st.floats(0, 300, allow_nan=False)), max_size=30),
       st.floats(0.1, 5), st.floats(5, 100))
def test_pairing_property(seq, min_s, max_s):
    words = [W(w, t) for w, t in seq]
    iv, warn = S.pair_intervals(words, min_s, max_s)
    starts = sorted(w.onset_s for w in words if w.word == "start")
    stops = sorted(w.onset_s for w in words if w.word == "stop")
    for i in iv:
        assert i.start_s in starts and i.stop_s in stops
        assert min_s <= i.stop_s - i.start_s <= max_s
        # no other keyword lies inside a demonstration
        assert not any(i.start_s < w.onset_s < i.stop_s for w in words)
    assert len(iv) <= min(len(starts), len(stops))
    # every word is either used in an interval or accounted for by a warning
    assert 2 * len(iv) + len(warn) >= len(words) - len(warn)
    if not words:
        assert iv == [] and warn == []


# ------------------------------------------------------------------ CLI

def test_segment_cli_writes_intervals_and_warns(tmp_path, capsys):
    audio, truth = _demo_track(3, 20.0)
    # drop the last stop: its start must be reported, not paired
    wav = tmp_path / "a.wav"
    cut = int((truth[-1]["onset_s"] - 0.3) * 16000)
    write_wav(wav, audio[:cut], 16000)
    rc = cli_main(["segment", str(wav), "--out", str(tmp_path / "iv.csv"),
                   "--words-out", str(tmp_path / "w.csv")])
    assert rc == 0
    t = read_csv(tmp_path / "iv.csv", required=("start_s", "stop_s", "start_score",
                                                 "stop_score"))
    starts = [e["onset_s"] for e in truth if e["word"] == "start"]
    assert len(t["start_s"]) == 3
    assert np.allclose(t["start_s"], starts[:3], atol=0.15)
    err = capsys.readouterr().err
    assert "never closed" in err
    assert len(read_csv(tmp_path / "w.csv")["word"]) == 7


def test_segment_cli_errors_are_one_line_exit_2(tmp_path, capsys):
    rc = cli_main(["segment", str(tmp_path / "missing.wav"), "--out", str(tmp_path / "x.csv")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert "missing.wav" in err and len(err.splitlines()) == 1
    (tmp_path / "bad.wav").write_text("not audio")
    assert cli_main(["segment", str(tmp_path / "bad.wav")]) == 2


def test_benchmark_folds_keep_held_out_voices_and_their_variants_out_of_training():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "bench_speech", Path(__file__).parents[1] / "benchmarks" / "bench_speech.py")
    B = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(B)
    real = S.load_word_clips(REAL, prefix="sc-") if REAL.is_dir() else {}
    every = set(voices()) | {v for v, _ in S.training_clips()} | {v for v, _ in real}
    for test in B.folds(real):
        train = set(B.train_voices_for(test, every))
        assert train and not train & set(test)
        banned = set().union(*(B.voice_tags(v) for v in test))
        assert all(not B.voice_tags(v) & banned for v in train)
        # kal and kal16 are one diphone voice; a Scottish test voice bans every Scottish one
        if "flite-kal16" in test:
            assert not any(v.startswith(("xf-kal", "xv-kal")) for v in train)
        if "flite-slt" in test:  # festival's slt HTS voice is flite's slt speaker
            assert not any(v.startswith(("xf-slt", "xv-slt")) for v in train)
        if "espeak-en-scotland-m1" in test:
            assert not any("scotland" in v or "+m1-" in v for v in train)


def test_channel_eq_moves_speech_by_the_gain_and_leaves_the_floor():
    """Fresh random energies: no gain is the identity; what is at or below the noise floor
    stays; well above it (speech dominates) the energy moves by the gain; the random channel
    is smooth and within its range."""
    rng = np.random.default_rng()
    D = rng.uniform(-5.0, 60.0, size=(50, S.N_MELS)).astype(np.float32)
    assert np.allclose(S.channel_eq(D, np.zeros(S.N_MELS)), D, atol=1e-4)
    g = S.random_channel(rng, 6.0)
    # tilt + two cosines: at most 6 + 3 + 3 dB, and 0.31 + 0.48 + 0.97 dB from band to band
    assert np.abs(g).max() <= 12.0 and np.abs(np.diff(g)).max() <= 1.77
    out = S.channel_eq(D, g)
    assert np.array_equal(out[D <= 0], D[D <= 0])
    hi = D > 45          # speech 30 000 x the noise: even 12 dB down it still dominates
    assert np.allclose((out - D)[hi], np.broadcast_to(g, D.shape)[hi], atol=0.02)
    up = np.broadcast_to(g > 0, D.shape) & (D > 0)
    assert np.all(out[up] >= D[up] - 1e-4)
