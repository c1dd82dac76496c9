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
    palm_center: np.ndarray | None = None   # centre of the largest inscribed circle (x, y)


def _clean(mask: np.ndarray, size: int) -> np.ndarray:
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    m = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, k)
    return cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)


def find_hand(frames_bgr: list[np.ndarray] | np.ndarray, min_area_frac: float = 0.002,
              hand_radii: float = 2.3, wrist_radii: float = 1.1, motion_weight: float = 2.0,
              motion_threshold: int = 12,
              max_skin_fraction: float = 0.2, motion_path: bool = True) -> HandDetection | None:
    """Find the demonstrator's hand in the last of `frames_bgr` (one BGR frame or several).

    With several frames, skin blobs that move (frame difference against the first frame) are
    preferred -- the demonstrating hand moves, the face and skin-coloured furniture mostly do
    not. Over a skin-coloured background (skin covers more than `max_skin_fraction` of the
    frame) skin blobs are meaningless -- the whole table is one -- so the hand is taken
    where the frame differences are densest (`hand_from_motion`; `motion_path=False` keeps
    the skin-blob rule). Returns None when no skin blob is large enough.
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
    if len(frames) == 1 and motion_path and skin.mean() > max_skin_fraction:
        return None                  # skin everywhere and no motion to tell the hand by
    if len(frames) > 1:
        g0 = cv2.cvtColor(np.ascontiguousarray(frames[0]), cv2.COLOR_BGR2GRAY)
        acc = np.zeros((H, W), np.uint8)
        for f in frames[1:]:
            g = cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_BGR2GRAY)
            acc = np.maximum(acc, cv2.absdiff(g, g0))
        motion = acc > motion_threshold
        if skin.mean() > max_skin_fraction and motion_path:
            # skin-coloured background (a wooden table): skin says little; the hand is where
            # the frames change most densely (the face and the furniture hardly move)
            return hand_from_motion(motion, last)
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
                         palm_radius=r, palm_center=palm_centre(hand))


def palm_centre(hand: np.ndarray) -> np.ndarray | None:
    """(x, y) of the hand mask's largest inscribed circle (distance-transform maximum): the
    palm's centre, which a joint-annotated data set (STB's "palm centre") means, where the
    mask's centroid is pulled toward the fingers."""
    ys, xs = np.nonzero(hand)
    if xs.size == 0:
        return None
    x0, y0 = int(xs.min()), int(ys.min())
    crop = hand[y0:int(ys.max()) + 1, x0:int(xs.max()) + 1].astype(np.uint8)
    dt = cv2.distanceTransform(np.pad(crop, 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    py, px = np.unravel_index(int(np.argmax(dt)), dt.shape)
    return np.array([px + x0, py + y0], np.float64)


def hand_in_blob(blob: np.ndarray, hand_radii: float = 2.3, wrist_radii: float = 1.1,
                 near: np.ndarray | None = None,
                 near_sigma: float | None = None) -> tuple[np.ndarray, float] | None:
    """The hand part of a skin blob (bool image): pixels within `hand_radii` palm radii of the
    palm centre, cut `wrist_radii` palm radii from it on the side where the blob meets the
    image border (the forearm). The palm centre is the distance-transform maximum (largest
    inscribed circle), preferring the blob's end away from the border -- or, given `near`,
    points within about `near_sigma` px of it. Returns (hand mask, palm radius) or None."""
    found = hand_pixels_in_blob(blob, hand_radii, wrist_radii, near, near_sigma)
    if found is None:
        return None
    xs, ys, r = found
    full = np.zeros(blob.shape, bool)
    full[ys, xs] = True
    return full, r


def hand_pixels_in_blob(blob: np.ndarray, hand_radii: float = 2.3, wrist_radii: float = 1.1,
                        near: np.ndarray | None = None, near_sigma: float | None = None
                        ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """`hand_in_blob` as pixel lists: (xs, ys, palm radius) of the hand's pixels in row-major
    order (the order of `np.nonzero` on the mask), or None.

    The tracker's palm refinement runs this every frame, so the work is done on the blob's
    pixels only (not on its bounding box) and with OpenCV where it does the same thing: the
    preference weights are evaluated where the distance transform is non-zero (elsewhere the
    preference is 0 and never the maximum), and the largest distance to the arm's entry point
    over the box -- the normaliser -- is at one of the box's corners. Same result as the
    box-wide computation (tests/test_tracking_skin.py)."""
    H, W = blob.shape
    b8 = np.ascontiguousarray(blob, dtype=bool).view(np.uint8)
    if cv2.countNonZero(b8) < 3:
        return None
    x, y, w, h = cv2.boundingRect(b8)
    crop = b8[y:y + h, x:x + w]
    dt = cv2.distanceTransform(cv2.copyMakeBorder(crop, 1, 1, 1, 1, cv2.BORDER_CONSTANT,
                                                  value=0), cv2.DIST_L2, 5)[1:-1, 1:-1]
    pts = cv2.findNonZero(crop).reshape(-1, 2)     # (x, y) in row-major order, like nonzero
    ix, iy = pts[:, 0], pts[:, 1]
    px_all, py_all = ix + x, iy + y                 # blob pixels in the image's coordinates
    pref = dt[iy, ix]
    # blob pixels on the image border (where the arm enters), without a full-size border image
    entry = None
    if x == 0 or y == 0 or x + w == W or y + h == H:
        ex = [np.nonzero(b8[0])[0], np.nonzero(b8[-1])[0]]
        ey = [np.nonzero(b8[1:-1, 0])[0] + 1, np.nonzero(b8[1:-1, -1])[0] + 1]
        tx = np.concatenate([ex[0], ex[1], np.zeros(len(ey[0])), np.full(len(ey[1]), W - 1)])
        ty = np.concatenate([np.zeros(len(ex[0])), np.full(len(ex[1]), H - 1), ey[0], ey[1]])
        if tx.size:
            entry = np.array([tx.mean(), ty.mean()])
    if entry is not None:
        cx = np.array([x, x + w - 1, x, x + w - 1]) - entry[0]
        cy = np.array([y, y, y + h - 1, y + h - 1]) - entry[1]
        far_max = float(np.sqrt(cx * cx + cy * cy).max())
        fx, fy = px_all - entry[0], py_all - entry[1]
        far = np.sqrt(fx * fx + fy * fy)
        pref = pref * (0.5 + far / max(far_max, 1.0))
    if near is not None and near_sigma:
        pref = pref * np.exp(-0.5 * ((px_all - near[0]) ** 2 + (py_all - near[1]) ** 2)
                             / near_sigma ** 2)
    k = int(np.argmax(pref))
    if pref[k] > 0:
        px, py = int(ix[k]), int(iy[k])
    else:                   # all-zero preference: the box-wide argmax is the box's corner
        px, py = 0, 0
    r = float(dt[py, px])
    if r < 1.0:
        return None
    palm = np.array([px + x, py + y], np.float64)
    dx, dy = px_all - palm[0], py_all - palm[1]
    sel = dx * dx + dy * dy <= (hand_radii * r) ** 2
    if entry is not None and np.hypot(*(entry - palm)) > wrist_radii * r:
        # cut the forearm: nothing beyond the wrist on the side where the arm enters
        u = (entry - palm) / np.hypot(*(entry - palm))
        sel &= dx * u[0] + dy * u[1] <= wrist_radii * r
    if np.count_nonzero(sel) < 3:
        return None
    return px_all[sel], py_all[sel], r


def hand_from_motion(motion: np.ndarray, frame_bgr: np.ndarray | None = None,
                     fill: bool = True, sigma_frac: float = 0.025, radius_sigmas: float = 3.0,
                     min_density: float = 0.08, min_pixels: int = 20,
                     min_size_frac: float = 0.6) -> HandDetection | None:
    """The hand as the densest patch of changing pixels (bool image `motion`, e.g. frame
    differences over a few frames): the peak of the motion image smoothed with a Gaussian of
    `sigma_frac` times the image's short side (about a hand's half-width at the studio's
    distance), and the moving pixels within `radius_sigmas` of it (closed into a region) as
    the hand's mask -- the pixels the colour model is built from. The demonstrating hand is
    the part of the scene that moves most, even at rest (fingers, small adjustments), while the
    face, the table and the objects hardly change. None when nothing moves densely enough
    (`min_density`: fraction of moving pixels at the peak). Given the frame, the mask becomes
    the pixels near the peak whose hue x saturation is more common among the moving pixels
    than among the still ones around -- a ring outside the disc, since the hand's own still
    palm lies inside it (the connected part sharing most moving pixels, filled to its convex
    hull when `fill`). Restricting it to the YCrCb skin box was tried: it fixed one studio
    recording (a red bottle cap under the hand) and broke two others.

    A region much smaller than a hand (the geometric mean of its two standard deviations below
    `min_size_frac` x the smoothing sigma) is no detection (None; the caller tries again on a
    later frame): with the hand resting over the wooden table only a fingertip may move and
    differ in colour from the wood, and a tracker started on a 2 px fingertip region stays
    there (studio box17 640: 2x3 px regions 44 px from the hand, 6.1 cm RMSE)."""
    H, W = motion.shape
    sig = max(2.0, sigma_frac * min(H, W))
    m = motion.astype(np.float32)
    dens = cv2.GaussianBlur(m, (0, 0), sig)
    iy, ix = np.unravel_index(int(np.argmax(dens)), dens.shape)
    if float(dens[iy, ix]) < min_density:
        return None
    k = max(3, int(round(sig / 2)) | 1)
    closed = cv2.morphologyEx(motion.astype(np.uint8), cv2.MORPH_CLOSE,
                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    yy, xx = np.mgrid[0:H, 0:W]
    disc = (xx - ix) ** 2 + (yy - iy) ** 2 <= (radius_sigmas * sig) ** 2
    hand = closed & disc
    if frame_bgr is not None and int(hand.sum()) >= min_pixels:
        # the hand's colours: hue x saturation bins more frequent among the moving pixels of
        # the disc than among the still pixels around it (the table, the sleeve at rest);
        # pixels of the disc with such colours are the hand, moving or not (its smooth
        # interior hardly changes between frames)
        hsv = cv2.cvtColor(np.ascontiguousarray(frame_bgr), cv2.COLOR_BGR2HSV)
        b = (hsv[..., 0].astype(np.int32) * 16 // 180) * 16 + hsv[..., 1].astype(np.int32) // 16
        r2 = (xx - ix) ** 2 + (yy - iy) ** 2
        # the still surroundings: a ring outside the disc (inside it the hand's own still
        # palm would count as background)
        around = (r2 > (radius_sigmas * sig) ** 2) & (r2 <= (2 * radius_sigmas * sig) ** 2) \
            & ~closed
        fg = np.bincount(b[hand], minlength=256).astype(np.float64)
        bg = np.bincount(b[around], minlength=256).astype(np.float64)
        fg /= max(fg.sum(), 1.0)
        bg /= max(bg.sum(), 1.0)
        prob = np.where(fg + bg > 0, fg / np.maximum(fg + bg, 1e-12), 0.0)
        col = (r2 <= (1.3 * radius_sigmas * sig) ** 2) & (prob[b] > 0.6)
        col = cv2.morphologyEx(col.astype(np.uint8), cv2.MORPH_OPEN,
                               np.ones((2, 2), np.uint8)) > 0
        n, lab = cv2.connectedComponents(col.astype(np.uint8), connectivity=8)
        if n > 1:
            cnt = np.bincount(lab[hand].ravel(), minlength=n)
            cnt[0] = 0
            best = int(np.argmax(cnt))
            if cnt[best] > 0 and int((lab == best).sum()) >= min_pixels:
                hand = lab == best
                if fill:
                    # the hand is one compact blob: its textured pixels pass, the flat ones
                    # between them may not -- take the component's convex hull
                    pts = cv2.findNonZero(hand.astype(np.uint8))
                    hull = np.zeros((H, W), np.uint8)
                    cv2.fillConvexPoly(hull, cv2.convexHull(pts), 1)
                    hand = hull > 0
    if int(hand.sum()) < min_pixels:
        return None
    center, cov = mask_moments(hand)
    if float(np.linalg.det(cov)) ** 0.25 < min_size_frac * sig:
        return None
    return HandDetection(center=center, cov=cov, mask=hand, score=float(dens[iy, ix]),
                         palm_radius=float(sig))
