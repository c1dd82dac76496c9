"""Contact sheet of a recording: both views at chosen frames with the truth drawn on them.

Why: a person should see at a glance whether a studio recording is plausible and whether the
truth sits on the hand (palm centre = cross, mask ellipse = 2-sigma ellipse of the hand mask's
covariance), and where the demonstrations are in time (bars from "start" to "stop" over the
audio envelope). Works on any recording; truth overlays only when it has truth/.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from demograsp.io import atomic_path
from demograsp.recording import Recording


def _ellipse(img: np.ndarray, c: tuple[float, float], cov: np.ndarray, color, scale: float
             ) -> None:
    if not np.all(np.isfinite(cov)) or not np.all(np.isfinite(c)):
        return
    evals, evecs = np.linalg.eigh(cov)
    evals = np.maximum(evals, 1e-6)
    ang = np.degrees(np.arctan2(evecs[1, 1], evecs[0, 1]))
    axes = (2 * np.sqrt(evals[1]) * scale, 2 * np.sqrt(evals[0]) * scale)
    cv2.ellipse(img, (int(round(c[0] * scale)), int(round(c[1] * scale))),
                (max(1, int(round(axes[0]))), max(1, int(round(axes[1])))), ang, 0, 360,
                color, 1, cv2.LINE_AA)


def pick_frames(rec: Recording, n: int = 6) -> list[int]:
    """Frames worth looking at: through the first demonstrations (reach, grasp, retreat) when
    there is truth, else evenly spread."""
    if rec.has_truth:
        d = rec.truth().demos
        if len(d["start_s"]) and "reach_start_s" in d:
            k = min(len(d["start_s"]), max(1, n // 3))
            times = []
            for i in range(k):
                a, g = float(d["reach_start_s"][i]), float(d["grasp_s"][i])
                times += [a + 0.5 * (g - a), g + 0.1, float(d["retreat_s"][i]) + 0.3]
            times = [0.0] + times
            idx = sorted({min(rec.n_frames - 1, int(round(x * rec.fps))) for x in times})
            return idx[:n]
    return [int(i) for i in np.linspace(0, rec.n_frames - 1, n)]


def contact_sheet(recording: str | Path, out: str | Path, frames: list[int] | None = None,
                  scale: float | None = None) -> Path:
    """Write a PNG contact sheet of `recording` to `out`."""
    rec = Recording.open(recording)
    idx = frames or pick_frames(rec)
    L, R = rec.read_frames(idx)
    truth = rec.truth() if rec.has_truth else None
    w, h = rec.camera.image_size
    scale = scale or (2.0 if w <= 200 else 1.5 if w <= 400 else 1.0)
    rows = []
    for k, i in enumerate(idx):
        tiles = []
        for view, img in (("l", L[k]), ("r", R[k])):
            tile = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            if truth is not None:
                f = truth.frames
                c = (float(f[f"{view}_mx"][i]), float(f[f"{view}_my"][i]))
                cov = np.array([[f[f"{view}_cov_xx"][i], f[f"{view}_cov_xy"][i]],
                                [f[f"{view}_cov_xy"][i], f[f"{view}_cov_yy"][i]]], float)
                _ellipse(tile, c, cov, (0, 255, 255), scale)
                px, py = float(f[f"{view}x"][i]), float(f[f"{view}y"][i])
                if np.isfinite(px) and np.isfinite(py):
                    cv2.drawMarker(tile, (int(round(px * scale)), int(round(py * scale))),
                                   (0, 0, 255), cv2.MARKER_CROSS, 12, 2)
                label = f"{i} t={i / rec.fps:.2f}s {view.upper()}"
                if "phase" in f:
                    label += f" {f['phase'][i]} {f['grasp_type'][i]}"
            else:
                label = f"{i} t={i / rec.fps:.2f}s {view.upper()}"
            (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
            cv2.rectangle(tile, (0, 0), (tw + 6, th + 8), (0, 0, 0), -1)
            cv2.putText(tile, label, (3, th + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.hstack(tiles))
    sheet = np.vstack(rows)
    sheet = np.vstack([sheet, _timeline_strip(rec, truth, sheet.shape[1])])
    with atomic_path(out, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), sheet):
            raise OSError(f"cannot write {out}")
    return Path(out)


def _timeline_strip(rec: Recording, truth, width: int, height: int = 90) -> np.ndarray:
    """Audio envelope with the demonstrations' start->stop bars and the spoken words."""
    strip = np.full((height, width, 3), 255, np.uint8)
    dur = rec.n_frames / rec.fps
    x_of = lambda s: int(round(np.clip(s / dur, 0, 1) * (width - 1)))  # noqa: E731
    if rec.audio_path.is_file():
        a, sr = rec.audio()
        hop = max(1, len(a) // width)
        env = np.sqrt(np.mean(a[:hop * width].reshape(width, hop) ** 2, axis=1)) \
            if len(a) >= width else np.zeros(width)
        env = env / (env.max() + 1e-9)
        mid = height - 30
        rows = np.arange(height)[:, None]
        strip[np.abs(rows - mid) <= (env * 25)[None, :]] = (150, 150, 150)
    if truth is not None:
        d = truth.demos
        for i in range(len(d["start_s"])):
            a, b = float(d["start_s"][i]), float(d["stop_s"][i])
            cv2.rectangle(strip, (x_of(a), 4), (x_of(b), 20), (60, 160, 60), -1)
            cv2.putText(strip, f"demo {i} {d['grasp_type'][i]}", (x_of(a) + 2, 16),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
        wpath = rec.path / "truth" / "words.csv"
        if wpath.is_file():
            from demograsp.io import read_csv

            wd = read_csv(wpath, ("word", "onset_s"))
            for wname, on in zip(wd["word"], wd["onset_s"]):
                col = (0, 0, 200) if wname in ("start", "stop") else (200, 100, 0)
                cv2.line(strip, (x_of(float(on)), 24), (x_of(float(on)), height - 8), col, 1)
                cv2.putText(strip, str(wname), (x_of(float(on)) + 2, height - 4),
                            cv2.FONT_HERSHEY_SIMPLEX, 0.35, col, 1, cv2.LINE_AA)
    return strip
