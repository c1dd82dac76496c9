"""Skin detection and hand finding on real images (tests/data/real_hand_video, MediaPipe labels)."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from demograsp.tracking import find_hand, skin_mask
from demograsp.tracking.procedural import grey_background, render_hand

DATA = Path(__file__).parent / "data" / "real_hand_video"


def _frames(indices):
    cap = cv2.VideoCapture(str(DATA / "video.mp4"))
    out, i = {}, 0
    want = set(indices)
    while len(out) < len(want):
        ok, f = cap.read()
        if not ok:
            break
        if i in want:
            out[i] = f
        i += 1
    cap.release()
    return [out[i] for i in indices]


@pytest.fixture(scope="module")
def labels():
    return json.loads((DATA / "labels.json").read_text())["frames"]


def test_skin_mask_real_hand(labels):
    (f,) = _frames([0])
    m = skin_mask(f)
    assert m.dtype == bool and m.shape == f.shape[:2]
    x, y = (int(v) for v in labels[0]["hands"][0]["palm_center"])
    assert m[y - 3:y + 4, x - 3:x + 4].mean() > 0.9     # the palm is skin
    assert m[300:, :200].mean() < 0.1                   # the grey partition is not
    assert m.mean() < 0.2


@pytest.mark.parametrize("start", [0, 300])
def test_find_hand_real_video(labels, start):
    frames = _frames(list(range(start, start + 5)))
    det = find_hand(frames)
    assert det is not None
    x0, y0, x1, y1 = labels[start + 4]["hands"][0]["bbox"]
    cx, cy = det.center
    assert x0 <= cx <= x1 and y0 <= cy <= y1
    # the detection is the hand, not the forearm: 2-sigma box overlaps the labelled box
    hx, hy = 2 * np.sqrt(np.diag(det.cov))
    ix = max(0.0, min(x1, cx + hx) - max(x0, cx - hx))
    iy = max(0.0, min(y1, cy + hy) - max(y0, cy - hy))
    inter = ix * iy
    iou = inter / ((x1 - x0) * (y1 - y0) + 4 * hx * hy - inter)
    assert iou > 0.4


def test_find_hand_prefers_the_moving_blob():
    rng = np.random.default_rng()
    bg = grey_background(240, 320, rng)
    frames = []
    for t in range(4):
        f, _ = render_hand(bg, (80.0, 120.0), (30, 36), 0)          # a still "face", larger
        f, _ = render_hand(f, (220.0 + 6 * t, 120.0), (20, 26), 0)   # the moving hand
        frames.append(f)
    det = find_hand(frames)
    assert det is not None and abs(det.center[0] - 238) < 6
    still = find_hand(frames[-1])           # without motion the bigger blob wins
    assert still is not None and abs(still.center[0] - 80) < 6


def test_find_hand_none_without_skin():
    assert find_hand(grey_background(120, 160, np.random.default_rng(0))) is None
