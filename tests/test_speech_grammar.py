"""The start/stop grammar decoder (`speech.decode_grammar`): with no penalty it is the
per-utterance rule; with one it drops weak keywords that break the alternation, takes weak
ones that mend it, keeps confident breaks, and says what it changed."""

from __future__ import annotations

import numpy as np
import pytest

from demograsp import speech as S

CLASSES = ["other", "start", "stop", "stark", "stock"]
SEG = int(0.4 * S.SR / S.HOP)          # a 0.4 s segment
GAP = int(1.5 * S.SR / S.HOP)          # utterances 1.5 s apart


def _segs(n: int) -> list[tuple[int, int]]:
    return [(i * GAP, i * GAP + SEG) for i in range(n)]


def _probs(rows: list[dict]) -> np.ndarray:
    """One probability row per segment from {class: p}, the rest spread over 'other'."""
    P = np.zeros((len(rows), len(CLASSES)))
    for i, r in enumerate(rows):
        for c, p in r.items():
            P[i, CLASSES.index(c)] = p
        P[i, 0] += 1.0 - P[i].sum()
    return P


def _per_utterance(segs, P, threshold):
    out = []
    for (a, b), p in zip(segs, P):
        k = int(np.argmax(p))
        if CLASSES[k] in ("start", "stop") and p[k] >= threshold:
            out.append((CLASSES[k], a))
    return out


@pytest.mark.parametrize("seed", range(20))
def test_no_penalty_is_the_per_utterance_rule(seed):
    rng = np.random.default_rng()
    n = int(rng.integers(1, 30))
    P = rng.dirichlet(np.full(len(CLASSES), 0.4), size=n)
    thr = float(rng.uniform(0.5, 0.8))
    segs = _segs(n)
    got = S.decode_grammar(segs, P, CLASSES, ("start", "stop"), threshold=thr, penalty=0.0,
                           pair_bonus=0.0)
    want = _per_utterance(segs, P, thr)
    assert [(w.word, round(w.onset_s * S.SR / S.HOP)) for w in got] == want


def test_a_weak_false_start_before_the_real_one_is_dropped_and_said():
    # "stark" heard as start (0.62), then the real start (0.97), then stop (0.95)
    P = _probs([{"start": 0.62, "stark": 0.3}, {"start": 0.97}, {"stop": 0.95}])
    notes: list[str] = []
    got = S.decode_grammar(_segs(3), P, CLASSES, ("start", "stop"), threshold=0.5,
                           penalty=2.0, notes=notes)
    assert [w.word for w in got] == ["start", "stop"]
    assert got[0].onset_s == pytest.approx(GAP * S.HOP / S.SR)
    assert len(notes) == 1 and "0.00 s" in notes[0] and "other word" in notes[0]


def test_a_weak_stop_that_closes_an_open_start_is_taken():
    # start, a real stop heard at 0.3 (below threshold), the next start
    P = _probs([{"start": 0.95}, {"stop": 0.3, "stock": 0.4}, {"start": 0.9},
                {"stop": 0.9}])
    notes: list[str] = []
    got = S.decode_grammar(_segs(4), P, CLASSES, ("start", "stop"), threshold=0.5,
                           penalty=2.0, notes=notes)
    assert [w.word for w in got] == ["start", "stop", "start", "stop"]
    assert got[1].score == pytest.approx(0.3)
    assert len(notes) == 1 and "'stop'" in notes[0]
    intervals, warnings = S.pair_intervals(got)
    assert len(intervals) == 2 and not warnings


def test_a_keyword_below_the_floor_is_never_taken():
    # a stop at 0.12 mends the grammar (worth it at penalty 2.5) unless under the floor
    P = _probs([{"start": 0.95}, {"stop": 0.12}, {"start": 0.9}, {"stop": 0.9}])
    kw = dict(threshold=0.5, penalty=2.5)
    taken = S.decode_grammar(_segs(4), P, CLASSES, ("start", "stop"), floor=0.1, **kw)
    assert [w.word for w in taken] == ["start", "stop", "start", "stop"]
    got = S.decode_grammar(_segs(4), P, CLASSES, ("start", "stop"), floor=0.15, **kw)
    assert all(w.score > 0.15 for w in got) and len(got) < 4


def test_confident_breaks_are_kept_for_pairing_to_report():
    # a demonstrator who restarts: start, start, stop, all confident; then a lone stop
    P = _probs([{"start": 0.97}, {"start": 0.96}, {"stop": 0.95}, {"stop": 0.97}])
    got = S.decode_grammar(_segs(4), P, CLASSES, ("start", "stop"), threshold=0.5,
                           penalty=2.0)
    assert [w.word for w in got] == ["start", "start", "stop", "stop"]
    intervals, warnings = S.pair_intervals(got)
    assert len(intervals) == 1 and len(warnings) == 2


