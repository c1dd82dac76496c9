"""Skin detection and hand finding for the tracker's initialisation (paper §IV-A, last line).

`skin_mask` classifies pixels by chrominance in YCrCb (Chai & Ngan 1999 box, widened): skin tones
differ mostly in luminance, not in Cr/Cb, so one box covers light to dark skin and moderate
lighting changes; very dark and blown-out pixels are excluded because their chroma is noise.

`find_hand` picks the demonstrator's hand among the skin blobs (not the face, not the
forearm): blobs are scored by size and by how much of them moves between the given frames;
in the chosen blob the palm is the maximum of the distance transform (the largest inscribed
circle -- wider than wrist and fingers), preferring the end of the blob away from where the
arm enters the image border; the hand is the blob's part within a few palm radii of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from demograsp.tracking.emshift import mask_moments

CR_RANGE = (135, 180)
CB_RANGE = (80, 135)
Y_RANGE = (40, 250)


def skin_mask(frame_bgr: np.ndarray, cr_range: tuple[int, int] = CR_RANGE,
              cb_range: tuple[int, int] = CB_RANGE,
              y_range: tuple[int, int] = Y_RANGE) -> np.ndarray:
    """Boolean skin mask (H, W) of a BGR uint8 image by a YCrCb chrominance box."""
    ycc = cv2.cvtColor(np.ascontiguousarray(frame_bgr), cv2.COLOR_BGR2YCrCb)
    lo = np.array([y_range[0], cr_range[0], cb_range[0]], np.uint8)
    hi = np.array([y_range[1], cr_range[1], cb_range[1]], np.uint8)
    return cv2.inRange(ycc, lo, hi) > 0


@dataclass
class HandDetection:
    """The hand found for initialisation: ellipse centre (x, y), covariance, pixel mask."""

    center: np.ndarray
    cov: np.ndarray
    mask: np.ndarray
    score: float
    palm_radius: float = 0.0


def _clean(mask: np.ndarray, size: int) -> np.ndarray:
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    m = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, k)
    return cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)


def find_hand(frames_bgr: list[np.ndarray] | np.ndarray, min_area_frac: float = 0.002,
              hand_radii: float = 2.3, wrist_radii: float = 1.1, motion_weight: float = 2.0,
              motion_threshold: int = 12,
              max_skin_fraction: float = 0.2) -> HandDetection | None:
    """Find the demonstrator's hand in the last of `frames_bgr` (one BGR frame or several).

    With several frames, skin blobs that move (frame difference against the first frame) are
    preferred -- the demonstrating hand moves, the face and skin-coloured furniture mostly do
    not. Returns None when no skin blob is large enough.
    """
    frames = [frames_bgr] if isinstance(frames_bgr, np.ndarray) and frames_bgr.ndim == 3 \
        else list(frames_bgr)
    if not frames:
        return None
    last = np.ascontiguousarray(frames[-1])
    H, W = last.shape[:2]
    ksize = max(3, int(round(min(H, W) / 120)) | 1)
    skin = _clean(skin_mask(last), ksize)
    motion = None
    if len(frames) > 1:
        g0 = cv2.cvtColor(np.ascontiguousarray(frames[0]), cv2.COLOR_BGR2GRAY)
        acc = np.zeros((H, W), np.uint8)
        for f in frames[1:]:
            g = cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_BGR2GRAY)
            acc = np.maximum(acc, cv2.absdiff(g, g0))
        motion = acc > motion_threshold
        if skin.mean() > max_skin_fraction and motion.mean() > 1e-4:
            # skin-coloured background (a wooden table): keep only skin near what moves
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (4 * ksize + 1, 4 * ksize + 1))
            near = cv2.dilate(motion.astype(np.uint8), k) > 0
            skin = _clean(skin.astype(bool) & near, ksize)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(skin, connectivity=8)
    min_area = min_area_frac * H * W
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    ok = areas >= min_area
    if not ok.any():
        return None
    score = areas / areas.max()
    if motion is not None:
        moving = np.bincount(labels.ravel(), motion.ravel(), minlength=n)[1:]
        score = score + motion_weight * moving / np.maximum(areas, 1)
    score[~ok] = -np.inf
    lab = int(np.argmax(score)) + 1
    found = hand_in_blob(labels == lab, hand_radii, wrist_radii)
    if found is None:
        return None
    hand, r = found
    center, cov = mask_moments(hand)
    return HandDetection(center=center, cov=cov, mask=hand, score=float(score[lab - 1]),
                         palm_radius=r)


def hand_in_blob(blob: np.ndarray, hand_radii: float = 2.3, wrist_radii: float = 1.1,
                 near: np.ndarray | None = None,
                 near_sigma: float | None = None) -> tuple[np.ndarray, float] | None:
    """The hand part of a skin blob (bool image): pixels within `hand_radii` palm radii of the
    palm centre, cut `wrist_radii` palm radii from it on the side where the blob meets the
    image border (the forearm). The palm centre is the distance-transform maximum (largest
    inscribed circle), preferring the blob's end away from the border -- or, given `near`,
    points within about `near_sigma` px of it. Returns (hand mask, palm radius) or None."""
    H, W = blob.shape
    ys, xs = np.nonzero(blob)
    if xs.size < 3:
        return None
    x, y = int(xs.min()), int(ys.min())
    w, h = int(xs.max()) - x + 1, int(ys.max()) - y + 1
    crop = blob[y:y + h, x:x + w].astype(np.uint8)
    dt = cv2.distanceTransform(np.pad(crop, 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    border = np.zeros((H, W), bool)
    border[[0, -1], :] = True
    border[:, [0, -1]] = True
    touch = blob & border
    yy, xx = np.mgrid[y:y + h, x:x + w]
    pref = dt.copy()
    entry = None
    if touch.any():
        ty, tx = np.nonzero(touch)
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
        # cut the forearm: nothing beyond the wrist on the side where the arm enters
        u = (entry - palm) / np.hypot(*(entry - palm))
        hand &= (xx - palm[0]) * u[0] + (yy - palm[1]) * u[1] <= wrist_radii * r
    if hand.sum() < 3:
        return None
    full = np.zeros((H, W), bool)
    full[y:y + h, x:x + w] = hand
    return full, r
