"""Stereo correspondence for the hand tracker (`tracking.stereo`): the epipolar geometry of a
calibrated pair, a tracked region found again in the other view by normalised cross-correlation
along its epipolar line, and OpenCV's semi-global matching over a region.

Paper §IV-A takes the two tracked ellipse centres as corresponding points; these are the finer
pairings `StereoHandTracker` offers (`correspondence="match"` / `"dense"`) and the checks a start
or a re-acquired view must pass (epipolar distance, one surface by `region_disparity`).
"""

from __future__ import annotations

import numpy as np

from demograsp.geometry.camera import StereoCamera
from demograsp.tracking.emshift import TrackState


def fundamental_matrix(camera: StereoCamera) -> np.ndarray:
    """F with x_right^T F x_left = 0 for undistorted pixels (from K1, K2, R, T)."""
    tx = np.array([[0, -camera.T[2], camera.T[1]], [camera.T[2], 0, -camera.T[0]],
                   [-camera.T[1], camera.T[0], 0]])
    return np.linalg.inv(camera.K2).T @ tx @ camera.R @ np.linalg.inv(camera.K1)


def epipolar_distance(camera: StereoCamera, uv_left: np.ndarray, uv_right: np.ndarray,
                      F: np.ndarray | None = None) -> np.ndarray:
    """Distance (px, right image, undistorted) of each right point from the epipolar line of its
    left point: 0 for a true correspondence. (N, 2), (N, 2) -> (N,). `F`: a precomputed
    `fundamental_matrix(camera)`."""
    a = camera.undistort(np.asarray(uv_left, float).reshape(-1, 2), "left")
    b = camera.undistort(np.asarray(uv_right, float).reshape(-1, 2), "right")
    F = fundamental_matrix(camera) if F is None else F
    ha = np.c_[a, np.ones(len(a))]
    hb = np.c_[b, np.ones(len(b))]
    lines = ha @ F.T                                  # l = F x_left, in the right image
    return np.abs(np.sum(lines * hb, axis=1)) / np.maximum(np.hypot(lines[:, 0], lines[:, 1]),
                                                          1e-12)


def match_region(src_gray: np.ndarray, dst_gray: np.ndarray, state: TrackState,
                 centre_box: tuple[float, float, float, float], n_sigma: float = 2.0
                 ) -> tuple[np.ndarray, float] | None:
    """Find a tracked hand region of one view in the other view, to sub-pixel precision.

    The tracker's ellipse (to `n_sigma`) cut out of `src_gray`, masked by the ellipse kernel
    times the tracker's step-2 weights (hand pixels count, background hardly), is searched in
    `dst_gray` with masked zero-mean normalised cross-correlation for every candidate centre
    in `centre_box` (x0, y0, x1, y1; dst pixels). The peak is refined by a 2-D quadratic.
    Returns (dst point corresponding to the src centre, NCC peak) or None when nothing
    fits. Two centroids of two segmentations are only a rough correspondence (the paper's
    words); the same pixels found in both views are a tight one.
    """
    import cv2

    H, W = src_gray.shape[:2]
    c = np.asarray(state.center, float)
    sd = np.sqrt(np.maximum(np.diag(state.cov), 1.0)) * n_sigma
    x0, y0 = int(max(np.floor(c[0] - sd[0]), 0)), int(max(np.floor(c[1] - sd[1]), 0))
    x1, y1 = int(min(np.ceil(c[0] + sd[0]) + 1, W)), int(min(np.ceil(c[1] + sd[1]) + 1, H))
    if x1 - x0 < 5 or y1 - y0 < 5:
        return None
    tpl = src_gray[y0:y1, x0:x1]
    yy, xx = np.mgrid[y0:y1, x0:x1]
    dx, dy = xx - c[0], yy - c[1]
    inv = np.linalg.inv(state.cov)
    m2 = inv[0, 0] * dx * dx + 2 * inv[0, 1] * dx * dy + inv[1, 1] * dy * dy
    mask = np.where(m2 < n_sigma ** 2, np.exp(-0.5 * m2), 0.0).astype(np.float32)
    rx0, ry0, rx1, ry1 = state.region
    ix0, iy0, ix1, iy1 = max(x0, rx0), max(y0, ry0), min(x1, rx1), min(y1, ry1)
    if ix1 > ix0 and iy1 > iy0 and state.weights.size:
        w = np.zeros((y1 - y0, x1 - x0), np.float32)
        w[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0] = state.weights[iy0 - ry0:iy1 - ry0,
                                                                 ix0 - rx0:ix1 - rx0]
        mask *= np.minimum(w, 1.0)
    if float(mask.sum()) < 10.0:
        return None
    ox, oy = c[0] - x0, c[1] - y0                 # centre inside the template
    Hd, Wd = dst_gray.shape[:2]
    tx0 = int(max(np.floor(centre_box[0] - ox), 0))
    ty0 = int(max(np.floor(centre_box[1] - oy), 0))
    tx1 = int(min(np.ceil(centre_box[2] - ox) + tpl.shape[1], Wd))
    ty1 = int(min(np.ceil(centre_box[3] - oy) + tpl.shape[0], Hd))
    strip = dst_gray[ty0:ty1, tx0:tx1]
    if strip.shape[0] < tpl.shape[0] + 2 or strip.shape[1] < tpl.shape[1] + 2:
        return None
    res = cv2.matchTemplate(strip, tpl, cv2.TM_CCOEFF_NORMED, mask=mask)
    res = np.nan_to_num(res, nan=-1.0, posinf=-1.0, neginf=-1.0)
    iy, ix = np.unravel_index(int(np.argmax(res)), res.shape)

    fx, fy = _peak_subpixel(res, iy, ix)
    return np.array([tx0 + fx + ox, ty0 + fy + oy]), float(res[iy, ix])


