"""Generate the bundled word clips (development time only; users never need to run this).

Why: the studio's speech track and the keyword classifier need spoken "start", "stop" and
distractor words in several voices, without downloads and without recording people. Debian's
`flite` (CMU, BSD-like licence) and `espeak-ng` (GPL-3; the generated audio is program output,
not a derivative of the program) speak each word to WAV; this script trims the silence, resamples
to 16 kHz mono, peak-normalises and writes `clips/<voice>__<word>.wav` (16-bit PCM).

Run once, from the repository root:

    apt-get install flite espeak-ng        # development machine only
    python src/demograsp/data/speech/make_clips.py            # clips/ (the studio's voices)
    python src/demograsp/data/speech/make_clips.py --extra    # train_clips.npz
    apt-get install festival festvox-kdlpc16k ...   # see FESTIVAL below; optional
    python src/demograsp/data/speech/make_clips.py --extra --festival   # + 22 festival voices

`--extra` writes the *training-only* voices `train_clips.npz`: 64 espeak-ng voices (8 English
accents x variants, random pitch and speed) and 20 flite voices (5 voices x duration / pitch
settings), the keywords and the similar-sounding words only. Why: a classifier trained on the
8 studio voices did not generalise to voices it had never heard (held-out F1 0.66 at 10 dB);
many more voices did. They are not studio voices (the studio's tracks stay as they were); they
are stored mu-law (8 bit, 16 kHz) in one compressed npz (~3 MB). The output is deterministic for
a given flite / espeak-ng version. The codes are now written xz-compressed (`mulaw_xz`); the
shipped file still holds them as the older plain `mulaw` array (same codes; both are read).
`--festival` (not in the shipped file; see README.md) adds other recorded speakers. Keep
clips/ < 2 MB.
"""

from __future__ import annotations

import lzma
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.io import wavfile
from scipy.signal import resample_poly

SR = 16000
HERE = Path(__file__).resolve().parent
OUT = HERE / "clips"

KEYWORDS = ["start", "stop"]
# similar-sounding distractors first, then words a demonstrator might say between demos
DISTRACTORS = ["star", "top", "stark", "stock", "step",
               "okay", "bottle", "box", "book", "go", "up", "good"]
WORDS = KEYWORDS + DISTRACTORS

# voice name -> command producing a WAV at {out} for {word}
VOICES: dict[str, list[str]] = {
    "flite-kal16": ["flite", "-voice", "kal16", "-t", "{word}", "-o", "{out}"],
    "flite-awb": ["flite", "-voice", "awb", "-t", "{word}", "-o", "{out}"],
    "flite-rms": ["flite", "-voice", "rms", "-t", "{word}", "-o", "{out}"],
    "flite-slt": ["flite", "-voice", "slt", "-t", "{word}", "-o", "{out}"],
    "espeak-en-us-m3": ["espeak-ng", "-v", "en-us+m3", "-s", "150", "-w", "{out}", "{word}"],
    "espeak-en-gb-f3": ["espeak-ng", "-v", "en-gb+f3", "-s", "140", "-w", "{out}", "{word}"],
    "espeak-en-scotland-m1": ["espeak-ng", "-v", "en-gb-scotland+m1", "-s", "160",
                              "-w", "{out}", "{word}"],
    "espeak-en-029-f2": ["espeak-ng", "-v", "en-029+f2", "-s", "150", "-w", "{out}", "{word}"],
}


def trim(x: np.ndarray, sr: int, margin_s: float = 0.02, rel_db: float = -40.0) -> np.ndarray:
    """Cut leading/trailing silence: keep from the first to the last 10 ms frame whose RMS is
    within `rel_db` of the loudest frame, plus a small margin."""
    hop = sr // 100
    n = len(x) // hop
    rms = np.sqrt(np.mean(x[: n * hop].reshape(n, hop) ** 2, axis=1) + 1e-12)
    on = np.flatnonzero(20 * np.log10(rms / rms.max()) > rel_db)
    a = max(0, on[0] * hop - int(margin_s * sr))
    b = min(len(x), (on[-1] + 1) * hop + int(margin_s * sr))
    return x[a:b]


