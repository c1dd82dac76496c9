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


def test_find_hand_on_a_still_stb_pair():
    # a single real still (STB B1Counting frame 0): no motion, a face and a floral cloth;
    # the skin-blob rule (motion_path=False) must find the hand, and its palm centre (largest
    # inscribed circle) must land near STB's ground-truth palm joint in both views
    import scipy.io as sio
    stb = Path(__file__).parent / "data" / "stb_stereo_hand"
    P = sio.loadmat(str(stb / "B1Counting_BB.mat"))["handPara"][:, :, 0]
    cam = json.loads((stb / "camera_params.json").read_text())["BB2Stereo"]
    for view, shift in (("left", 0.0), ("right", cam["baseline"])):
        img = cv2.imread(str(stb / f"BB_{view}_0.png"))
        u = cam["fx"] * (P[0] - shift) / P[2] + cam["tx"]
        v = cam["fy"] * P[1] / P[2] + cam["ty"]
        d = find_hand(img, motion_path=False)
        assert d is not None, view
        assert u.min() <= d.center[0] <= u.max() and v.min() <= d.center[1] <= v.max(), view
        assert np.hypot(d.palm_center[0] - u[0], d.palm_center[1] - v[0]) < 25.0, view
        assert d.mask[int(v[0]), int(u[0])], view          # the palm joint is in the hand mask


def _hand_in_blob_boxwide(blob, hand_radii=2.3, wrist_radii=1.1, near=None, near_sigma=None):
    """The box-wide formulation of `hand_in_blob` (every pixel of the blob's bounding box, as
    it was written before the pixel-list version): the reference the fast one must match."""
    H, W = blob.shape
    ys, xs = np.nonzero(blob)
    if xs.size < 3:
        return None
    x, y = int(xs.min()), int(ys.min())
    w, h = int(xs.max()) - x + 1, int(ys.max()) - y + 1
    dt = cv2.distanceTransform(np.pad(blob[y:y + h, x:x + w].astype(np.uint8), 1),
                               cv2.DIST_L2, 5)[1:-1, 1:-1]
    bx = [np.nonzero(blob[0])[0], np.nonzero(blob[-1])[0]]
    by = [np.nonzero(blob[1:-1, 0])[0] + 1, np.nonzero(blob[1:-1, -1])[0] + 1]
    tx = np.concatenate([bx[0], bx[1], np.zeros(len(by[0])), np.full(len(by[1]), W - 1)])
    ty = np.concatenate([np.zeros(len(bx[0])), np.full(len(bx[1]), H - 1), by[0], by[1]])
    yy, xx = np.ogrid[y:y + h, x:x + w]
    pref = dt.copy()
    entry = None
    if tx.size:
        entry = np.array([tx.mean(), ty.mean()])
        far = np.hypot(xx - entry[0], yy - entry[1])
        pref = pref * (0.5 + far / max(float(far.max()), 1.0))
    if near is not None and near_sigma:
        pref = pref * np.exp(-0.5 * ((xx - near[0]) ** 2 + (yy - near[1]) ** 2) / near_sigma ** 2)
    py, px = np.unravel_index(int(np.argmax(pref)), pref.shape)
    r = float(dt[py, px])
    if r < 1.0:
        return None
    palm = np.array([px + x, py + y], np.float64)
    hand = blob[y:y + h, x:x + w] & ((xx - palm[0]) ** 2 + (yy - palm[1]) ** 2
                                     <= (hand_radii * r) ** 2)
    if entry is not None and np.hypot(*(entry - palm)) > wrist_radii * r:
        u = (entry - palm) / np.hypot(*(entry - palm))
        hand &= (xx - palm[0]) * u[0] + (yy - palm[1]) * u[1] <= wrist_radii * r
    if hand.sum() < 3:
        return None
    full = np.zeros((H, W), bool)
    full[y:y + h, x:x + w] = hand
    return full, r


def test_hand_in_blob_matches_the_box_wide_reference():
    # fresh random blobs (touching the border or not), with and without a `near` preference
    from demograsp.tracking.skin import hand_in_blob, hand_pixels_in_blob
    seed = int(np.random.SeedSequence().entropy % 2**32)
    rng = np.random.default_rng(seed)
    checked = 0
    for _ in range(150):
        H, W = (int(v) for v in rng.integers(4, 90, 2))
        m = rng.random((H, W)) < rng.uniform(0.05, 0.95)
        m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
        if rng.random() < 0.4:                       # a blob clear of the image border
            pad = int(rng.integers(1, 8))
            m = np.pad(m, pad)
        kws = [{}, {"near": rng.uniform(0, max(m.shape), 2), "near_sigma": rng.uniform(2, 20)}]
        for kw in kws:
            ref, got = _hand_in_blob_boxwide(m, **kw), hand_in_blob(m, **kw)
            assert (ref is None) == (got is None), seed
            if ref is None:
                continue
            assert got[1] == ref[1] and np.array_equal(got[0], ref[0]), seed
            xs, ys, r = hand_pixels_in_blob(m, **kw)
            ry, rx = np.nonzero(ref[0])                   # row-major, like nonzero
            assert r == ref[1] and np.array_equal(xs, rx) and np.array_equal(ys, ry), seed
            checked += 1
    assert checked > 50, seed


def test_hand_from_motion_refuses_a_region_much_smaller_than_a_hand():
    """A dense patch of motion much smaller than a hand (a fingertip moving over a wooden
    table) is no detection; a hand-sized one is found where it is (fresh random places)."""
    from demograsp.tracking.skin import hand_from_motion
    rng = np.random.default_rng()
    H, W = 240, 320
    sig = 0.025 * H                         # hand_from_motion's smoothing sigma (6 px)
    yy, xx = np.mgrid[0:H, 0:W]
    for radius, found in ((4.0, False), (2.2 * sig, True)):
        cx, cy = rng.uniform(60, W - 60), rng.uniform(60, H - 60)
        motion = (xx - cx) ** 2 + (yy - cy) ** 2 <= radius ** 2
        det = hand_from_motion(motion)
        assert (det is not None) == found
        if found:
            assert np.hypot(*(det.center - [cx, cy])) < 1.0
        # with the size rule off the small patch is dense enough to be taken
        assert hand_from_motion(motion, min_size_frac=0.0) is not None
