"""Generate the bundled word clips (development time only; users never need to run this).

Why: the studio's speech track and the keyword classifier need spoken "start", "stop" and
distractor words in several voices, without downloads and without recording people. Debian's
`flite` (CMU, BSD-like licence) and `espeak-ng` (GPL-3; the generated audio is program output,
not a derivative of the program) speak each word to WAV; this script trims the silence, resamples
to 16 kHz mono, peak-normalises and writes `clips/<voice>__<word>.wav` (16-bit PCM).

Run once, from the repository root:

    apt-get install flite espeak-ng        # development machine only
    python src/demograsp/data/speech/make_clips.py

The output is deterministic for a given flite / espeak-ng version. Keep the total < 2 MB.
"""

from __future__ import annotations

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
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "w.wav"
        subprocess.run([c.format(word=word, out=out) for c in cmd], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        sr, data = wavfile.read(out)
    x = data.astype(np.float64) / 32768.0
    if x.ndim == 2:
        x = x.mean(axis=1)
    if sr != SR:
        g = np.gcd(sr, SR)
        x = resample_poly(x, SR // g, sr // g)
    x = trim(x - x.mean(), SR)
    return x / np.abs(x).max() * 0.9


def main() -> int:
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
