"""Spoken "start" / "stop" -> timed words -> demonstration intervals (paper §III; SPEC §5).

Why this shape: the demonstrator says "start", reaches, grasps and says "stop"; each start–stop
interval is one demonstration. Off-the-shelf keyword spotting (pocketsphinx KWS, Whisper tiny)
found only 25–75 % of the words at 10 dB here, with false alarms on "star", "stock", "stark"
(FIELD-NOTES). So recognition is two steps, both offline:

1. Voice-activity segmentation on a noise-normalised log-mel spectrogram: each band's noise floor
   is a low percentile over a few seconds, a frame is speech when it stands out of that floor;
   short gaps (the closure before the "p" of "stop") are bridged.
2. Each segment is classified as one of the words or "other". Two interchangeable back-ends:
   - `method="classifier"` (default) with one of two model kinds (the npz says which,
     `load_keyword_model`). The shipped one is `ConvKeywordClassifier`: three small
     convolutional networks on the segment's log-mel image (`segment_windows`: 20 ms x 40
     bands, the first second and the 0.4 s around its end), trained offline with PyTorch
     (`data/speech/train_conv.py`), run with numpy. Held out (voices and real speakers never
     trained on; `benchmarks/bench_speech.py`, 4 folds x 4 tracks x 60 s, the same tracks
     and training tracks for both) keyword F1 at 20 / 10 / 5 dB: conv ensemble 0.89 / 0.87 /
     0.83, the MLP below 0.87 / 0.78 / 0.72 — convolutions see a formant pattern or a final
     burst a band or a few frames away as the same, where the MLP on pooled cells learned
     the training voices' positions. Its threshold (0.5, saved with it) was chosen on
     those folds. The MLP kind, `KeywordClassifier` (`make_model.py` without `--conv`): an
     ensemble of three scikit-learn MLPs on the same windows pooled over 40 ms x 2 bands
     (`segment_features`). Both: every word is its own class, the near-misses (where the
     final t / k / p burst tells start from stark and stop from stock) drawn four times as
     often; trained on synthetic studio tracks (`make_training_set`) built from word clips
     at 0–30 dB in pink or babble noise; the shipped weights (`data/speech/keyword_model.npz`,
     see `data/speech/make_model.py`) learned from the 8 studio voices, 84 training-only
     voices (`training_clips`) and real Speech Commands recordings, with speaking-rate and
     vocal-tract-length augmentation: with only the 6 voices of a benchmark fold, voices it
     had never heard scored F1 0.66 at 10 dB. Options measured for the MLP on held-out
     voices and not better: a cepstral lifter (`KeywordClassifier(lifter=16)`), festival
     voices (`make_clips.py --extra --festival`), warp averaging at test time
     (`detect_words(warps=)`). For the conv net, measured on the same folds and not better
     than one net's seed spread (`data/speech/make_model.py`): the end window from the
     unsmoothed front end (`ConvKeywordClassifier(end_smooth=1)`), a 0.2 s lead-in of the
     onset window (`onset_pre=20`), near-miss distractors drawn twice as often, tempo
     perturbation in training.
     `train_keyword_model(clips=load_word_clips(folder))` trains an MLP for other words
     (a conv net: `make_training_set(features="windows")` + `data/speech/train_conv.py`).
   - `method="sphinx"`: pocketsphinx (its bundled English model) decodes each segment as one
     word of a JSGF grammar `keywords | filler words` with `bestpath=False`; any word of the CMU
     dictionary, no training — but it fails in noise (benchmark).
   `benchmarks/bench_speech.py` compares both on held-out voices and real "stop" recordings.
3. The decisions are made for the whole recording together under the start/stop grammar
   (`decode_grammar`, on by default: `GRAMMAR_PENALTY` nats per break of the alternation):
   a keyword that breaks it is dropped when its evidence is weaker than the penalty, a
   weak one (p >= `GRAMMAR_FLOOR`) is taken when it mends it, and each such change is
   reported (`notes`; `segment_file` puts them among its warnings); each start closed by
   a stop earns `GRAMMAR_BONUS`. Held out (`benchmarks/bench_speech.py`, the same fold
   models and tracks), keyword F1 at 20 / 10 / 5 dB: each word alone 0.898 / 0.873 / 0.832,
   the grammar 0.976 / 0.935 / 0.944 (over the three SNRs false alarms 44 -> 9, misses
   32 -> 22); one talker per track 0.918 / 0.887 / 0.845 -> 0.988 / 0.953 / 0.961; with a
   distractor inside half the demonstrations (`--inside 0.5`, 12 tracks, seed 1) 0.894 /
   0.848 / 0.785 -> 0.951 / 0.941 / 0.907. Neighbouring settings on those tracks: penalty
   1.5-3 within 0.01 of 2 (1: 0.01-0.03 lower), bonus 1.5 as 1, 0 and 0.5 0.03 lower at
   5 dB, floor 0.05 as 0.1 (0.2: 0.03 lower at 10 dB). What it cannot mend: a keyword the
   net does not hear at all (a real "stop" at p 0.01-0.05, heard as "dog"), and its partner
   then breaks the grammar too.
4. Optional (`detect_words(adapt=True)`, off by default, numbers in `adapt_to_talker`): a
   second pass that compares the recording's keyword decisions with each other by DTW and
   demotes the one that sounds unlike the talker's others.

Pairing (`pair_intervals`) never invents: a start opens, the next stop closes; a repeated start,
a stop without a start, an unclosed start and too short / too long intervals become warnings.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from demograsp.errors import ConfigError, DemograspError

SR = 16000
HOP = 160          # 10 ms
WIN = 400          # 25 ms
NFFT = 512
N_MELS = 40
OTHER = "other"

@dataclass(frozen=True)
class Word:
    """A recognised keyword: onset/offset in seconds from the start of the audio."""
    word: str
    onset_s: float
    offset_s: float
    score: float


@dataclass(frozen=True)
class Interval:
    """One demonstration: onsets of its "start" and "stop" words, and their scores."""
    start_s: float
    stop_s: float
    start_score: float
    stop_score: float


# ----------------------------------------------------------------------------- front end

@functools.lru_cache(maxsize=64)
def _mel_filters(sr: int = SR, n_fft: int = NFFT, n_mels: int = N_MELS,
                 fmin: float = 80.0, fmax: float = 7600.0, warp: float = 1.0) -> np.ndarray:
    """Triangular mel filterbank (n_mels, n_fft//2+1). warp != 1 scales the frequency axis
    (vocal-tract-length perturbation, Jaitly & Hinton 2013): a filter centred at f listens at
    f / warp, as if the talker's formants sat `warp` times higher."""
    def hz2mel(f):
        return 2595.0 * np.log10(1.0 + np.asarray(f) / 700.0)

    def mel2hz(m):
        return 700.0 * (10 ** (np.asarray(m) / 2595.0) - 1.0)

    edges = mel2hz(np.linspace(hz2mel(fmin), hz2mel(fmax), n_mels + 2))
    freqs = np.arange(n_fft // 2 + 1) * sr / n_fft * warp
    lo, ce, hi = edges[:-2, None], edges[1:-1, None], edges[2:, None]
    fb = np.maximum(0.0, np.minimum((freqs - lo) / (ce - lo), (hi - freqs) / (hi - ce)))
    return fb / np.maximum(fb.sum(axis=1, keepdims=True), 1e-12)


def log_mel(audio: np.ndarray, warp: float = 1.0) -> np.ndarray:
    """(frames, N_MELS) log-mel energies in dB of 16 kHz audio (25 ms window, 10 ms hop);
    warp: frequency-axis scaling for training-time augmentation (`_mel_filters`)."""
    x = np.asarray(audio, dtype=np.float32)
    if len(x) < WIN:
        x = np.pad(x, (0, WIN - len(x)))
    n = 1 + (len(x) - WIN) // HOP
    frames = np.lib.stride_tricks.sliding_window_view(x, WIN)[::HOP][:n]
    spec = np.fft.rfft(frames * np.hanning(WIN).astype(np.float32), NFFT, axis=1)
    power = spec.real ** 2 + spec.imag ** 2
    fb = _mel_filters(warp=round(float(warp), 3)).T.astype(np.float32)
    return 10.0 * np.log10(power @ fb + 1e-12)


def noise_floor(L: np.ndarray, block_s: float = 4.0, q: float = 15.0) -> np.ndarray:
    """Per-frame, per-band noise level (dB): the q-th percentile of each band over blocks of
    `block_s`, linearly interpolated between block centres (follows slow noise changes)."""
    T = L.shape[0]
    b = max(1, int(block_s * SR / HOP))
    nb = max(1, int(np.ceil(T / b)))
    if nb == 1:
        return np.broadcast_to(np.percentile(L, q, axis=0), L.shape)
    edges = np.linspace(0, T, nb + 1).astype(int)
    floors = np.stack([np.percentile(L[a:c], q, axis=0) for a, c in zip(edges[:-1], edges[1:])])
    centres = (edges[:-1] + edges[1:]) / 2.0
    t = np.arange(T)
    return np.stack([np.interp(t, centres, floors[:, k]) for k in range(L.shape[1])], axis=1)


def prepare(audio: np.ndarray, sr: int) -> np.ndarray:
    """Float32 mono at 16 kHz (any input rate; stereo is averaged)."""
    x = np.asarray(audio, dtype=np.float32)
    if x.ndim == 2:
        x = x.mean(axis=1)
    if x.ndim != 1:
        raise DemograspError(f"audio must be 1-D (mono) or 2-D (samples, channels), got shape "
                             f"{x.shape}")
    if sr != SR:
        from scipy.signal import resample_poly

        g = np.gcd(int(sr), SR)
        x = resample_poly(x, SR // g, int(sr) // g).astype(np.float32)
    return x


FRONT_SMOOTH = 5     # frames of power smoothing in the front end (the segmenter's)


def floor_normalised(audio16: np.ndarray, smooth: int = FRONT_SMOOTH, warp: float = 1.0,
                     lifter: int = 0) -> np.ndarray:
    """Log-mel energy above each band's noise floor (dB), (frames, N_MELS). The band powers
    are first averaged over `smooth` frames: a single 25 ms frame of noise in a narrow band
    fluctuates by ~6 dB, which would swamp the weak onset of a word at 5 dB SNR.
    lifter > 0 keeps only the first `lifter` cepstral coefficients of each frame (DCT over
    the bands): the smooth spectral envelope (formants) stays, the talker's pitch harmonics
    in the low bands go."""
    from scipy.ndimage import uniform_filter1d

    L = log_mel(audio16, warp)
    if smooth > 1 and L.shape[0] > 1:
        L = 10.0 * np.log10(uniform_filter1d(10.0 ** (L / 10.0), smooth, axis=0) + 1e-12)
    if lifter:
        from scipy.fft import dct, idct

        C = dct(L, type=2, norm="ortho", axis=1)
        C[:, int(lifter):] = 0.0
        L = idct(C, type=2, norm="ortho", axis=1).astype(np.float32)
    return L - noise_floor(L)


def voice_activity(D: np.ndarray, *, on_db: float = 6.0, off_db: float = 4.5,
                   min_s: float = 0.12, gap_s: float = 0.25, smooth: int = 3
                   ) -> list[tuple[int, int]]:
    """Speech segments (start frame, end frame) from floor-normalised log-mel energies D.

    A frame's activity is the mean over its 10 loudest bands of the energy above the floor,
    smoothed over `smooth` frames (noise alone: 99 % of frames below ~4 dB). A segment starts
    where activity passes `on_db` (extended back to where it first passed `off_db`) and ends
    where it falls below `off_db` — both raised by the median activity above 3 dB, for
    fluctuating noise; gaps shorter than `gap_s` are bridged and segments shorter than `min_s`
    dropped."""
    if D.shape[0] == 0:
        return []
    top = np.sort(np.clip(D, 0.0, 60.0), axis=1)[:, -10:].mean(axis=1)
    act = np.convolve(top, np.ones(smooth) / smooth, mode="same")
    # thresholds relative to the typical (noise-dominated) frame: for stationary noise the
    # median activity is ~3 dB; fluctuating noise (babble) raises it
    base = max(0.0, float(np.median(act)) - 3.0)
    on_db, off_db = on_db + base, off_db + base
    low = act > off_db
    # runs of "low" that contain at least one frame above on_db
    padded = np.concatenate([[False], low, [False]])
    starts = np.flatnonzero(~padded[:-1] & padded[1:])
    ends = np.flatnonzero(padded[:-1] & ~padded[1:])
    high = np.concatenate([[0], np.cumsum(act > on_db)])
    keep = (high[ends] - high[starts]) > 0
    segs = [[int(a), int(b)] for a, b in zip(starts[keep], ends[keep])]
    merged: list[list[int]] = []
    for a, b in segs:
        if merged and a - merged[-1][1] < gap_s * SR / HOP:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    return [(a, b) for a, b in merged if (b - a) >= min_s * SR / HOP]


# ----------------------------------------------------------------------------- features

FEAT_PRE = 5        # frames before the onset
FEAT_LEN = 100      # frames (1 s) from the onset
FEAT_TPOOL = 4
FEAT_FPOOL = 2
FEAT_TAIL = 25     # frames kept after a segment ends (a weak final burst: start vs stark)


END_PRE = 24        # frames before a segment's end in the end window
END_POST = 16       # frames after it


def _pool(W: np.ndarray) -> np.ndarray:
    n, t, _ = W.shape
    nt = t // FEAT_TPOOL
    return W[:, : nt * FEAT_TPOOL].reshape(n, nt, FEAT_TPOOL, N_MELS // FEAT_FPOOL,
                                           FEAT_FPOOL).mean(axis=(2, 4)).reshape(n, -1)


def segment_features(D: np.ndarray, segments: list[tuple[int, int]]) -> np.ndarray:
    """(n_segments, n_features) from floor-normalised energies D (clipped to 0–40 dB, pooled
    40 ms x 2 bands): the segment's first second (frames more than 0.25 s after its end
    masked), a 0.4 s window around its end (the final burst — t, k or p — tells start from
    stark and stop from stock, and sits at a different place in every voice), its duration
    and peak. Vectorised over segments."""
    n_feat = ((FEAT_PRE + FEAT_LEN) // FEAT_TPOOL + (END_PRE + END_POST) // FEAT_TPOOL) * \
        (N_MELS // FEAT_FPOOL) + 2
    if not segments:
        return np.zeros((0, n_feat), dtype=np.float32)
    W, E, dur = _windows(D, segments)
    W, E = _pool(W), _pool(E)
    dur = dur[:, None]
    peak = W.max(axis=1, keepdims=True)
    feats = np.concatenate([W / 10.0, E / 10.0, dur, peak / 10.0], axis=1)
    return feats.astype(np.float32)


CONV_TPOOL = 2                                           # 20 ms per column of the conv input
CONV_T = (FEAT_PRE + FEAT_LEN) // CONV_TPOOL + 2 + (END_PRE + END_POST) // CONV_TPOOL  # 74


def _windows(D: np.ndarray, segments: list[tuple[int, int]], D_end: np.ndarray | None = None,
             pre: int = FEAT_PRE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unpooled windows behind `segment_features`: (n, 105, N_MELS) from `pre` (5) frames
    before each onset (masked from 0.25 s after its end), (n, 40, N_MELS) around its end, and the
    durations (s); energies clipped to 0–40 dB. D_end: the end window from these energies
    instead of D (same frames; e.g. a less smoothed front end, `floor_normalised(smooth=)`).
    pre: frames of the first window before the onset (its length stays FEAT_PRE + FEAT_LEN:
    a longer lead-in shortens what it keeps after the onset)."""
    T = D.shape[0]
    pre = int(pre)
    if not 0 <= pre < FEAT_PRE + FEAT_LEN:
        raise ConfigError(f"onset lead-in {pre} frames outside 0..{FEAT_PRE + FEAT_LEN - 1}")
    pad = max(pre, END_PRE)

    def padded(A: np.ndarray) -> np.ndarray:
        return np.concatenate([np.zeros((pad, N_MELS), np.float32),
                               np.clip(A, 0.0, 40.0).astype(np.float32),
                               np.zeros((FEAT_LEN + END_POST, N_MELS), np.float32)])

    Dp = padded(D)
    if D_end is not None and D_end.shape != D.shape:
        raise DemograspError(f"end-window energies {D_end.shape} differ from the segment "
                             f"energies {D.shape}")
    Ep = Dp if D_end is None else padded(D_end)
    on = np.array([a for a, _ in segments])
    off = np.array([b for _, b in segments])
    rel = np.arange(FEAT_PRE + FEAT_LEN)[None, :] - pre
    W = Dp[pad + on[:, None] + rel]                                       # (n, t, bands)
    W = W * ((rel <= (off - on)[:, None] + FEAT_TAIL) & (on[:, None] + rel < T))[:, :, None]
    E = Ep[pad + off[:, None] + np.arange(-END_PRE, END_POST)[None, :]]
    dur = np.minimum((off - on) * HOP / SR, 2.0)
    return W, E, dur


def segment_windows(D: np.ndarray, segments: list[tuple[int, int]],
                    D_end: np.ndarray | None = None, pre: int = FEAT_PRE) -> np.ndarray:
    """(n_segments, CONV_T * N_MELS + 2): the input of `ConvKeywordClassifier`, flattened
    so that it is an ordinary 2-D feature matrix. Per segment a (CONV_T, N_MELS) image in
    dB/10 — the first second from its onset and, after two empty columns, the 0.4 s around
    its end (the same windows as `segment_features`), pooled over 20 ms only and not over
    bands, so that the convolutions see formant shapes and the final burst — then its
    duration (s) and peak (dB/10). D_end: energies of the end window (default D), see
    `ConvKeywordClassifier(end_smooth=)`; pre: the first window's lead-in before the onset
    (frames), see `ConvKeywordClassifier(onset_pre=)`."""
    n_feat = CONV_T * N_MELS + 2
    if not segments:
        return np.zeros((0, n_feat), dtype=np.float32)
    W, E, dur = _windows(D, segments, D_end, pre)
    n = len(segments)

    def tpool(A: np.ndarray) -> np.ndarray:
        t = A.shape[1] // CONV_TPOOL
        return A[:, : t * CONV_TPOOL].reshape(n, t, CONV_TPOOL, N_MELS).mean(axis=2)

    img = np.concatenate([tpool(W), np.zeros((n, 2, N_MELS), np.float32), tpool(E)], axis=1)
    peak = W.max(axis=(1, 2))
    return np.concatenate([img.reshape(n, -1) / 10.0, dur[:, None], peak[:, None] / 10.0],
                          axis=1).astype(np.float32)


# ----------------------------------------------------------------------------- classifier

class KeywordClassifier:
    """Segment -> word (or "other"). scikit-learn style: `fit(X, y)` returns self,
    `predict_proba(X)`, `predict(X)`; learned attributes end in `_`. An ensemble of
    `n_models` MLPs (scikit-learn `MLPClassifier`, different seeds) whose probabilities are
    averaged — fewer confident mistakes on the near-misses (stark, stock) than one network.
    Saved as arrays in an npz (no pickle), so the shipped model loads with numpy alone.

    hidden: hidden layer sizes; alpha: L2 penalty; seed: first weight initialisation;
    lifter: the front end its features come from (`floor_normalised(lifter=)`, 0 = none) —
    saved with the weights so that detection computes the same features.
    threshold: the keyword probability `detect_words` asks for by default."""

    threshold = 0.7

    def __init__(self, hidden: tuple[int, ...] = (64,), alpha: float = 1e-3, seed: int = 0,
                 max_iter: int = 300, n_models: int = 3, lifter: int = 0) -> None:
        self.lifter = int(lifter)
        self.hidden = tuple(hidden)
        self.alpha = alpha
        self.seed = seed
        self.max_iter = max_iter
        self.n_models = n_models

    def fit(self, X: np.ndarray, y) -> "KeywordClassifier":
        import warnings

        from sklearn.exceptions import ConvergenceWarning
        from sklearn.neural_network import MLPClassifier

        X = np.asarray(X, dtype=np.float64)
        self.mean_ = X.mean(axis=0)
        self.scale_ = X.std(axis=0) + 1e-6
        Z = (X - self.mean_) / self.scale_
        self.nets_ = []
        for m in range(self.n_models):
            mlp = MLPClassifier(hidden_layer_sizes=self.hidden, alpha=self.alpha,
                                random_state=self.seed + m, max_iter=self.max_iter)
            with warnings.catch_warnings():  # max_iter reached is fine: keep the last epoch
                warnings.simplefilter("ignore", ConvergenceWarning)
                mlp.fit(Z, np.asarray(y))
            self.classes_ = np.asarray(mlp.classes_, dtype=str)
            self.nets_.append(([c.astype(np.float32) for c in mlp.coefs_],
                               [b.astype(np.float32) for b in mlp.intercepts_]))
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        Z = (np.asarray(X, dtype=np.float32) - self.mean_.astype(np.float32)) / \
            self.scale_.astype(np.float32)
        total = 0.0
        for coefs, intercepts in self.nets_:
            h = Z
            for k, (W, b) in enumerate(zip(coefs, intercepts)):
                h = h @ W + b
                if k < len(coefs) - 1:
                    h = np.maximum(h, 0.0)
            if h.shape[1] == 1:  # binary MLP: one logistic output
                p = 1.0 / (1.0 + np.exp(-h))
                total = total + np.concatenate([1 - p, p], axis=1)
            else:
                e = np.exp(h - h.max(axis=1, keepdims=True))
                total = total + e / e.sum(axis=1, keepdims=True)
        return total / len(self.nets_)

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def save(self, path: str | Path) -> None:
        from demograsp.io import write_npz

        arrays = {"classes": self.classes_, "mean": self.mean_.astype(np.float32),
                  "scale": self.scale_.astype(np.float32),
                  "hidden": np.asarray(self.hidden), "alpha": self.alpha, "seed": self.seed,
                  "n_models": len(self.nets_), "lifter": self.lifter}
        for m, (coefs, intercepts) in enumerate(self.nets_):
            for k, (W, b) in enumerate(zip(coefs, intercepts)):
                # float16 halves the shipped file; the probabilities move by < 0.01
                arrays[f"W{m}_{k}"], arrays[f"b{m}_{k}"] = W.astype(np.float16), b
        write_npz(path, arrays)

    @classmethod
    def load(cls, path: str | Path) -> "KeywordClassifier":
        path = Path(path)
        if not path.is_file():
            raise ConfigError("keyword model not found", path)
        try:
            with np.load(path, allow_pickle=False) as z:
                n = int(z["n_models"])
                m = cls(hidden=tuple(int(h) for h in z["hidden"]), alpha=float(z["alpha"]),
                        seed=int(z["seed"]), n_models=n,
                        lifter=int(z["lifter"]) if "lifter" in z.files else 0)
                m.classes_ = z["classes"].astype(str)
                m.mean_, m.scale_ = z["mean"], z["scale"]
                layers = len([k for k in z.files if k.startswith("W0_")])
                m.nets_ = [([z[f"W{i}_{k}"].astype(np.float32) for k in range(layers)],
                            [z[f"b{i}_{k}"] for k in range(layers)]) for i in range(n)]
        except (KeyError, ValueError, OSError) as exc:
            raise ConfigError(f"not a keyword model ({exc})", path) from None
        return m


def _conv2d(x: np.ndarray, W: np.ndarray, b: np.ndarray) -> np.ndarray:
    """'Same' 2-D convolution (cross-correlation, as torch.nn.Conv2d with padding k//2) of
    x (n, C, H, W) with W (O, C, kh, kw) + b (O,): im2col through a strided view, then one
    matrix product."""
    n, C, H, Wd = x.shape
    O, _, kh, kw = W.shape
    xp = np.pad(x, ((0, 0), (0, 0), (kh // 2, kh // 2), (kw // 2, kw // 2)))
    cols = np.lib.stride_tricks.sliding_window_view(xp, (kh, kw), axis=(2, 3))
    cols = cols.transpose(0, 2, 3, 1, 4, 5).reshape(n * H * Wd, C * kh * kw)
    y = cols @ W.reshape(O, -1).T + b
    return y.reshape(n, H, Wd, O).transpose(0, 3, 1, 2)


def _maxpool(x: np.ndarray, ph: int, pw: int) -> np.ndarray:
    """Max pooling with stride = size, remainder dropped (torch.nn.MaxPool2d's floor)."""
    n, C, H, W = x.shape
    h, w = H // ph, W // pw
    return x[:, :, : h * ph, : w * pw].reshape(n, C, h, ph, w, pw).max(axis=(3, 5))


class ConvKeywordClassifier:
    """Segment -> word (or "other") with a small convolutional network on the segment's
    log-mel image (`segment_windows`): 3x3 convolutions (batch norm folded in) + ReLU + max
    pooling, then dense layers on the flattened maps and the segment's duration and peak.
    Why: a filter that fires on a formant pattern or on the final burst fires on it a band or
    a few frames away too, so voices whose formants sit higher or lower (other talkers)
    and words said a little faster look alike — the pooled-feature MLP learned each training
    voice's positions instead.

    Trained offline with PyTorch (`data/speech/train_conv.py`, which plays the role of
    `fit` and exports the weights here); inference is numpy only. scikit-learn style:
    `predict_proba(X)`, `predict(X)`, learned attributes end in `_`. An ensemble of
    `len(nets_)` networks whose probabilities are averaged. Saved as arrays in an npz
    (`kind` = "conv", no pickle).

    end_smooth: the front-end smoothing (`floor_normalised(smooth=)`, frames) of the end
    window's energies; the default FRONT_SMOOTH is the segmenter's own (one spectrogram for
    both, every model before this flag). Saved with the weights, so that detection computes
    the features the model was trained on (`model_features`). onset_pre: frames of the first
    window before the segment's onset (default FEAT_PRE; more shows the net the weak start of
    a word the segmenter cut off — the s of "stop", the t of "top"), saved likewise."""

    features = "windows"

    def __init__(self, input_shape: tuple[int, int] = (CONV_T, N_MELS), n_extra: int = 2,
                 threshold: float = 0.5, end_smooth: int = FRONT_SMOOTH,
                 onset_pre: int = FEAT_PRE) -> None:
        self.input_shape = tuple(int(v) for v in input_shape)
        self.n_extra = int(n_extra)
        self.threshold = float(threshold)
        self.end_smooth = int(end_smooth)
        self.onset_pre = int(onset_pre)

    @classmethod
    def from_arrays(cls, classes, nets: list[dict], input_shape=(CONV_T, N_MELS),
                    n_extra: int = 2, threshold: float = 0.5,
                    end_smooth: int = FRONT_SMOOTH, onset_pre: int = FEAT_PRE
                    ) -> "ConvKeywordClassifier":
        """nets: per network {"conv": [(W (O,C,kh,kw), b (O,), (ph, pw)), ...],
        "dense": [(W (in, out), b (out,)), ...]} (ReLU between all layers but the last).
        threshold: the keyword probability `detect_words` asks for by default (trained
        with label smoothing, the network is less sure than the MLP; chosen on held-out
        voices, `benchmarks/bench_speech.py`)."""
        m = cls(input_shape, n_extra, threshold, end_smooth, onset_pre)
        m.classes_ = np.asarray(classes, dtype=str)
        m.nets_ = [{"conv": [(np.asarray(W, np.float32), np.asarray(b, np.float32),
                              (int(p[0]), int(p[1]))) for W, b, p in net["conv"]],
                    "dense": [(np.asarray(W, np.float32), np.asarray(b, np.float32))
                              for W, b in net["dense"]]} for net in nets]
        return m

    def _logits(self, net: dict, X: np.ndarray) -> np.ndarray:
        T, F = self.input_shape
        n = X.shape[0]
        h = X[:, : T * F].reshape(n, 1, T, F)
        for W, b, (ph, pw) in net["conv"]:
            h = _maxpool(np.maximum(_conv2d(h, W, b), 0.0), ph, pw)
        h = np.concatenate([h.reshape(n, -1), X[:, T * F: T * F + self.n_extra]], axis=1)
        for k, (W, b) in enumerate(net["dense"]):
            h = h @ W + b
            if k < len(net["dense"]) - 1:
                h = np.maximum(h, 0.0)
        return h

    def predict_proba(self, X: np.ndarray, chunk: int = 256) -> np.ndarray:
        X = np.asarray(X, dtype=np.float32)
        T, F = self.input_shape
        if X.ndim != 2 or X.shape[1] != T * F + self.n_extra:
            raise ConfigError(f"conv keyword model expects {T * F + self.n_extra} features "
                              f"(segment_windows), got shape {X.shape}")
        out = np.zeros((len(X), len(self.classes_)), np.float64)
        for c0 in range(0, len(X), chunk):
            for net in self.nets_:
                h = self._logits(net, X[c0:c0 + chunk])
                e = np.exp(h - h.max(axis=1, keepdims=True))
                out[c0:c0 + chunk] += e / e.sum(axis=1, keepdims=True)
        return out / max(1, len(self.nets_))

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def save(self, path: str | Path) -> None:
        from demograsp.io import write_npz

        arrays: dict = {"kind": "conv", "classes": self.classes_,
                        "input_shape": np.asarray(self.input_shape), "n_extra": self.n_extra,
                        "n_models": len(self.nets_), "threshold": self.threshold,
                        "end_smooth": self.end_smooth, "onset_pre": self.onset_pre}
        for m, net in enumerate(self.nets_):
            for k, (W, b, p) in enumerate(net["conv"]):
                arrays[f"C{m}_{k}_W"], arrays[f"C{m}_{k}_b"] = W, b
                arrays[f"C{m}_{k}_pool"] = np.asarray(p)
            for k, (W, b) in enumerate(net["dense"]):
                # float16 halves the file (the dense weights are most of it); the
                # probabilities move by < 0.01
                arrays[f"D{m}_{k}_W"], arrays[f"D{m}_{k}_b"] = W.astype(np.float16), b
        write_npz(path, arrays)

    @classmethod
    def load(cls, path: str | Path) -> "ConvKeywordClassifier":
        path = Path(path)
        if not path.is_file():
            raise ConfigError("keyword model not found", path)
        try:
            with np.load(path, allow_pickle=False) as z:
                if "kind" not in z.files or str(z["kind"]) != "conv":
                    raise ValueError("not a conv model (no kind='conv')")
                nets = []
                for m in range(int(z["n_models"])):
                    nc = len([k for k in z.files if k.startswith(f"C{m}_") and
                              k.endswith("_W")])
                    nd = len([k for k in z.files if k.startswith(f"D{m}_") and
                              k.endswith("_W")])
                    nets.append({"conv": [(z[f"C{m}_{k}_W"], z[f"C{m}_{k}_b"],
                                           tuple(z[f"C{m}_{k}_pool"])) for k in range(nc)],
                                 "dense": [(z[f"D{m}_{k}_W"], z[f"D{m}_{k}_b"])
                                           for k in range(nd)]})
                return cls.from_arrays(z["classes"], nets,
                                       tuple(int(v) for v in z["input_shape"]),
                                       int(z["n_extra"]),
                                       float(z["threshold"]) if "threshold" in z.files
                                       else 0.5,
                                       int(z["end_smooth"]) if "end_smooth" in z.files
                                       else FRONT_SMOOTH,
                                       int(z["onset_pre"]) if "onset_pre" in z.files
                                       else FEAT_PRE)
        except (KeyError, ValueError, OSError) as exc:
            raise ConfigError(f"not a keyword model ({exc})", path) from None


def load_keyword_model(path: str | Path) -> "KeywordClassifier | ConvKeywordClassifier":
    """A keyword model of either kind, as the npz says (`kind` "conv", else the MLP)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("keyword model not found", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            kind = str(z["kind"]) if "kind" in z.files else "mlp"
    except (ValueError, OSError) as exc:
        raise ConfigError(f"not a keyword model ({exc})", path) from None
    return ConvKeywordClassifier.load(path) if kind == "conv" else KeywordClassifier.load(path)


def model_features(model, D: np.ndarray, segments: list[tuple[int, int]],
                   audio16: np.ndarray | None = None, warp: float = 1.0) -> np.ndarray:
    """The feature matrix a keyword model of either kind takes. D: the floor-normalised
    energies of `audio16` (16 kHz) at this `warp` (and the model's lifter); the audio itself
    is needed only by a conv model whose end window has its own smoothing (`end_smooth`)."""
    if getattr(model, "features", "pooled") == "windows":
        es = int(getattr(model, "end_smooth", FRONT_SMOOTH))
        pre = int(getattr(model, "onset_pre", FEAT_PRE))
        if es == FRONT_SMOOTH:
            return segment_windows(D, segments, pre=pre)
        if audio16 is None:
            raise ConfigError(f"this keyword model's end window has its own smoothing "
                              f"({es} frames): model_features needs the audio")
        return segment_windows(D, segments, floor_normalised(audio16, smooth=es, warp=warp),
                               pre=pre)
    return segment_features(D, segments)


def default_model_path() -> Path:
    return Path(str(resources.files("demograsp") / "data" / "speech" / "keyword_model.npz"))


@functools.lru_cache(maxsize=1)
def default_model() -> "KeywordClassifier | ConvKeywordClassifier":
    """The shipped classifier (`data/speech/make_model.py`), of the kind its npz says."""
    return load_keyword_model(default_model_path())


def _word_bounds(x: np.ndarray, rel_db: float = -30.0, max_gap_s: float = 0.08
                 ) -> tuple[int, int]:
    """Sample bounds of the word in a recording: grow from the loudest 10 ms frame while frames
    are within `rel_db` of it, bridging quieter gaps up to `max_gap_s` (the closure in
    "stop"); a click or a voice in the room half a second earlier is left out."""
    n = max(1, len(x) // HOP)
    fr = np.pad(x, (0, max(0, n * HOP - len(x))))[: n * HOP].reshape(n, HOP)
    db = 10 * np.log10(np.mean(fr.astype(np.float64) ** 2, axis=1) + 1e-20)
    loud = db > db.max() + rel_db
    gap = int(max_gap_s * SR / HOP)
    peak = int(np.argmax(db))
    a = b = peak
    while True:
        prev = np.flatnonzero(loud[max(0, a - gap - 1):a])
        if not prev.size:
            break
        a = max(0, a - gap - 1) + int(prev[0])
    while True:
        nxt = np.flatnonzero(loud[b + 1:b + gap + 2])
        if not nxt.size:
            break
        b = b + 1 + int(nxt[-1])
    return a * HOP, min(len(x), (b + 1) * HOP)


def load_word_clips(folder: str | Path, *, prefix: str = "", rel_db: float = -30.0
                    ) -> dict[tuple[str, str], np.ndarray]:
    """Recorded words laid out as `<folder>/<word>/<speaker>_<anything>.wav` (the Speech
    Commands layout) -> {(prefix + speaker, word): float32 16 kHz samples}, each trimmed to
    the word (`_word_bounds`: frames within `rel_db` of the loudest, grown from it; recordings
    carry room noise, so the cut is tighter than for synthetic clips) and peak-normalised.
    Use them with
    `compose_speech_track(clips=...)` and `train_keyword_model(clips=...)`."""
    from demograsp.io import read_wav

    folder = Path(folder)
    if not folder.is_dir():
        raise DemograspError("word-clip folder not found", folder)
    out: dict[tuple[str, str], np.ndarray] = {}
    for wav in sorted(folder.glob("*/*.wav")):
        word = wav.parent.name.lower()
        x, _ = read_wav(wav, SR)
        if x.size < WIN or not np.any(x):
            continue
        a, b = _word_bounds(x - x.mean(), rel_db)
        x = (x[a:b] - x.mean()).astype(np.float32)
        x /= max(float(np.abs(x).max()), 1e-6) / 0.9
        voice = prefix + wav.stem.split("_")[0]
        k = 2
        while (voice, word) in out:
            voice, k = f"{prefix}{wav.stem.split('_')[0]}-{k}", k + 1
        out[(voice, word)] = x
    if not out:
        raise DemograspError("no <word>/<speaker>_*.wav clips found", folder)
    return out


def training_clips_path() -> Path:
    return Path(str(resources.files("demograsp") / "data" / "speech" / "train_clips.npz"))


@functools.lru_cache(maxsize=2)
def _training_clips(path: str) -> dict[tuple[str, str], np.ndarray]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError("training clips not found", p)
    try:
        with np.load(p, allow_pickle=False) as z:
            if "mulaw_xz" in z.files:  # the codes as one xz (LZMA) stream: 30 % smaller
                import lzma

                raw = np.frombuffer(lzma.decompress(z["mulaw_xz"].tobytes()), np.int8)
            else:
                raw = z["mulaw"]
            codes = raw.astype(np.float32) / 127.0
            parts = np.split(codes, np.cumsum(z["lengths"])[:-1])
            keys = list(zip(z["voices"].astype(str), z["words"].astype(str)))
    except (KeyError, ValueError, OSError, EOFError) as exc:
        raise ConfigError(f"not a training-clip file ({exc})", p) from None
    mu = 255.0
    out = {}
    for k, y in zip(keys, parts):
        x = (np.sign(y) * np.expm1(np.abs(y) * np.log1p(mu)) / mu).astype(np.float32)
        x.setflags(write=False)
        out[k] = x
    return out


def training_clips(path: str | Path | None = None) -> dict[tuple[str, str], np.ndarray]:
    """The training-only voices ({(voice, word): float32 16 kHz}): 84 espeak-ng / flite voices
    saying the keywords and the similar words (star, top, stark, stock, step; festival voices,
    `make_clips.py --extra --festival`, also stuck, art, pop, starts, stopped), mu-law in
    `data/speech/train_clips.npz` (`make_clips.py --extra`). Not studio voices: they exist so
    the classifier hears many talkers (8 voices did not generalise to unheard ones)."""
    return dict(_training_clips(str(training_clips_path() if path is None else path)))


def _edit_distance(a: str, b: str) -> int:
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]


def random_channel(rng: np.random.Generator, eq_db: float) -> np.ndarray:
    """A smooth random gain per mel band (dB, (N_MELS,)) within about ±eq_db: a spectral
    tilt plus two slow cosine ripples across the bands."""
    u = np.linspace(-1.0, 1.0, N_MELS)
    c = rng.uniform(-1.0, 1.0, 3) * np.array([1.0, 0.5, 0.5]) * eq_db
    return c[0] * u + c[1] * np.cos(np.pi * (u + 1)) + c[2] * np.cos(2 * np.pi * (u + 1))


def channel_eq(D: np.ndarray, gain_db: np.ndarray) -> np.ndarray:
    """Floor-normalised energies D (dB above the noise floor) as if the speech alone had
    passed a channel of `gain_db` per band and the noise had not: speech-to-noise power
    10^(D/10) - 1 scaled by the gain (the noise floor, and what lies below it, stay)."""
    D = np.asarray(D)
    snr = np.maximum(10.0 ** (D.astype(np.float64) / 10.0) - 1.0, 0.0)
    out = 10.0 * np.log10(snr * 10.0 ** (np.asarray(gain_db) / 10.0) + 1.0)
    return np.where(D > 0, out, D).astype(D.dtype)


def make_training_set(n_tracks: int = 300, *, voices=None, keywords=("start", "stop"),
                      seed: int = 0, track_s: float = 12.0, clips=None,
                      rate_jitter: float = 0.12, word_classes: bool = True,
                      vtlp: float = 0.0, focus_voices=None, focus_share: float = 0.0,
                      lifter: int = 0, features: str = "pooled",
                      end_smooth: int = FRONT_SMOOTH, near_weight: float = 4.0,
                      onset_pre: int = FEAT_PRE, eq_db: float = 0.0
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Segments and labels from synthetic tracks (the same segmentation as at run time).

    Each track holds keywords and other words of the given voices (from `clips`, default the
    bundled ones), 1.0–2.5 s apart, in pink, babble or mixed noise at 0–30 dB or clean. A
    segment is labelled with the word whose onset lies within −0.15…+0.25 s of the segment's
    start (every word is its own class when `word_classes`, which teaches the network the
    contrasts star/start, top/stop, stock/stop; otherwise non-keywords are "other"); noise
    bursts, late or merged segments are "other". A second copy of each keyword, cut at its
    true onset ±30 ms, adds examples the segmenter missed. Speaking rates vary by
    ±`rate_jitter` (12 %; the studio uses ±8 %): resampling moves pitch and formants together,
    a cheap stand-in for other talkers. vtlp: each track's features are computed with the
    frequency axis warped by up to ±vtlp (`log_mel(warp=)`, another talker's vocal tract).
    focus_voices, focus_share: that share of the tracks speaks with those voices only (the
    shipped model keeps the studio's voices sharp while hearing 84 others). lifter: the
    features' cepstral lifter (`floor_normalised`; segmentation never uses it). features:
    "pooled" (`segment_features`, the MLP's) or "windows" (`segment_windows`, the conv
    net's). end_smooth: the end window's front-end smoothing (windows only; see
    `ConvKeywordClassifier(end_smooth=)`, the model must be made with the same value).
    near_weight: how much more often the near-miss distractors are drawn. onset_pre: the
    first window's lead-in (windows only; `ConvKeywordClassifier(onset_pre=)`). eq_db: each
    track's speech heard through a random smooth channel of up to ±eq_db per band
    (`channel_eq`; another microphone and room than the clips'; measured held out with 6 dB
    and not better, `data/speech/make_model.py`)."""
    if features not in ("pooled", "windows"):
        raise ConfigError(f"unknown features {features!r} (pooled, windows)")
    from demograsp.synth.audio import bundled_clips, compose_speech_track

    library = bundled_clips() if clips is None else dict(clips)
    if voices is not None:
        library = {k: v for k, v in library.items() if k[0] in set(voices)}
    present = {w for _, w in library}
    missing = [k for k in keywords if k not in present]
    if missing:
        raise ConfigError(f"no training clips for keyword(s) {', '.join(missing)}")

    def distractors(lib: dict) -> tuple[list[str], np.ndarray]:
        # words within two letter edits of a keyword (star, stark, top, stock, step, starts,
        # pop, art) are the hard negatives: draw them four times as often
        words = sorted({w for _, w in lib} - set(keywords))
        weight = np.array([near_weight if min(_edit_distance(d, k) for k in keywords) <= 2
                           else 1.0 for d in words])
        return words, weight / weight.sum()

    choices = {"all": distractors(library)}
    focus = None
    if focus_voices is not None and focus_share > 0:
        focus = {k: v for k, v in library.items() if k[0] in set(focus_voices)}
        if not {w for _, w in focus} >= set(keywords):
            raise ConfigError("focus_voices lack a keyword")
        choices["focus"] = distractors(focus)
    rng = np.random.default_rng(seed)
    X, y = [], []
    for _ in range(n_tracks):
        use_focus = focus is not None and rng.random() < focus_share
        lib = focus if use_focus else library
        distract, weight = choices["focus" if use_focus else "all"]
        t, events = 0.3 + rng.uniform(0, 0.5), []
        while t < track_s - 1.2:
            word = keywords[int(rng.integers(len(keywords)))] if rng.random() < 0.5 else \
                distract[int(rng.choice(len(distract), p=weight))]
            events.append((t, word))
            t += rng.uniform(1.0, 2.5)
        snr = None if rng.random() < 0.08 else rng.uniform(0.0, 30.0)
        noise = ("pink", "pink", "babble", "mix")[int(rng.integers(4))]
        audio, truth = compose_speech_track(track_s, events, snr_db=snr, rng=rng,
                                            noise=noise, clips=lib,
                                            rate_jitter=rate_jitter)
        segs = voice_activity(floor_normalised(audio))
        # features of this track as heard by a talker with a longer / shorter vocal tract
        warp = 1.0 + rng.uniform(-vtlp, vtlp) if vtlp else 1.0
        D = floor_normalised(audio, warp=warp, lifter=lifter)
        D_end = floor_normalised(audio, smooth=end_smooth, warp=warp, lifter=lifter) \
            if features == "windows" and end_smooth != FRONT_SMOOTH else None
        if eq_db:
            g = random_channel(rng, eq_db)
            D = channel_eq(D, g)
            D_end = None if D_end is None else channel_eq(D_end, g)
        onsets = np.array([e["onset_s"] for e in truth])
        labels = []
        for a, _ in segs:
            d = onsets - a * HOP / SR
            hit = np.flatnonzero((d > -0.25) & (d < 0.15))
            w = truth[hit[0]]["word"] if hit.size else OTHER
            labels.append(w if (w in keywords or word_classes) else OTHER)
        extra = []
        for e in truth:
            if e["word"] in keywords:
                a = int(round(e["onset_s"] * SR / HOP)) + int(rng.integers(-3, 4))
                b = int(round(e["offset_s"] * SR / HOP)) + int(rng.integers(-5, 6))
                extra.append((max(a, 0), max(b, a + 5)))
                labels.append(e["word"])
        X.append(segment_windows(D, segs + extra, D_end, onset_pre) if features == "windows"
                 else segment_features(D, segs + extra))
        y.extend(labels)
    return np.concatenate(X), np.asarray(y)


def train_keyword_model(out: str | Path | None = None, *, voices=None,
                        keywords=("start", "stop"), n_tracks: int = 300, seed: int = 0,
                        clips=None, vtlp: float = 0.0, rate_jitter: float = 0.12,
                        focus_voices=None, focus_share: float = 0.0, lifter: int = 0,
                        **params) -> KeywordClassifier:
    """Train the segment classifier on synthetic tracks of `voices` (None: every voice in
    `clips`); save it to `out` when given. vtlp, rate_jitter: see make_training_set; params
    go to KeywordClassifier."""
    X, y = make_training_set(n_tracks, voices=voices, keywords=keywords, seed=seed,
                             clips=clips, vtlp=vtlp, rate_jitter=rate_jitter,
                             focus_voices=focus_voices, focus_share=focus_share,
                             lifter=lifter)
    model = KeywordClassifier(seed=seed, lifter=lifter, **params).fit(X, y)
    if out is not None:
        model.save(out)
    return model


# ----------------------------------------------------------------------------- sphinx back-end

FILLERS = ("a", "the", "and", "it", "is", "this", "that", "okay", "now", "go", "up", "good",
           "yes", "no", "there", "here", "box", "book", "bottle", "hand", "take", "star", "top",
           "stock", "stark", "step", "stuff", "shop", "art", "tart", "dog", "on", "off", "one",
           "two", "so", "let", "put", "again", "next")


@functools.lru_cache(maxsize=4)
def _sphinx_decoder(words: tuple[str, ...]):
    import pocketsphinx

    fillers = [f for f in FILLERS if f not in words]
    grammar = ("#JSGF V1.0;\ngrammar kw;\npublic <utt> = <w>;\n<w> = "
               + " | ".join(list(words) + fillers) + ";\n")
    d = pocketsphinx.Decoder(bestpath=False, loglevel="FATAL", lm=None)
    missing = [w for w in words if d.lookup_word(w) is None]
    if missing:
        raise ConfigError(f"word(s) {', '.join(missing)} not in the pocketsphinx dictionary")
    d.add_jsgf_string("kw", grammar)
    d.activate_search("kw")
    return d


def _detect_sphinx(x: np.ndarray, segs, words: tuple[str, ...]) -> list[Word]:
    """Decode each segment as exactly one word of the grammar; the word's time is the
    segment's (the decoder's own word start is often pulled late by a leading filler)."""
    d = _sphinx_decoder(words)
    out: list[Word] = []
    pad = int(0.15 * SR)
    for a, b in segs:
        lo = max(0, a * HOP - pad)
        hi = min(len(x), b * HOP + pad)
        pcm = (np.clip(x[lo:hi], -1, 1) * 32767).astype(np.int16).tobytes()
        d.start_utt()
        d.process_raw(pcm, full_utt=True)
        d.end_utt()
        if d.hyp() is None:
            continue
        for seg in d.seg():
            w = seg.word.split("(")[0]
            if w in words:
                out.append(Word(w, a * HOP / SR, b * HOP / SR, float(seg.prob)))
                break
    return out


# ----------------------------------------------------------------------------- talker adaptation

ADAPT_PRE = 3       # frames before a segment's onset kept for the DTW templates
ADAPT_POST = 10     # frames after its end (a weak final burst)
ADAPT_MAX = 120     # frames (1.2 s): longer segments are cut (a merged word pair)
ADAPT_END = (20, 15)  # frames before / after a segment's end in the "end" window


def segment_sequences(D: np.ndarray, segments: list[tuple[int, int]],
                      post: int = ADAPT_POST, window: str = "whole"
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The segments' floor-normalised energies as zero-padded sequences for DTW:
    (n, ADAPT_MAX, N_MELS) in dB/10, clipped to 0–40 dB (the noise floor is already
    removed, so one talker's word at 20 and at 5 dB differ mostly in the low cells), and
    their lengths. window "whole": from ADAPT_PRE frames before each onset to `post` frames
    after its end; "end": the ADAPT_END frames around its end only (the final burst that
    tells start from star / stark)."""
    n = len(segments)
    if n == 0:
        return np.zeros((0, ADAPT_MAX, N_MELS), np.float32), np.zeros(0, dtype=int)
    T = D.shape[0]
    ends = np.array([b for _, b in segments])
    if window == "end":
        on = np.maximum(ends - ADAPT_END[0], 0)
        off = np.minimum(ends + ADAPT_END[1], T)
    elif window == "whole":
        on = np.maximum(np.array([a for a, _ in segments]) - ADAPT_PRE, 0)
        off = np.minimum(ends + int(post), T)
    else:
        raise ConfigError(f"unknown DTW window {window!r} (whole, end)")
    lens = np.clip(off - on, 1, ADAPT_MAX)
    idx = np.minimum(on[:, None] + np.arange(ADAPT_MAX)[None, :], T - 1)
    X = np.clip(D, 0.0, 40.0).astype(np.float32)[idx] / 10.0
    X *= (np.arange(ADAPT_MAX)[None, :] < lens[:, None])[:, :, None]
    return X, lens


def dtw_distances(seqs: np.ndarray, lens: np.ndarray, pairs_i: np.ndarray,
                  pairs_j: np.ndarray, chunk: int = 256, others: np.ndarray | None = None
                  ) -> np.ndarray:
    """DTW distance of each pair (seqs[pairs_i[p]], others[pairs_j[p]]) (others defaults to
    seqs; Euclidean frame cost, steps (1,0), (0,1), (1,1)), divided by the sum of the two
    lengths so that long and short words compare. Vectorised over the pairs and along each
    anti-diagonal of the cost matrices: the Python loop runs over the diagonals only (in
    chunks of pairs, to bound memory)."""
    others = seqs if others is None else others
    pairs_i, pairs_j = np.asarray(pairs_i, int), np.asarray(pairs_j, int)
    out = np.zeros(len(pairs_i))
    for c0 in range(0, len(pairs_i), chunk):
        pi, pj = pairs_i[c0:c0 + chunk], pairs_j[c0:c0 + chunk]
        li, lj = lens[pi], lens[pj]
        L = int(max(li.max(), lj.max()))
        A, B = seqs[pi, :L], others[pj, :L]                              # (p, L, F)
        cost = np.sqrt(np.maximum(
            (A ** 2).sum(-1)[:, :, None] + (B ** 2).sum(-1)[:, None, :]
            - 2.0 * np.einsum("pif,pjf->pij", A, B), 0.0))              # (p, L, L)
        acc = np.full((len(pi), L + 1, L + 1), np.inf, dtype=np.float32)
        acc[:, 0, 0] = 0.0
        for k in range(2, 2 * L + 1):               # cells (i, j), i + j = k, 1-based
            i = np.arange(max(1, k - L), min(L, k - 1) + 1)
            j = k - i
            best = np.minimum(np.minimum(acc[:, i - 1, j - 1], acc[:, i - 1, j]),
                              acc[:, i, j - 1])
            acc[:, i, j] = cost[:, i - 1, j - 1] + best
        out[c0:c0 + chunk] = acc[np.arange(len(pi)), li, lj] / (li + lj)
    return out


def _band_shift(X: np.ndarray, s: int) -> np.ndarray:
    """X with its mel bands moved up (s > 0) or down by s bands, edges repeated: one band is
    ~8 % of frequency near 2 kHz, the formant shift of a talker ~8 % faster or slower."""
    if s == 0:
        return X
    Y = np.roll(X, s, axis=-1)
    if s > 0:
        Y[..., :s] = X[..., :1]
    else:
        Y[..., s:] = X[..., -1:]
    return Y


def keyword_distances(D: np.ndarray, segments: list[tuple[int, int]], pairs_i, pairs_j,
                      shifts: tuple[int, ...] = (-1, 0, 1), window: str = "whole"
                      ) -> np.ndarray:
    """DTW distance between segments (`dtw_distances` on `segment_sequences`), the smallest
    over mel-band shifts of the second one (`_band_shift`): two utterances of one word at
    slightly different rates / vocal-tract lengths compare as close."""
    X, lens = segment_sequences(D, segments, window=window)
    return np.min([dtw_distances(X, lens, pairs_i, pairs_j, others=_band_shift(X, s))
                   for s in shifts], axis=0)


def adapt_to_talker(D: np.ndarray, segments: list[tuple[int, int]], P: np.ndarray,
                    classes, words, *, threshold: float = 0.7, factor: float = 1.4,
                    min_group: int = 3, window: str = "end") -> np.ndarray:
    """A second pass over one recording of ONE talker: a keyword decision that sounds unlike
    the recording's other decisions of that keyword is doubtful.

    The segments the classifier calls keyword w (p >= threshold) are compared with each
    other by DTW (`keyword_distances`; window "end": the 0.35 s around each segment's end,
    where start / star / stark and stop / stock differ; "whole": the whole word); a segment
    whose median distance to the others is above `factor` times the group's median of these
    medians is demoted below the threshold — the talker's "star" heard as "start" once
    among four real starts. Groups smaller than `min_group` are left alone (no majority).
    Returns the new P (the input is not changed).

    Measured (benchmarks/bench_speech.py, 4 held-out folds x 4 tracks x 60 s per SNR, the
    same fold models of 600 tracks for every row; keyword F1 at 20 / 10 / 5 dB):

        tracks                     classifier          + adapt (end, 1.4)   + adapt (whole, 1.6)
        one talker, seed 0         0.899 0.826 0.775   0.921 0.842 0.776    0.913 0.832 0.781
        one talker, seed 1         0.878 0.806 0.740   0.898 0.835 0.749    0.885 0.808 0.740
        mixed voices, seed 0       0.870 0.780 0.719   0.843 0.776 0.704    0.846 0.783 0.709
        mixed voices, seed 1       0.863 0.779 0.730   0.846 0.743 0.713    0.858 0.758 0.715

    On one-talker tracks it removes false alarms (recall unchanged but for one keyword at
    5 dB); where a track mixes voices (the default benchmark, and studio recordings: each
    word from any studio voice) a voice that says a keyword once is itself the outlier and
    recall drops: on the three demo recordings (`demograsp demo`) the intervals found fall
    from 10/10/10 to 7/9/8. (Window and factor were chosen on the seed-0 one-talker
    tracks; seed 1 is fresh tracks.) Far from F1 0.98 either way: the classifier's errors
    are systematic per voice, and the DTW nearest neighbour of a "start" is a "star" /
    "stark" of the same talker 20–40 % of the time, so templates of the talker's own
    confident segments (kNN relabelling; kNN smoothing of the probabilities by DTW or in
    the networks' hidden space) did no better than the classifier or worse.
    Hence off by default (`detect_words(adapt=...)`)."""
    P = np.array(P, dtype=np.float64, copy=True)
    cls = np.asarray(classes, dtype=str)
    top = P.argmax(axis=1) if len(P) else np.zeros(0, int)
    for w in words:
        if w not in set(cls):
            continue
        c = int(np.flatnonzero(cls == w)[0])
        g = np.flatnonzero((top == c) & (P[:, c] >= threshold))
        if len(g) < max(3, min_group):
            continue
        I, J = np.triu_indices(len(g), 1)
        d = keyword_distances(D, [segments[k] for k in g], I, J, window=window)
        M = np.full((len(g), len(g)), np.nan)
        M[I, J] = d
        M[J, I] = d
        s = np.nanmedian(M, axis=1)
        bad = g[s > factor * np.median(s)]
        P[bad, c] = np.minimum(P[bad, c], threshold * 0.99)
    return P


# ----------------------------------------------------------------------------- public API

GRAMMAR_PENALTY = 2.0   # nats per break of start/stop alternation (`decode_grammar`)
GRAMMAR_FLOOR = 0.1     # lowest keyword probability the grammar may take
GRAMMAR_BONUS = 1.0     # nats for each start closed by a stop (a demonstration is expected)


def detect_words(audio: np.ndarray, sr: int, words=("start", "stop"), *,
                 method: str = "classifier",
                 model: "KeywordClassifier | ConvKeywordClassifier | None" = None,
                 threshold: float | None = None, min_gap_s: float = 0.6,
                 warps: tuple[float, ...] = (1.0,), adapt: bool | dict = False,
                 grammar: float | None = GRAMMAR_PENALTY,
                 grammar_floor: float = GRAMMAR_FLOOR, grammar_bonus: float = GRAMMAR_BONUS,
                 notes: list[str] | None = None) -> list[Word]:
    """Find the keywords in `audio` (any rate), in time order.

    method "classifier" uses `model` (default: the shipped one; it must know every word), and
    alone would report a segment as a keyword when that class's probability is >= threshold
    (score = that probability; None: the model's own `threshold`, 0.7 for the MLP); the
    grammar (below) weighs each probability against that threshold. warps: the classifier's
    probabilities are averaged over features computed with these frequency-axis warps (`log_mel(warp=)`): a talker whose formants sit higher or
    lower is also heard as if normalised to the voices trained on. method "sphinx" decodes
    each segment with pocketsphinx and a grammar. adapt: a second pass on the recording's
    own talker (`adapt_to_talker`; True, or a dict of its options; measured too small a
    gain to be the default). grammar: with two words (start, stop), the decisions are made
    for the whole recording under their alternation (`decode_grammar`, penalty in nats per
    break; None or 0: each utterance alone); what it decided differently is appended to
    `notes` when a list is given."""
    words = tuple(str(w).lower() for w in words)
    x = prepare(audio, sr)
    D = floor_normalised(x)
    segs = voice_activity(D)
    if method == "sphinx":
        return merge_close(_detect_sphinx(x, segs, words), min_gap_s)
    if method != "classifier":
        raise ConfigError(f"unknown speech method {method!r} (classifier, sphinx)")
    model = default_model() if model is None else model
    unknown = [w for w in words if w not in set(model.classes_)]
    if unknown:
        known = ", ".join(c for c in model.classes_ if c != OTHER)
        raise ConfigError(f"the keyword model knows {known}"
                          f", not {', '.join(unknown)}: train one (speech.train_keyword_model) "
                          f"or use method='sphinx'")
    if not segs:
        return []
    if threshold is None:
        threshold = float(getattr(model, "threshold", 0.7))
    lifter = getattr(model, "lifter", 0)
    P = np.mean([model.predict_proba(model_features(
        model, D if (w == 1.0 and not lifter) else floor_normalised(x, warp=w, lifter=lifter),
        segs, x, w)) for w in warps], axis=0)
    if adapt:
        P = adapt_to_talker(D, segs, P, model.classes_, words, threshold=threshold,
                            **(adapt if isinstance(adapt, dict) else {}))
    cls = list(model.classes_)
    if grammar and len(words) == 2:
        return decode_grammar(segs, P, cls, words, threshold=threshold, penalty=grammar,
                              floor=grammar_floor, pair_bonus=grammar_bonus,
                              min_gap_s=min_gap_s, notes=notes)
    out = []
    for (a, b), p in zip(segs, P):
        k = int(np.argmax(p))
        if cls[k] in words and p[k] >= threshold:
            out.append(Word(cls[k], a * HOP / SR, b * HOP / SR, float(p[k])))
    return merge_close(out, min_gap_s)


def _utterances(segs: list[tuple[int, int]], min_gap_s: float) -> list[list[int]]:
    """Indices of the segments of each utterance: segments whose onsets follow each other by
    less than `min_gap_s` (a word split at a stop closure) are one (as `merge_close`)."""
    groups: list[list[int]] = []
    for i, (a, _) in enumerate(segs):
        if groups and (a - segs[groups[-1][0]][0]) * HOP / SR < min_gap_s:
            groups[-1].append(i)
        else:
            groups.append([i])
    return groups


def decode_grammar(segs: list[tuple[int, int]], P: np.ndarray, classes, words, *,
                   threshold: float = 0.5, penalty: float = GRAMMAR_PENALTY,
                   floor: float = GRAMMAR_FLOOR, pair_bonus: float = GRAMMAR_BONUS,
                   min_gap_s: float = 0.6, notes: list[str] | None = None) -> list[Word]:
    """Keyword decisions for a whole recording under the start/stop grammar (Viterbi).

    Why: a demonstrator alternates "start" and "stop". Deciding each utterance alone, a
    "stark" heard as "start" just before the real one, or a real "stop" whose probability fell
    to 0.3 in noise, breaks that alternation; knowing it, a listener would not hear them so.
    Each utterance u is labelled start, stop or other; labelling it keyword k earns its
    log-odds against the threshold, logit(q_u,k) - logit(threshold) (q: the class probability,
    the best over the utterance's segments). Every break of the grammar — a start while one
    is open, a stop with none open, a start left open at the end — costs `penalty` (nats),
    and every start closed by a stop earns `pair_bonus` (the recording is expected to hold
    demonstrations: a weak start followed by a weak stop is more likely one than two
    distractors). With penalty and bonus 0 this is exactly the per-utterance rule. The best
    labelling keeps a confident break (a demonstrator who restarts is still reported by
    `pair_intervals`), drops a weak keyword that breaks it and takes a weak one (q >= floor)
    that mends it. Nothing is silent: each decision that differs from the per-utterance
    rule is appended to `notes` (when a list is given) with its time and probability."""
    if not (penalty >= 0 and pair_bonus >= 0 and 0 <= floor < 1):
        raise ConfigError(f"start/stop grammar: penalty ({penalty}) and pair bonus "
                          f"({pair_bonus}) must be >= 0 nats and the floor ({floor}) in [0, 1)")
    start_w, stop_w = words
    ks = [list(classes).index(start_w), list(classes).index(stop_w)]
    groups = _utterances(segs, min_gap_s)
    n = len(groups)
    if n == 0:
        return []
    q = np.array([[P[g, k].max() for k in ks] for g in groups])          # (n, 2)
    eps = 1e-6
    qc = np.clip(q, eps, 1 - eps)
    thr = float(np.clip(threshold, eps, 1 - eps))
    gain = np.log(qc / (1 - qc)) - np.log(thr / (1 - thr))
    gain[q < floor] = -np.inf                       # too unlike the word to be taken at all
    # the per-utterance rule: some segment's most probable class is k, at >= threshold
    alone_ok = np.array([[bool(((P[g].argmax(axis=1) == k) & (P[g, k] >= threshold)).any())
                          for k in ks] for g in groups])
    # states: 0 idle, 1 open; score[u, s] best total after utterance u ending in state s
    NEG = -np.inf
    score = np.full((n + 1, 2), NEG)
    score[0, 0] = 0.0
    back = np.zeros((n + 1, 2, 2), int)               # (previous state, label 0/1/2)
    for u in range(n):
        for s in (0, 1):
            base = score[u, s]
            if base == NEG:
                continue
            # other: state unchanged
            opts = [(s, 0, base)]
            # start: opens (a break if one is open already)
            opts.append((1, 1, base + gain[u, 0] - (penalty if s == 1 else 0.0)))
            # stop: closes an open one (a break if none is open)
            opts.append((0, 2, base + gain[u, 1] + (pair_bonus if s == 1 else -penalty)))
            for ns, lab, val in opts:
                if val > score[u + 1, ns]:
                    score[u + 1, ns] = val
                    back[u + 1, ns] = (s, lab)
    final = np.array([score[n, 0], score[n, 1] - penalty])
    s = int(np.argmax(final))
    labels = np.zeros(n, int)
    for u in range(n, 0, -1):
        prev, lab = back[u, s]
        labels[u - 1] = lab
        s = int(prev)
    def said(L: int) -> str:
        return "other word" if L == 0 else f"'{words[L - 1]}'"

    out: list[Word] = []
    for u, g in enumerate(groups):
        alone = [j for j in (0, 1) if alone_ok[u, j]]
        alone_lab = 1 + max(alone, key=lambda j: q[u, j]) if alone else 0
        lab = int(labels[u])
        t0 = segs[g[0]][0] * HOP / SR
        if lab:
            j = lab - 1
            # onset: the first segment of the utterance with comparable evidence for the word
            first = next(x for x in g if P[x, ks[j]] >= 0.5 * q[u, j])
            t0 = segs[first][0] * HOP / SR
            out.append(Word(words[j], t0, max(segs[x][1] for x in g) * HOP / SR,
                            float(q[u, j])))
        if notes is not None and lab != alone_lab:
            pj = q[u, (lab or alone_lab) - 1]
            notes.append(f"{t0:.2f} s: heard as {said(lab)} rather than {said(alone_lab)} "
                         f"(p {pj:.2f}, threshold {threshold:.2f}) to keep start/stop "
                         f"alternating")
    return out


def merge_close(found: list[Word], min_gap_s: float = 0.6) -> list[Word]:
    """One word per utterance: detections whose onsets are closer than `min_gap_s` (a word the
    segmenter split at a stop closure) become one, with the earliest onset, the latest offset
    and the word and score of the most confident part."""
    out: list[Word] = []
    for w in sorted(found, key=lambda w: w.onset_s):
        if out and w.onset_s - out[-1].onset_s < min_gap_s:
            prev = out[-1]
            best = prev if prev.score >= w.score else w
            out[-1] = Word(best.word, prev.onset_s, max(prev.offset_s, w.offset_s), best.score)
        else:
            out.append(w)
    return out


def pair_intervals(words: list[Word], min_s: float = 0.5, max_s: float = 60.0,
                   start_word: str = "start", stop_word: str = "stop"
                   ) -> tuple[list[Interval], list[str]]:
    """Demonstrations from timed words: a start opens, the next stop closes.

    Never invents an interval. Warnings (strings naming the time): a start while one is open
    (the earlier one is dropped — the demonstrator restarted), a stop with no open start, a
    start never closed, and an interval shorter than min_s or longer than max_s (dropped)."""
    intervals: list[Interval] = []
    warnings: list[str] = []
    open_w: Word | None = None
    for w in sorted(words, key=lambda w: w.onset_s):
        if w.word == start_word:
            if open_w is not None:
                warnings.append(f"repeated '{start_word}' at {w.onset_s:.2f} s: the one at "
                                f"{open_w.onset_s:.2f} s was never closed and is dropped")
            open_w = w
        elif w.word == stop_word:
            if open_w is None:
                warnings.append(f"'{stop_word}' at {w.onset_s:.2f} s without an open "
                                f"'{start_word}': ignored")
                continue
            length = w.onset_s - open_w.onset_s
            if length < min_s:
                warnings.append(f"interval {open_w.onset_s:.2f}-{w.onset_s:.2f} s is shorter "
                                f"than {min_s:g} s: dropped")
            elif length > max_s:
                warnings.append(f"interval {open_w.onset_s:.2f}-{w.onset_s:.2f} s is longer "
                                f"than {max_s:g} s: dropped")
            else:
                intervals.append(Interval(open_w.onset_s, w.onset_s, open_w.score, w.score))
            open_w = None
    if open_w is not None:
        warnings.append(f"'{start_word}' at {open_w.onset_s:.2f} s is never closed by "
                        f"'{stop_word}': dropped")
    return intervals, warnings


def segment_file(path: str | Path, *, words=("start", "stop"), min_s: float = 0.5,
                 max_s: float = 60.0, method: str = "classifier",
                 threshold: float | None = None,
                 model: "KeywordClassifier | ConvKeywordClassifier | str | Path | None" = None,
                 grammar: float | None = GRAMMAR_PENALTY
                 ) -> tuple[list[Interval], list[str]]:
    """Demonstration intervals of a WAV file (any rate, mono or stereo); model: a
    KeywordClassifier or its .npz (default: the shipped one). The warnings also say where
    the start/stop grammar (`decode_grammar`; None: off) heard a word differently from its
    classifier alone."""
    from demograsp.io import read_wav

    x, sr = read_wav(path)
    if x.size == 0:
        return [], [f"{path}: audio is empty"]
    if isinstance(model, (str, Path)):
        model = load_keyword_model(model)
    notes: list[str] = []
    found = detect_words(x, sr, words, method=method, threshold=threshold, model=model,
                         grammar=grammar, notes=notes)
    intervals, warnings = pair_intervals(found, min_s, max_s, start_word=words[0],
                                         stop_word=words[1])
    return intervals, notes + warnings