def test_weak_words_alone_make_no_demonstration():
    # nothing above threshold: without the pair bonus nothing is taken; with it, only a
    # start-stop pair whose log-odds and bonus sum above zero
    rng = np.random.default_rng()
    n = 12
    rows = [{"start": float(rng.uniform(0.1, 0.45))} if i % 2 == 0 else
            {"stop": float(rng.uniform(0.1, 0.45))} for i in range(n)]
    P = _probs(rows)
    got = S.decode_grammar(_segs(n), P, CLASSES, ("start", "stop"), threshold=0.5,
                           penalty=3.0, pair_bonus=0.0)
    assert got == []
    got = S.decode_grammar(_segs(n), P, CLASSES, ("start", "stop"), threshold=0.5,
                           penalty=3.0, pair_bonus=1.0)
    logit = lambda p: np.log(p / (1 - p))          # noqa: E731
    intervals, warnings = S.pair_intervals(got)
    assert not warnings and len(intervals) == len(got) // 2
    for iv in intervals:
        assert logit(iv.start_score) + logit(iv.stop_score) + 1.0 > 0
    assert S.decode_grammar([], np.zeros((0, len(CLASSES))), CLASSES, ("start", "stop")) == []


def test_segments_of_one_word_are_one_utterance_with_the_first_onset():
    # "st" + "op" split at the closure 0.3 s apart: one stop, onset at the first part
    segs = [(0, SEG), (GAP, GAP + 10), (GAP + 30, GAP + 50)]
    P = _probs([{"start": 0.9}, {"stop": 0.55}, {"stop": 0.8}])
    got = S.decode_grammar(segs, P, CLASSES, ("start", "stop"), threshold=0.5, penalty=2.0)
    assert [w.word for w in got] == ["start", "stop"]
    assert got[1].onset_s == pytest.approx(GAP * S.HOP / S.SR)
    assert got[1].offset_s == pytest.approx((GAP + 50) * S.HOP / S.SR)
    assert got[1].score == pytest.approx(0.8)


def test_a_weak_start_and_stop_pair_is_taken_with_the_pair_bonus():
    # a start at 0.53 and its stop heard at 0.29 (as "stock" at 0.5): log-odds 0.12 - 0.90
    P = _probs([{"start": 0.53}, {"stop": 0.29, "stock": 0.5}])
    alone = S.decode_grammar(_segs(2), P, CLASSES, ("start", "stop"), threshold=0.5,
                             penalty=2.0, pair_bonus=0.0)
    assert alone == []
    notes: list[str] = []
    got = S.decode_grammar(_segs(2), P, CLASSES, ("start", "stop"), threshold=0.5,
                           penalty=2.0, pair_bonus=1.0, notes=notes)
    assert [w.word for w in got] == ["start", "stop"] and len(notes) == 1


@pytest.mark.parametrize("seed", [11, 12])
def test_segment_cli_notes_each_word_the_grammar_heard_differently(tmp_path, capsys, seed):
    """Real audio at 5 dB: the words with and without the grammar differ exactly where the
    grammar printed a note."""
    from demograsp.cli import main as cli_main
    from demograsp.io import read_csv, write_wav
    from demograsp.synth.audio import compose_speech_track

    ev = [(1.0, "stark"), (2.6, "start"), (6.0, "stop"), (8.0, "top"), (10.0, "start"),
          (14.0, "stop"), (16.0, "star")]
    x, _ = compose_speech_track(18.0, ev, snr_db=5.0, rng=seed)
    wav = tmp_path / "a.wav"
    write_wav(wav, x, 16000)
    words = {}
    for g in ("2", "0"):
        assert cli_main(["segment", str(wav), "--out", str(tmp_path / f"iv{g}.csv"),
                         "--grammar", g, "--words-out", str(tmp_path / f"w{g}.csv")]) == 0
        err = capsys.readouterr().err
        w = read_csv(tmp_path / f"w{g}.csv")
        words[g] = {(str(a), round(float(t), 2)) for a, t in zip(w["word"], w["onset_s"])}
        notes = [ln for ln in err.splitlines() if ln.startswith("note:")]
        if g == "0":
            assert notes == []
        else:
            noted = [float(ln.split(": ")[2].split(" s")[0]) for ln in notes]
    changed = sorted({t for _, t in words["2"] ^ words["0"]})
    assert len(changed) == len(noted)
    assert np.allclose(changed, sorted(noted), atol=0.3)


@pytest.mark.parametrize("bad", [{"penalty": -1.0}, {"pair_bonus": -0.5}, {"floor": 1.0}])
def test_meaningless_grammar_settings_are_refused(bad):
    from demograsp.errors import ConfigError

    P = _probs([{"start": 0.9}, {"stop": 0.9}])
    with pytest.raises(ConfigError, match="start/stop grammar"):
        S.decode_grammar(_segs(2), P, CLASSES, ("start", "stop"), **bad)