def _peak_subpixel(res: np.ndarray, iy: int, ix: int) -> tuple[float, float]:
    """Sub-pixel peak of a correlation surface: a 2-D quadratic fitted to the 3x3
    neighbourhood (falls back to the integer peak at borders or when it is not a maximum)."""
    if not (0 < iy < res.shape[0] - 1 and 0 < ix < res.shape[1] - 1):
        return float(ix), float(iy)
    z = res[iy - 1:iy + 2, ix - 1:ix + 2].astype(np.float64)
    gx = 0.5 * (z[1, 2] - z[1, 0])
    gy = 0.5 * (z[2, 1] - z[0, 1])
    hxx = z[1, 2] - 2 * z[1, 1] + z[1, 0]
    hyy = z[2, 1] - 2 * z[1, 1] + z[0, 1]
    hxy = 0.25 * (z[2, 2] - z[2, 0] - z[0, 2] + z[0, 0])
    det = hxx * hyy - hxy * hxy
    if det <= 0 or hxx >= 0:
        return float(ix), float(iy)
    dx = -(hyy * gx - hxy * gy) / det
    dy = -(hxx * gy - hxy * gx) / det
    return ix + float(np.clip(dx, -0.5, 0.5)), iy + float(np.clip(dy, -0.5, 0.5))


def match_right(left_gray: np.ndarray, right_gray: np.ndarray, state_left: TrackState,
                guess_right: np.ndarray, search: int = 24, search_y: int = 4
                ) -> tuple[np.ndarray, float] | None:
    """`match_region` of the left hand region around `guess_right` (the right tracker's
    centre): +-`search` px along x, +-`search_y` px across."""
    g = np.asarray(guess_right, float)
    return match_region(left_gray, right_gray, state_left,
                        (g[0] - search, g[1] - search_y, g[0] + search, g[1] + search_y))


def epipolar_box(camera: StereoCamera, uv: np.ndarray, view: str,
                 depth_range: tuple[float, float], margin: float = 4.0
                 ) -> tuple[float, float, float, float]:
    """Box (x0, y0, x1, y1) in the OTHER view around the epipolar segment of pixel `uv` of
    `view` for depths in `depth_range` (metres along that view's optical axis)."""
    K_src = camera.K1 if view == "left" else camera.K2
    u = camera.undistort(np.asarray(uv, float).reshape(1, 2), view)[0]
    ray = np.linalg.solve(K_src, np.array([u[0], u[1], 1.0]))
    depths = np.linspace(depth_range[0], depth_range[1], 16)
    pts = depths[:, None] * ray[None, :]
    if view == "left":
        pix = camera.project(pts, "right")
    else:
        pix = camera.project((pts - camera.T) @ camera.R, "left")
    return (float(pix[:, 0].min() - margin), float(pix[:, 1].min() - margin),
            float(pix[:, 0].max() + margin), float(pix[:, 1].max() + margin))