def synth(cmd: list[str], word: str) -> np.ndarray:
    """Run a TTS command for one word; a command with "{stdin}" gets the word on its standard
    input instead (festival's text2wave)."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "w.wav"
        stdin = word.encode() if "{stdin}" in cmd else None
        subprocess.run([c.format(word=word, out=out) for c in cmd if c != "{stdin}"],
                       check=True, input=stdin, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        sr, data = wavfile.read(out)
    x = data.astype(np.float64) / 32768.0
    if x.ndim == 2:
        x = x.mean(axis=1)
    if sr != SR:
        g = np.gcd(sr, SR)
        x = resample_poly(x, SR // g, sr // g)
    x = trim(x - x.mean(), SR)
    return x / np.abs(x).max() * 0.9


# training-only voices: 8 espeak-ng accents x a random variant, pitch and speed; flite voices with
# random duration stretch and mean pitch
EXTRA_WORDS = KEYWORDS + ["star", "top", "stark", "stock", "step"]
ACCENTS = ["en-us", "en-gb", "en-gb-scotland", "en-gb-x-gbclan", "en-gb-x-rp", "en-gb-x-gbcwmd",
           "en-029", "en-us-nyc"]
VARIANTS = ["m1", "m2", "m3", "m4", "m5", "m6", "m7", "f1", "f2", "f3", "f4", "f5", "klatt",
            "klatt2", "klatt3", "klatt4", "Andy", "Annie", "belinda", "benjamin", "david", "ed",
            "edward", "john", "linda", "max", "michel", "norbert", "paul", "robert", "steph",
            "travis", "victor", "zac", "aunty", "quincy"]


def extra_voices(seed: int = 2026) -> dict[str, list[str]]:
    """Training-only voice name -> command. espeak names are `xe-<accent>+<variant>-p<pitch>-
    s<speed>`, flite ones `xf-<voice>-d<stretch>-f<f0>` (the benchmark excludes from training
    every voice that shares an accent, a variant or a flite voice with a held-out voice)."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[str]] = {}
    for i in range(64):
        acc = ACCENTS[i % len(ACCENTS)]
        var = VARIANTS[int(rng.integers(len(VARIANTS)))]
        p, s = int(rng.integers(20, 80)), int(rng.integers(125, 180))
        out[f"xe-{acc}+{var}-p{p}-s{s}"] = ["espeak-ng", "-v", f"{acc}+{var}", "-p", str(p),
                                            "-s", str(s), "-w", "{out}", "{word}"]
    for fl in ["kal", "kal16", "awb", "rms", "slt"]:
        for _ in range(4):
            ds, f0 = round(float(rng.uniform(0.85, 1.3)), 2), int(rng.integers(90, 230))
            out[f"xf-{fl}-d{ds}-f{f0}"] = ["flite", "-voice", fl, "--setf",
                                           f"duration_stretch={ds}", "--setf",
                                           f"int_f0_target_mean={f0}", "-t", "{word}",
                                           "-o", "{out}"]
    return out


# festival voices (Debian festvox-* packages), training only: other recorded speakers than
# flite's. Name -> (festival voice function, respelling of the words or None for English).
# kal and slt are the speakers of flite's kal/slt voices (the benchmark tags them so).
HARD_WORDS = ["stuck", "art", "pop"]          # more near-misses of start / stop
ENGLISH_HARD = ["starts", "stopped"]
_LATIN = {"stock": "stok", "stuck": "stak"}
_CYRILLIC = {"start": "старт", "stop": "стоп", "star": "стар", "top": "топ", "stark": "старк",
             "stock": "сток", "step": "стэп", "stuck": "стак", "art": "арт", "pop": "поп"}
