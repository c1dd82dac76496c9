"""Speech: the convolutional keyword network's numpy inference (no torch here), its npz
format, its input windows, and model-kind dispatch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from demograsp import speech as S
from demograsp.errors import DemograspError

REAL = Path(__file__).parent / "data" / "speech_commands"


def _conv_explicit(x, W, b):
    """'Same' cross-correlation as explicit sums over the kernel (the reference)."""
    n, C, H, Wd = x.shape
    O, _, kh, kw = W.shape
    xp = np.pad(x, ((0, 0), (0, 0), (kh // 2, kh // 2), (kw // 2, kw // 2)))
    y = np.zeros((n, O, H, Wd))
    for i in range(kh):
        for j in range(kw):
            for c in range(C):
                y += W[None, :, c, i, j, None, None] * xp[:, c, None, i:i + H, j:j + Wd]
    return y + b[None, :, None, None]


def _pool_explicit(x, ph, pw):
    n, C, H, W = x.shape
    out = np.full((n, C, H // ph, W // pw), -np.inf)
    for i in range(ph):
        for j in range(pw):
            out = np.maximum(out, x[:, :, i:(H // ph) * ph:ph, j:(W // pw) * pw:pw])
    return out


def _tiny_net(rng, T=9, F=7, classes=("other", "start", "stop")):
    c1, c2, hid = 3, 4, 5
    flat = c2 * (T // 2 // 2) * (F // 2 // 2)
    net = {"conv": [(rng.normal(0, 0.5, (c1, 1, 3, 3)), rng.normal(0, 0.1, c1), (2, 2)),
                    (rng.normal(0, 0.5, (c2, c1, 3, 3)), rng.normal(0, 0.1, c2), (2, 2))],
           "dense": [(rng.normal(0, 0.5, (flat + 2, hid)), rng.normal(0, 0.1, hid)),
                     (rng.normal(0, 0.5, (hid, len(classes))), rng.normal(0, 0.1, len(classes)))]}
    return S.ConvKeywordClassifier.from_arrays(classes, [net], (T, F), 2), net


def test_vectorised_conv_and_pool_equal_explicit_sums():
    rng = np.random.default_rng()
    x = rng.normal(size=(3, 2, 7, 6)).astype(np.float32)
    W = rng.normal(size=(4, 2, 3, 3)).astype(np.float32)
    b = rng.normal(size=4).astype(np.float32)
    assert np.allclose(S._conv2d(x, W, b), _conv_explicit(x, W, b), atol=1e-4)
    assert np.allclose(S._maxpool(x, 2, 2), _pool_explicit(x, 2, 2))   # odd sizes floor


def test_conv_classifier_probabilities_equal_a_hand_computed_forward_pass():
    rng = np.random.default_rng()
    T, F = 9, 7
    m, net = _tiny_net(rng, T, F)
    X = rng.normal(size=(4, T * F + 2)).astype(np.float32)
    h = X[:, :T * F].reshape(4, 1, T, F).astype(np.float64)
    for W, b, (ph, pw) in net["conv"]:
        h = _pool_explicit(np.maximum(_conv_explicit(h, W, b), 0), ph, pw)
    h = np.concatenate([h.reshape(4, -1), X[:, T * F:]], axis=1)
    (W1, b1), (W2, b2) = net["dense"]
    z = np.maximum(h @ W1 + b1, 0) @ W2 + b2
    p = np.exp(z - z.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    assert np.allclose(m.predict_proba(X), p, atol=1e-4)
    assert list(m.predict(X)) == list(np.array(m.classes_)[p.argmax(1)])
    with pytest.raises(DemograspError, match="expects"):
        m.predict_proba(X[:, :-1])


def test_conv_model_save_load_round_trip_and_kind_dispatch(tmp_path):
    rng = np.random.default_rng()
    m, _ = _tiny_net(rng)
    m.nets_.append(_tiny_net(rng)[0].nets_[0])         # an ensemble of two
    X = rng.normal(size=(5, 9 * 7 + 2)).astype(np.float32)
    m.save(tmp_path / "conv.npz")
    with np.load(tmp_path / "conv.npz", allow_pickle=False) as z:  # arrays only, no pickle
        assert str(z["kind"]) == "conv"
    for load in (S.load_keyword_model, S.ConvKeywordClassifier.load):
        m2 = load(tmp_path / "conv.npz")
        assert isinstance(m2, S.ConvKeywordClassifier) and len(m2.nets_) == 2
        # dense weights are stored as float16 (half the file)
        assert np.allclose(m2.predict_proba(X), m.predict_proba(X), atol=5e-3)
        assert list(m2.classes_) == list(m.classes_)
    mlp = S.KeywordClassifier(hidden=(4,), max_iter=50).fit(rng.normal(size=(30, 3)),
                                                            np.array(["a", "b"] * 15))
    mlp.save(tmp_path / "mlp.npz")
    assert isinstance(S.load_keyword_model(tmp_path / "mlp.npz"), S.KeywordClassifier)
    with pytest.raises(DemograspError, match="not a keyword model"):
        S.ConvKeywordClassifier.load(tmp_path / "mlp.npz")
    with pytest.raises(DemograspError, match="not a keyword model"):
        S.KeywordClassifier.load(tmp_path / "conv.npz")
    with pytest.raises(DemograspError, match="not found"):
        S.load_keyword_model(tmp_path / "missing.npz")


def test_segment_windows_are_the_20ms_pooled_onset_and_end_windows():
    rng = np.random.default_rng()
    D = rng.uniform(-5, 45, (400, S.N_MELS)).astype(np.float32)
    segs = [(50, 120), (200, 230)]
    X = S.segment_windows(D, segs)
    assert X.shape == (2, S.CONV_T * S.N_MELS + 2)
    img = X[:, :-2].reshape(2, S.CONV_T, S.N_MELS) * 10
    Dc = np.clip(D, 0, 40)
    a, b = segs[0]
    # first column: mean of frames a-5, a-4; a column of the end window: frames b-24, b-23
    assert np.allclose(img[0, 0], Dc[a - 5:a - 3].mean(0), atol=1e-4)
    n_on = (S.FEAT_PRE + S.FEAT_LEN) // S.CONV_TPOOL
    assert np.all(img[0, n_on:n_on + 2] == 0)
    assert np.allclose(img[0, n_on + 2], Dc[b - S.END_PRE:b - S.END_PRE + 2].mean(0), atol=1e-4)
    # frames more than FEAT_TAIL after the second (short) segment's end are masked
    a, b = segs[1]
    late = (b - a + S.FEAT_TAIL + S.FEAT_PRE) // S.CONV_TPOOL + 1
    assert np.all(img[1, late:n_on] == 0) and np.any(img[1, :late] > 0)
    assert np.isclose(X[1, -2], (b - a) / 100)
    assert np.isclose(X[1, -1], Dc[a - S.FEAT_PRE:b + S.FEAT_TAIL + 1].max() / 10)
    assert S.segment_windows(D, []).shape == (0, S.CONV_T * S.N_MELS + 2)
    Xt, yt = S.make_training_set(3, seed=2, track_s=8.0, features="windows")
    assert Xt.shape[1] == X.shape[1] and len(Xt) == len(yt) and np.isfinite(Xt).all()
    with pytest.raises(DemograspError, match="unknown features"):
        S.make_training_set(1, features="mfcc")


def test_end_window_from_other_energies_leaves_the_onset_window_alone():
    """segment_windows(D_end=): the end window's columns come from D_end, the rest from D."""
    rng = np.random.default_rng()
    D = rng.uniform(-5, 45, (300, S.N_MELS)).astype(np.float32)
    D_end = rng.uniform(-5, 45, D.shape).astype(np.float32)
    segs = [(40, 110), (150, 200)]
    n_on = (S.FEAT_PRE + S.FEAT_LEN) // S.CONV_TPOOL
    X, Xe, Xo = (S.segment_windows(D, segs), S.segment_windows(D, segs, D_end),
                 S.segment_windows(D_end, segs))
    img = lambda A: A[:, :-2].reshape(len(segs), S.CONV_T, S.N_MELS)   # noqa: E731
    assert np.array_equal(img(Xe)[:, :n_on + 2], img(X)[:, :n_on + 2])
    assert np.array_equal(img(Xe)[:, n_on + 2:], img(Xo)[:, n_on + 2:])
    assert np.array_equal(Xe[:, -2:], X[:, -2:])                         # duration, peak
    assert not np.array_equal(Xe, X)
    with pytest.raises(DemograspError, match="differ"):
        S.segment_windows(D, segs, D_end[:-1])


