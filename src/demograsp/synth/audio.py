"""The studio's speech track: spoken words placed at chosen times in coloured noise.

Why: demonstrations are cut by the spoken words "start" and "stop" (paper §III; SPEC §5). The
studio needs an audio track with those words (and distractor words between demonstrations) at a
known time and a chosen signal-to-noise ratio, so speech segmentation can be scored against
ground truth. Words come from the bundled clips (`demograsp/data/speech/clips`, several flite and
espeak-ng voices, see its README); each placement gets a random voice, speaking rate (±8 %) and
gain (±3 dB) from the caller's Generator. Noise is pink (1/f) or "babble" (scrambled, overlapped,
time-reversed speech — speech-like spectrum, no words), scaled to `snr_db` below the speech level
(RMS over the words' active samples), over a −60 dBFS white floor so no sample is an exact
digital zero (FIELD-NOTES: zero padding breaks recognisers).
"""

from __future__ import annotations

import functools
from fractions import Fraction
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.signal import resample_poly

from demograsp.errors import DemograspError

CLIP_SR = 16000
KEYWORDS = ("start", "stop")
SPEECH_DBFS = -20.0  # active-speech RMS level of every word before the gain jitter
FLOOR_DBFS = -60.0


def clips_dir() -> Path:
    """Folder of the bundled word clips (`<voice>__<word>.wav`, 16 kHz mono)."""
    return Path(str(resources.files("demograsp") / "data" / "speech" / "clips"))


@functools.lru_cache(maxsize=1)
def _bundled() -> dict[tuple[str, str], np.ndarray]:
    from scipy.io import wavfile

    d = clips_dir()
    out: dict[tuple[str, str], np.ndarray] = {}
    for p in sorted(d.glob("*__*.wav")):
        voice, word = p.stem.split("__", 1)
        sr, data = wavfile.read(p)
        if sr != CLIP_SR:
            raise DemograspError(f"clip sample rate {sr}, expected {CLIP_SR}", p)
        x = data.astype(np.float32) / 32768.0
        x.setflags(write=False)
        out[(voice, word.replace("_", " "))] = x
    if not out:
        raise DemograspError("no word clips found (package data missing?)", d)
    return out


def bundled_clips() -> dict[tuple[str, str], np.ndarray]:
    """All bundled clips as {(voice, word): float32 samples at 16 kHz} (read-only arrays)."""
    return dict(_bundled())


def voices() -> list[str]:
    """Names of the bundled voices, e.g. 'flite-slt', 'espeak-en-us-m3'."""
    return sorted({v for v, _ in _bundled()})


def words() -> list[str]:
    """Every word with a bundled clip."""
    return sorted({w for _, w in _bundled()})


def distractor_words() -> list[str]:
    """Bundled words that are not the default keywords (similar-sounding ones included)."""
    return [w for w in words() if w not in KEYWORDS]