FESTIVAL: dict[str, tuple[str, dict | None]] = {
    "kal": ("voice_kal_diphone", None), "ked": ("voice_ked_diphone", None),
    "slt": ("voice_cmu_us_slt_arctic_hts", None),
    "it-lp": ("voice_lp_diphone", _LATIN), "it-pc": ("voice_pc_diphone", _LATIN),
    "ru-nsh": ("voice_msu_ru_nsh_clunits", _CYRILLIC),
    "fi-lj": ("voice_suo_fi_lj_diphone", _LATIN), "fi-mv": ("voice_hy_fi_mv_diphone", _LATIN),
    "cs-dita": ("voice_czech_dita", _LATIN), "cs-machac": ("voice_czech_machac", _LATIN),
    "cs-krb": ("voice_czech_krb", _LATIN), "cs-ph": ("voice_czech_ph", _LATIN),
}
FESTIVAL_STRETCH = (0.9, 1.2)
FIXED_DURATION = {"slt", "ru-nsh"}   # HTS / clunits voices ignore Duration_Stretch: one copy


def festival_voices() -> dict[str, tuple[list[str], dict | None]]:
    """Training-only festival voice name `xv-<voice>-d<stretch>` -> (command, respelling)."""
    out = {}
    for name, (fn, spell) in FESTIVAL.items():
        for ds in FESTIVAL_STRETCH[:1] if name in FIXED_DURATION else FESTIVAL_STRETCH:
            out[f"xv-{name}-d{ds}"] = (["text2wave", "-eval", f"({fn})", "-eval",
                                        f"(Parameter.set 'Duration_Stretch {ds})",
                                        "-o", "{out}", "{stdin}"], spell)
    return out


def mulaw_encode(x: np.ndarray, mu: int = 255) -> np.ndarray:
    """float in [-1, 1] -> int8 mu-law codes (G.711-style curve; ~38 dB SNR, far below the
    0–30 dB noise the classifier is trained in)."""
    y = np.sign(x) * np.log1p(mu * np.abs(np.clip(x, -1, 1))) / np.log1p(mu)
    return np.round(y * 127).astype(np.int8)


def main_extra(out: Path = HERE / "train_clips.npz", festival: bool = False) -> int:
    """The training-only voices; festival: also the festival voices (`festival_voices`, needs
    Debian's festival and festvox-* packages; not in the shipped file — see README.md)."""
    names, words, codes = [], [], []
    for voice, cmd in extra_voices().items():
        for word in EXTRA_WORDS:
            names.append(voice)
            words.append(word)
            codes.append(mulaw_encode(synth(cmd, word)))
    for voice, (cmd, spell) in (festival_voices() if festival else {}).items():
        for word in EXTRA_WORDS + HARD_WORDS + (ENGLISH_HARD if spell is None else []):
            names.append(voice)
            words.append(word)
            codes.append(mulaw_encode(synth(cmd, (spell or {}).get(word, word))))
    lengths = np.array([len(c) for c in codes])
    tmp = out.with_suffix(".tmp.npz")
    # the codes as one xz stream (30 % smaller than the npz's own deflate: the package data
    # stays under 6 MB)
    xz = lzma.compress(np.concatenate(codes).tobytes(), preset=9 | lzma.PRESET_EXTREME)
    np.savez_compressed(tmp, voices=np.array(names), words=np.array(words),
                        lengths=lengths, mulaw_xz=np.frombuffer(xz, np.uint8))
    tmp.replace(out)
    print(f"{len(codes)} training clips, {out.stat().st_size / 1e6:.2f} MB in {out}",
          file=sys.stderr)
    return 0


def main() -> int:
    if "--extra" in sys.argv[1:]:
        return main_extra(festival="--festival" in sys.argv[1:])
    OUT.mkdir(exist_ok=True)
    total = 0
    for voice, cmd in VOICES.items():
        for word in WORDS:
            x = synth(cmd, word)
            path = OUT / f"{voice}__{word.replace(' ', '_')}.wav"
            wavfile.write(path, SR, np.round(x * 32767).astype(np.int16))
            total += path.stat().st_size
    print(f"{len(VOICES) * len(WORDS)} clips, {total / 1e6:.2f} MB in {OUT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