def is_rectified(camera: StereoCamera, tol: float = 1e-6) -> bool:
    """Is the pair already row-aligned (R = I, T along x, no distortion, K1 = K2)? Then a
    left pixel's match lies on the same row of the right image and dense block matching can
    run on the images as they are."""
    T = np.asarray(camera.T, float).ravel()
    return bool(np.allclose(camera.R, np.eye(3), atol=tol)
                and abs(T[1]) <= tol * max(abs(T[0]), 1.0)
                and abs(T[2]) <= tol * max(abs(T[0]), 1.0)
                and np.allclose(camera.D1, 0.0, atol=tol) and np.allclose(camera.D2, 0.0, atol=tol)
                and np.allclose(camera.K1, camera.K2, atol=1e-6 * float(camera.K1[0, 0])))


# OpenCV semi-global matching variant for `dense_hand_points`: "3way" (about a third faster
# than the 5-direction "sgbm" on a hand region, one thread) or "sgbm"
SGBM_MODE = "3way"


def _sgbm_disparity(left_gray: np.ndarray, right_gray: np.ndarray, rows: tuple[int, int],
                    cols: tuple[int, int], lo: int, num: int, block: int,
                    mode: str) -> np.ndarray:
    """StereoSGBM disparities (px, float32) of the left image's rows y0:y1, columns xa:x1
    (xa far enough left that every searched disparity lo..lo+num stays in the image); the
    one matcher set-up of the dense functions here. mode "3way" or "sgbm"."""
    import cv2

    (y0, y1), (xa, x1) = rows, cols
    sgbm = cv2.StereoSGBM_create(minDisparity=lo, numDisparities=num, blockSize=block,
                                 P1=8 * block * block, P2=32 * block * block,
                                 uniquenessRatio=5, disp12MaxDiff=1,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY
                                 if mode == "3way" else cv2.STEREO_SGBM_MODE_SGBM)
    disp = sgbm.compute(np.ascontiguousarray(left_gray[y0:y1, xa:x1]),
                        np.ascontiguousarray(right_gray[y0:y1, xa:x1]))
    return disp.astype(np.float32) / 16.0


def region_disparity(left_gray: np.ndarray, right_gray: np.ndarray, center: np.ndarray,
                     cov: np.ndarray, disparities: tuple[float, float],
                     n_sigma: float = 2.0) -> float:
    """Median dense disparity (px; StereoSGBM, a rectified pair) of the left image's ellipse
    (`center`, `cov`, to `n_sigma`), searched over `disparities` (lo, hi px); NaN with fewer
    than 20 matched pixels or no room to search (the left image edge). It tells whether two
    tracked regions are the same surface: their centres' disparity (left x - right x) must
    agree with it. Keep the range narrow: a wide one leaves less of the region a full search
    (pixels nearer the left edge than the largest disparity have none) and gives the matcher
    more to confuse on a smooth hand (the real STB pair: 94 px over 32-496; 150 px -- the
    centres' own, 4 mm from the true depth -- over 99-329 and over 104-200)."""
    H, W = left_gray.shape[:2]
    lo = max(int(np.floor(disparities[0])), 0)
    num = 16 * max(1, int(np.ceil((float(disparities[1]) - lo) / 16.0)))
    c = np.asarray(center, float)
    sd = n_sigma * np.sqrt(np.maximum(np.diag(np.asarray(cov, float)), 1.0))
    x0, y0 = int(max(c[0] - sd[0], 0)), int(max(c[1] - sd[1], 0))
    x1, y1 = int(min(c[0] + sd[0] + 1, W)), int(min(c[1] + sd[1] + 1, H))
    block = 5 if W >= 480 else 3
    # every pixel of the region needs the whole search to its left (OpenCV leaves the first
    # lo + num columns of its strip without a disparity)
    x0 = max(x0, lo + num)
    if x1 - x0 < block or y1 - y0 < block:
        return float("nan")
    xa = x0 - lo - num
    disp = _sgbm_disparity(left_gray, right_gray, (y0, y1), (xa, x1), lo, num, block,
                           "sgbm")[:, x0 - xa:]
    yy, xx = np.mgrid[y0:y1, x0:x1]
    inv = np.linalg.inv(np.asarray(cov, float) + 1e-9 * np.eye(2))
    dx, dy = xx - c[0], yy - c[1]
    inside = inv[0, 0] * dx * dx + 2 * inv[0, 1] * dx * dy + inv[1, 1] * dy * dy \
        <= n_sigma ** 2
    d = disp[inside & (disp > lo + 0.5)]
    return float(np.median(d)) if d.size >= 20 else float("nan")