def active_bounds(x: np.ndarray, sr: int, rel_db: float = -40.0) -> tuple[int, int]:
    """First and one-past-last sample of the 10 ms frames within `rel_db` of the loudest frame:
    where the word audibly begins and ends inside a clip."""
    hop = max(1, sr // 100)
    n = max(1, len(x) // hop)
    frames = np.pad(x, (0, max(0, n * hop - len(x))))[: n * hop].reshape(n, hop)
    rms = np.sqrt(np.mean(frames.astype(np.float64) ** 2, axis=1) + 1e-20)
    on = np.flatnonzero(20 * np.log10(rms / rms.max()) > rel_db)
    return int(on[0] * hop), int(min(len(x), (on[-1] + 1) * hop))


def pink_noise(n: int, rng: np.random.Generator) -> np.ndarray:
    """Unit-RMS pink (1/f power) noise of n samples, shaped in the frequency domain."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.arange(spec.size, dtype=float)
    f[0] = 1.0
    x = np.fft.irfft(spec / np.sqrt(f), n)
    return x / (np.sqrt(np.mean(x ** 2)) + 1e-20)


def babble_noise(n: int, rng: np.random.Generator, sr: int = CLIP_SR,
                 talkers: int = 6) -> np.ndarray:
    """Unit-RMS babble: many time-reversed bundled clips overlapped at random (no real words)."""
    clips = list(_bundled().values())
    m = int(np.ceil(n * CLIP_SR / sr)) + 1
    out = np.zeros(m)
    count = int(talkers * m / (0.45 * CLIP_SR)) + 1
    for _ in range(count):
        c = clips[rng.integers(len(clips))][::-1]
        a = int(rng.integers(-len(c) + 1, m))
        lo, hi = max(a, 0), min(a + len(c), m)
        out[lo:hi] += c[lo - a:hi - a] * rng.uniform(0.5, 1.0)
    out = _resample(out, sr, CLIP_SR)[:n]
    out = np.pad(out, (0, n - len(out)))
    out += 0.05 * pink_noise(n, rng)  # fill the gaps between babble
    return out / (np.sqrt(np.mean(out ** 2)) + 1e-20)


def _resample(x: np.ndarray, up: int, down: int) -> np.ndarray:
    g = np.gcd(up, down)
    return resample_poly(x, up // g, down // g) if up != down else x


def compose_speech_track(duration_s: float, events, *, snr_db: float | None = 20.0,
                         rng: np.random.Generator | int | None = None, sr: int = 16000,
                         voices: list[str] | tuple[str, ...] | None = None,
                         noise: str = "pink",
                         clips: dict[tuple[str, str], np.ndarray] | None = None,
                         rate_jitter: float = 0.08, gain_jitter_db: float = 3.0,
                         ) -> tuple[np.ndarray, list[dict]]:
    """Render words at given onsets in noise.

    events: iterable of (onset_s, word); onset_s is where the word audibly begins. Returns
    float32 mono audio of round(duration_s * sr) samples and, per event in the given order,
    {word, onset_s, offset_s, voice}. snr_db is the speech-to-noise ratio (active-speech RMS
    over noise RMS); None or inf gives clean speech over the −60 dBFS floor. noise: 'pink',
    'babble' or 'mix' (both, equal power). clips: extra or replacement clips
    {(voice, word): samples at 16 kHz} (e.g. real recordings); voices limits the choice.
    """
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(0 if rng is None else rng)
    if duration_s <= 0 or sr <= 0:
        raise DemograspError(f"duration_s ({duration_s}) and sr ({sr}) must be > 0",
                             "compose_speech_track")
    library = dict(_bundled()) if clips is None else dict(clips)
    if voices is not None:
        wanted = set(voices)
        library = {k: v for k, v in library.items() if k[0] in wanted}
        if not library:
            raise DemograspError(f"no clips for voices {sorted(wanted)}; bundled: "
                                 f"{', '.join(sorted({v for v, _ in _bundled()}))}",
                                 "compose_speech_track")
    by_word: dict[str, list[str]] = {}
    for v, w in sorted(library):
        by_word.setdefault(w, []).append(v)

    n = int(round(duration_s * sr))
    speech = np.zeros(n)
    active = np.zeros(n, dtype=bool)
    out_events: list[dict] = []
    target = 10 ** (SPEECH_DBFS / 20)
    for onset_s, word in events:
        word = str(word).lower()
        if word not in by_word:
            raise DemograspError(f"no clip for word {word!r}; available: "
                                 f"{', '.join(sorted(by_word))}", "compose_speech_track")
        vs = by_word[word]
        voice = vs[int(rng.integers(len(vs)))]
        clip = np.asarray(library[(voice, word)], dtype=np.float64)
        rate = 1.0 + rng.uniform(-rate_jitter, rate_jitter)
        # resample to sr and change the speaking rate in one step (pitch follows, like a
        # slightly faster or slower talker)
        ratio = Fraction(sr / (CLIP_SR * rate)).limit_denominator(64)
        c = _resample(clip, ratio.numerator, ratio.denominator)
        rate = CLIP_SR / sr * ratio.denominator / ratio.numerator
        a0, a1 = active_bounds(c, sr)
        rms = np.sqrt(np.mean(c[a0:a1] ** 2)) + 1e-20
        c = c * target / rms * 10 ** (rng.uniform(-gain_jitter_db, gain_jitter_db) / 20)
        start = int(round(float(onset_s) * sr)) - a0
        lo, hi = max(start, 0), min(start + len(c), n)
        if hi > lo:
            speech[lo:hi] += c[lo - start:hi - start]
            active[max(start + a0, 0):max(min(start + a1, n), 0)] = True
        out_events.append({"word": word, "onset_s": (start + a0) / sr,
                           "offset_s": (start + a1) / sr, "voice": voice})

    x = speech
    if snr_db is not None and np.isfinite(snr_db):
        level = np.sqrt(np.mean(speech[active] ** 2)) if active.any() else target
        if noise == "pink":
            nz = pink_noise(n, rng)
        elif noise == "babble":
            nz = babble_noise(n, rng, sr)
        elif noise == "mix":
            nz = (pink_noise(n, rng) + babble_noise(n, rng, sr)) / np.sqrt(2)
        else:
            raise DemograspError(f"unknown noise {noise!r} (pink, babble, mix)",
                                 "compose_speech_track")
        x = x + nz * level / 10 ** (snr_db / 20)
    x = x + rng.standard_normal(n) * 10 ** (FLOOR_DBFS / 20)
    peak = np.abs(x).max()
    if peak > 0.99:
        x = x * (0.99 / peak)
    return x.astype(np.float32), out_events
