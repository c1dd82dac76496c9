"""The paper's Fig. 4 (colour vs colour+texture tracking over wood, same frames) and Fig. 5
middle column (the tracker's step-2 weight images of the hand region), as PNG images.

Source: a recording folder (left view; initial ellipse from truth/frames.csv when present,
else skin detection), a video file / image folder (skin detection), or None: procedural
frames of a hand in the wood's own colour over wood grain (tracking.procedural).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from demograsp.errors import DemograspError, RecordingError


def _load(source: str | None, n: int, seed: int, start: int = 0):
    """(frames, init) where init = dict(center, cov) or dict(mask)."""
    if source is None:
        from demograsp.tracking.procedural import TAN_SKIN_BGR, make_sequence
        seq = make_sequence(n, seed=seed, background="wood", skin_bgr=TAN_SKIN_BGR)
        return seq.frames, {"mask": seq.masks[0]}, "procedural wood (hand in the wood's colour)"
    src = Path(source)
    from itertools import islice

    from demograsp.recording import open_source
    if src.is_dir() and (src / "recording.json").is_file():
        from demograsp.recording import Recording
        rec = Recording.open(src)
        frames = [left for _, _, left, _ in islice(rec.frames(), start, start + n)]
        tf = src / "truth" / "frames.csv"
        if tf.is_file():
            from demograsp.io import read_csv
            T = read_csv(tf)
            if "l_mx" in T:
                c = np.array([T["l_mx"][start], T["l_my"][start]])
                v = np.array([[T["l_cov_xx"][start], T["l_cov_xy"][start]],
                              [T["l_cov_xy"][start], T["l_cov_yy"][start]]])
                return frames, {"center": c, "cov": v}, f"{src.name} (left, truth init)"
        what = f"{src.name} (left, skin init)"
    else:
        frames = list(islice(iter(open_source(str(src))), n))
        what = f"{src.name} (skin init)"
    if not frames:
        raise RecordingError("no frames", src)
    from demograsp.tracking import find_hand
    det = find_hand(frames[:5][::-1])
    if det is None:
        raise DemograspError("no skin-coloured hand found in the first frames; use a recording "
                             "with truth", src)
    return frames, {"mask": det.mask}, what


def _label(img: np.ndarray, text: str, scale: float = 0.5) -> None:
    (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(img, (2, 2), (10 + w, 10 + h), (0, 0, 0), -1)
    cv2.putText(img, text, (6, 6 + h), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1,
                cv2.LINE_AA)


def _draw(img: np.ndarray, st, color) -> None:
    a, b, ang = st.axes(2.0)
    cv2.ellipse(img, (int(round(st.center[0])), int(round(st.center[1]))),
                (max(int(a), 1), max(int(b), 1)), ang, 0, 360, color, 2, cv2.LINE_AA)
    cv2.drawMarker(img, (int(st.center[0]), int(st.center[1])), color, cv2.MARKER_CROSS, 8, 2)


def make_figures(source: str | None, out: str | Path, n_frames: int = 90, n_show: int = 3,
                 seed: int = 21, start: int = 0) -> list[Path]:
    """Track with both feature sets; write fig4_color_vs_texture.png and fig5_weights.png.
    `start`: first frame of a recording to track from (e.g. a demonstration's start)."""
    from demograsp.io import atomic_path
    from demograsp.tracking import EMShiftTracker

    frames, init, what = _load(source, n_frames, seed, start)
    show = sorted(set(np.linspace(1, len(frames) - 1, n_show).astype(int)))
    states: dict[str, dict[int, object]] = {}
    for feat in ("color", "color+texture"):
        tr = EMShiftTracker(features=feat)
        st = tr.start(frames[0], **init)
        states[feat] = {0: st}
        for i in range(1, len(frames)):
            st = tr.update(frames[i])
            if i in show:
                states[feat][i] = st
    rows = []
    for feat, color in (("color", (0, 0, 255)), ("color+texture", (0, 200, 0))):
        tiles = []
        for i in show:
            img = frames[i].copy()
            st = states[feat][i]
            _draw(img, st, color)
            tile = cv2.resize(img, (320, int(320 * img.shape[0] / img.shape[1])),
                              interpolation=cv2.INTER_AREA)
            _label(tile, f"{feat} fr {i} score {st.score:.2f}{' LOST' if st.lost else ''}", 0.45)
            tiles.append(tile)
        rows.append(np.hstack(tiles))
    fig4 = np.vstack(rows)
    head = np.full((26, fig4.shape[1], 3), 255, np.uint8)
    cv2.putText(head, f"Fig. 4: colour-only (top) vs colour+texture (bottom) - {what}", (6, 18),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    fig4 = np.vstack([head, fig4])

    tiles5 = []
    for i in show:
        st = states["color+texture"][i]
        x0, y0, x1, y1 = st.region
        crop = frames[i][y0:y1, x0:x1]
        w = st.weights
        wimg = np.clip(255 * w / max(float(np.percentile(w, 99)), 1e-6), 0, 255).astype(np.uint8)
        wimg = cv2.cvtColor(wimg, cv2.COLOR_GRAY2BGR)
        size = (200, 200)
        pair = np.hstack([cv2.resize(crop, size), cv2.resize(wimg, size,
                                                              interpolation=cv2.INTER_NEAREST)])
        _label(pair, f"frame {i}: image | step-2 weights", 0.45)
        tiles5.append(pair)
    fig5 = np.vstack(tiles5)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, img in (("fig4_color_vs_texture.png", fig4), ("fig5_weights.png", fig5)):
        p = out / name
        with atomic_path(p) as tmp:
            ok, buf = cv2.imencode(".png", img)
            if not ok:
                raise DemograspError("PNG encoding failed", p)
            Path(tmp).write_bytes(buf.tobytes())
        paths.append(p)
    return paths