def test_end_smooth_flag_is_saved_and_old_models_keep_their_features(tmp_path):
    """A model without `end_smooth` in its npz (every model before the flag) loads with the
    segmenter's smoothing and gets exactly the old features; a model with end_smooth=1 gets
    the unsmoothed end window, and detection computes it from the audio."""
    rng = np.random.default_rng()
    from demograsp.synth.audio import compose_speech_track

    audio, _ = compose_speech_track(6.0, [(1.0, "start"), (3.5, "stop")], snr_db=15.0,
                                    rng=int(rng.integers(1 << 30)))
    m, _ = _tiny_net(rng, S.CONV_T, S.N_MELS)
    m.save(tmp_path / "new.npz")
    with np.load(tmp_path / "new.npz", allow_pickle=False) as z:
        old = {k: z[k] for k in z.files if k != "end_smooth"}
    np.savez(tmp_path / "old.npz", **old)
    m_old = S.load_keyword_model(tmp_path / "old.npz")
    assert m_old.end_smooth == S.FRONT_SMOOTH
    D = S.floor_normalised(audio)
    segs = S.voice_activity(D)
    assert segs
    assert np.array_equal(S.model_features(m_old, D, segs), S.segment_windows(D, segs))
    m.end_smooth = 1
    m.save(tmp_path / "es1.npz")
    m1 = S.load_keyword_model(tmp_path / "es1.npz")
    assert m1.end_smooth == 1
    X1 = S.model_features(m1, D, segs, audio)
    assert np.array_equal(X1, S.segment_windows(D, segs, S.floor_normalised(audio, smooth=1)))
    assert not np.array_equal(X1, S.segment_windows(D, segs))
    with pytest.raises(DemograspError, match="needs the audio"):
        S.model_features(m1, D, segs)
    # the training set with the flag: same segments and labels, other end windows only
    Xa, ya = S.make_training_set(2, seed=3, track_s=8.0, features="windows")
    Xb, yb = S.make_training_set(2, seed=3, track_s=8.0, features="windows", end_smooth=1)
    n_on = ((S.FEAT_PRE + S.FEAT_LEN) // S.CONV_TPOOL + 2) * S.N_MELS
    assert list(ya) == list(yb) and np.array_equal(Xa[:, :n_on], Xb[:, :n_on])
    assert not np.array_equal(Xa, Xb)


def test_onset_lead_in_moves_the_first_window_and_is_carried_by_the_model(tmp_path):
    """segment_windows(pre=): the first window starts `pre` frames before the onset (same
    length); a model's onset_pre is saved, defaults to FEAT_PRE for older files, and picks
    the features detection computes."""
    rng = np.random.default_rng()
    D = rng.uniform(-5, 45, (400, S.N_MELS)).astype(np.float32)
    Dc = np.clip(D, 0, 40)
    segs = [(60, 130), (250, 300)]
    pre = int(rng.integers(6, 40))
    X, Xp = S.segment_windows(D, segs), S.segment_windows(D, segs, pre=pre)
    assert Xp.shape == X.shape
    img = Xp[:, :-2].reshape(2, S.CONV_T, S.N_MELS) * 10
    a, b = segs[0]
    assert np.allclose(img[0, 0], Dc[a - pre:a - pre + 2].mean(0), atol=1e-4)
    n_on = (S.FEAT_PRE + S.FEAT_LEN) // S.CONV_TPOOL
    assert np.array_equal(Xp.reshape(2, -1)[:, (n_on + 2) * S.N_MELS:-2],
                          X.reshape(2, -1)[:, (n_on + 2) * S.N_MELS:-2])   # end window alike
    with pytest.raises(DemograspError, match="lead-in"):
        S.segment_windows(D, segs, pre=-1)
    m, _ = _tiny_net(rng, S.CONV_T, S.N_MELS)
    m.save(tmp_path / "old.npz")
    with np.load(tmp_path / "old.npz", allow_pickle=False) as z:
        np.savez(tmp_path / "old.npz", **{k: z[k] for k in z.files if k != "onset_pre"})
    assert S.load_keyword_model(tmp_path / "old.npz").onset_pre == S.FEAT_PRE
    m.onset_pre = pre
    m.save(tmp_path / "lead.npz")
    m2 = S.load_keyword_model(tmp_path / "lead.npz")
    assert m2.onset_pre == pre
    assert np.array_equal(S.model_features(m2, D, segs), Xp)


def test_detect_words_uses_the_features_of_the_model_kind():
    """A conv model gets `segment_windows` rows: a tiny random net runs end to end."""
    rng = np.random.default_rng(0)
    from demograsp.synth.audio import compose_speech_track

    audio, _ = compose_speech_track(6.0, [(1.0, "start"), (3.5, "stop")], snr_db=20.0, rng=1)
    m, _ = _tiny_net(rng, S.CONV_T, S.N_MELS)
    # a net that always says "start" with certainty: its last bias dominates
    net = m.nets_[0]
    W, b = net["dense"][-1]
    net["dense"][-1] = (W * 0, np.array([0.0, 50.0, 0.0], np.float32))
    found = S.detect_words(audio, 16000, model=m)
    assert [w.word for w in found] == ["start", "start"]


def test_detection_threshold_defaults_to_the_models_own(tmp_path):
    """A conv model carries its threshold (saved); an explicit one still wins."""
    rng = np.random.default_rng(0)
    from demograsp.synth.audio import compose_speech_track

    audio, _ = compose_speech_track(4.0, [(1.0, "start")], snr_db=20.0, rng=4)
    m, _ = _tiny_net(rng, S.CONV_T, S.N_MELS)
    W, b = m.nets_[0]["dense"][-1]
    m.nets_[0]["dense"][-1] = (W * 0, np.array([0.0, np.log(3.0), 0.0], np.float32))  # p=0.6
    m.threshold = 0.5
    m.save(tmp_path / "c.npz")
    m2 = S.load_keyword_model(tmp_path / "c.npz")
    assert m2.threshold == 0.5
    # each word decided alone (a lone weak start breaks the start/stop grammar)
    found = S.detect_words(audio, 16000, model=m2, grammar=None)
    assert [w.word for w in found] == ["start"] and np.isclose(found[0].score, 0.6)
    assert S.detect_words(audio, 16000, model=m2, threshold=0.7, grammar=None) == []
    assert S.KeywordClassifier.threshold == 0.7


def test_shipped_model_loads_with_numpy_and_hears_each_studio_voice():
    """The bundled keyword_model.npz (whatever kind it says) on quiet studio words (30 dB):
    each studio voice's start and stop found, its star / stock / top rarely taken for them.
    (Measured with the shipped conv ensemble: 32/32 found, one false alarm — flite-awb's
    "top" heard as "stop" at p 0.51; the MLP before it missed flite-rms's "stop".)"""
    from demograsp.synth.audio import compose_speech_track, voices

    model = S.default_model()
    assert model is S.default_model()       # loaded once
    with np.load(S.default_model_path(), allow_pickle=False) as z:
        kind = str(z["kind"]) if "kind" in z.files else "mlp"
    assert isinstance(model, S.ConvKeywordClassifier if kind == "conv" else S.KeywordClassifier)
    hits = false = 0
    for v in voices():
        for seed in (5, 6):
            ev = [(1.0, "start"), (3.0, "star"), (5.0, "stop"), (7.0, "stock"), (9.0, "top")]
            audio, truth = compose_speech_track(11.0, ev, snr_db=30.0, rng=seed, voices=[v])
            for w in S.detect_words(audio, 16000):
                ok = any(e["word"] == w.word and abs(w.onset_s - e["onset_s"]) <= 0.25
                         for e in truth)                          # the benchmark's hit
                hits += ok
                false += not ok
    assert hits >= 31 and false <= 2, (hits, false)


@pytest.mark.skipif(not REAL.is_dir(), reason="tests/data/speech_commands missing")
def test_shipped_model_finds_real_stop_recordings_at_10db():
    real = S.load_word_clips(REAL, prefix="sc-")
    lib = {k: v for k, v in real.items() if k[1] == "stop"}
    ev = [(1.0 + 2.0 * i, "stop") for i in range(len(lib))]
    audio, truth = compose_speech_track_real(ev, lib)
    # ten stops in a row: the classifier's hearing, without the start/stop grammar
    found = [w for w in S.detect_words(audio, 16000, grammar=None) if w.word == "stop"]
    hits = sum(any(abs(w.onset_s - e["onset_s"]) < 0.25 for w in found) for e in truth)
    assert hits >= 7 and len(found) <= len(truth)


def compose_speech_track_real(ev, lib):
    from demograsp.synth.audio import compose_speech_track

    return compose_speech_track(2.0 * len(ev) + 1.0, ev, snr_db=10.0, rng=3, clips=lib)
