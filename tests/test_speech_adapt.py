"""Speech: the second pass that adapts to the recording's own talker (DTW between segments)."""

from __future__ import annotations

import numpy as np
import pytest

from demograsp import speech as S
from demograsp.synth.audio import compose_speech_track, voices


def _naive_dtw(a: np.ndarray, b: np.ndarray) -> float:
    acc = np.full((len(a) + 1, len(b) + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            acc[i, j] = np.linalg.norm(a[i - 1] - b[j - 1]) + min(
                acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
    return acc[-1, -1] / (len(a) + len(b))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dtw_distances_match_the_textbook_recursion(seed):
    rng = np.random.default_rng([seed, 20261213])
    n, F = 5, 6
    lens = rng.integers(1, 30, n)
    seqs = np.zeros((n, 30, F), np.float32)
    for k, L in enumerate(lens):
        seqs[k, :L] = rng.random((L, F))
    I, J = np.triu_indices(n, 1)
    d = S.dtw_distances(seqs, lens, I, J, chunk=3)          # chunking must not matter
    ref = [_naive_dtw(seqs[i, :lens[i]], seqs[j, :lens[j]]) for i, j in zip(I, J)]
    np.testing.assert_allclose(d, ref, rtol=1e-5, atol=1e-6)
    # symmetric, and a sequence is at distance 0 from itself
    np.testing.assert_allclose(S.dtw_distances(seqs, lens, J, I), d, rtol=1e-5, atol=1e-6)
    # (float32 cost matrices: a self-distance is ~1e-4, against ~0.1 between sequences)
    np.testing.assert_allclose(S.dtw_distances(seqs, lens, np.arange(n), np.arange(n)), 0,
                               atol=1e-3)


def _one_talker_track(words, voice, snr=20.0, seed=0):
    events = [(0.5 + 1.4 * k, w) for k, w in enumerate(words)]
    audio, truth = compose_speech_track(0.5 + 1.4 * len(words) + 0.5, events, snr_db=snr,
                                        rng=seed, voices=[voice])
    D = S.floor_normalised(audio)
    segs = S.voice_activity(D)
    on = np.array([a * S.HOP / S.SR for a, _ in segs])
    # the segment of each spoken word (the one starting nearest its onset)
    idx = [int(np.argmin(np.abs(on - e["onset_s"]))) for e in truth]
    assert len(set(idx)) == len(words), "the segmenter must separate the words"
    return D, [segs[i] for i in idx]


def test_one_word_twice_is_nearer_than_another_word_of_the_same_talker():
    voice = voices()[0]
    D, segs = _one_talker_track(["start", "stop", "start", "top"], voice, seed=3)
    d = S.keyword_distances(D, segs, [0, 0, 1], [2, 1, 3])
    same, other, similar = d[0], d[1], d[2]
    assert same < other
    assert similar > 0


def test_a_keyword_decision_unlike_the_talkers_others_is_demoted():
    rng = np.random.default_rng()
    voice = voices()[int(rng.integers(len(voices())))]
    words = ["start"] * 4 + ["book"]
    order = rng.permutation(len(words))
    spoken = [words[k] for k in order]
    D, segs = _one_talker_track(spoken, voice, seed=int(rng.integers(1 << 30)))
    classes = np.array(["other", "start", "stop"])
    P = np.tile([0.02, 0.95, 0.03], (len(segs), 1))          # the classifier says: all start
    P2 = S.adapt_to_talker(D, segs, P, classes, ("start", "stop"))
    odd = spoken.index("book")
    assert P2[odd, 1] < 0.7                                  # demoted below the threshold
    keep = [k for k in range(len(spoken)) if k != odd]
    np.testing.assert_array_equal(P2[keep], P[keep])
    assert P[odd, 1] == 0.95                                 # the input is not changed
    # fewer than three decisions of a keyword: no majority, nothing changes
    np.testing.assert_array_equal(
        S.adapt_to_talker(D, segs[:2], P[:2], classes, ("start", "stop")), P[:2])


def test_adapted_detection_gives_no_words_on_noise_and_keeps_a_clean_talkers_words():
    noise, _ = compose_speech_track(20.0, [], snr_db=0.0, rng=np.random.default_rng())
    assert S.detect_words(noise, S.SR, adapt=True) == []
    words = ["start", "stop"] * 3
    events = [(0.6 + 1.5 * k, w) for k, w in enumerate(words)]
    audio, truth = compose_speech_track(10.0, events, snr_db=20.0, rng=5,
                                        voices=[voices()[1]])
    plain = S.detect_words(audio, S.SR)
    adapted = S.detect_words(audio, S.SR, adapt=True)
    assert [w.word for w in adapted] == [w.word for w in plain] == words
    assert max(abs(w.onset_s - e["onset_s"]) for w, e in zip(adapted, truth)) < 0.1


def test_end_window_is_the_words_final_part_and_unknown_windows_are_refused():
    rng = np.random.default_rng()
    D = rng.random((300, S.N_MELS)).astype(np.float32) * 30
    segs = [(20, 90), (150, 200)]
    X, lens = S.segment_sequences(D, segs, window="end")
    pre, post = S.ADAPT_END
    np.testing.assert_array_equal(lens, [pre + post] * 2)
    np.testing.assert_allclose(X[1, :pre + post], D[200 - pre:200 + post] / 10, rtol=1e-6)
    with pytest.raises(S.ConfigError, match="window"):
        S.segment_sequences(D, segs, window="middle")
