"""Stereo hand tracking: two 2D trackers, triangulation and the 3D particle filter -> HandTrack.

Paper §IV-A, last paragraph: the hand is tracked in both images; the two ellipse centres are
taken as corresponding points and triangulated; a particle filter compensates the rough
correspondence. SPEC §3: one 3D point per frame in metres in the robot frame, with a confidence.

- `StereoHandTracker`: skin initialisation (`skin.find_hand`) in both views, accepted only when
  the two detections are epipolar-consistent (the right centre near the epipolar line of the
  left one, triangulating within a plausible depth range) and, in a rectified pair, one
  surface (their disparity that of the dense stereo under the left one, `region_disparity`);
  two `EMShiftTracker`s; a view whose
  centre breaks the epipolar or depth check while the other tracks is treated as lost (it has
  jumped to the face or to clutter) and, after a couple of frames, re-seeded by searching the
  good view's hand region along the epipolar line (`match_region`, `epipolar_box`);
  `ParticleFilter3D` turns the centres into a 3D point and a confidence; when both views stay
  lost the skin initialisation runs again. Pairing: the two centres (default, the paper's),
  the left centre with its NCC match in the right image (`correspondence="match"`), or
  dense stereo (`correspondence="dense"`, studio recordings): StereoSGBM disparities over the
  left tracker's region give every pixel a 3D point, and a weighted 3D mean shift
  (`hand_centroid_3d`, weights = the tracker's step-2 weights) gives the visible hand's
  centre, whose projections into both views feed the filter. Measured on studio recordings
  (benchmarks/bench_stereo.py): two centroids of two segmentations were off by ~2 px of
  disparity with 2 px noise (4-6 cm depth RMSE at 1 m), the NCC shift by 2.8 px of bias
  and 0.8 px noise; dense points with the true hand mask gave the visible surface's centre
  to 0.6-0.8 cm. Needs a rectified pair (`is_rectified`; otherwise "match" is used).
- Whole studio recordings (measured on the bundled 320x240 recordings; before: 10-58 cm 3D
  RMSE, the track sat on the table or on the face with high scores and nothing flagged):
  `workspace` (robot-frame box over the table, below the face) rejects
  consistent-but-wrong 3D points (both trackers on the face); `_reacquire` then searches
  both views together with the existing hand models (weight-image peaks + the last good
  point, epipolar + workspace checked) instead of building a new model from a detection
  made mid-reach; `_check_static` drops a track stuck on something still (a bottle cap,
  the table) while the densest motion is elsewhere in both views; `skin.find_hand` finds the
  hand by motion over skin-coloured tables. `track_recording` takes the scene's hints from
  `recording.json` (`tracking_hints`: workspace, pairing, blob-to-palm offset); the studio
  writes its own, a user's recording may declare them.
- `track_recording(path)`: the whole recording -> `HandTrack`. Both views are tracked first,
  then the filter runs over the recorded centres (`filter_centres`: pixel noise measured from
  the data, RTS backward smoothing since the future is known offline); `HandTrack.write_csv`
  gives `frame,t,x,y,z,confidence,lost_left,lost_right,lx,ly,rx,ry` (robot frame, metres).

The point tracked is the centre of the visible hand (blob or surface), not the palm centre:
on studio recordings the two differ by a few cm, depending on the hand's pose (benchmark:
benchmarks/bench_stereo.py). `estimate_offset` / `HandTrack.with_offset` measure and apply a
constant offset where one is wanted; `track_recording` applies the recording's
`palm_offset_left` hint. What remains after a constant offset is mostly pose: with each
recording's own constant offset the dense track is at 0.8-0.9 cm on box and book
recordings, with one offset measured on other recordings 1.2-1.9 cm (the demonstrator's
rest pose differs between recordings); an offset predicted from the dense cloud's shape
(principal axes) did not generalise across recordings (worse than the constant).
Most of that spread was not pose but where the tracker's ellipse sat on the hand (the
weighted centre of its region follows it); `hand_point="segment"` (the studio's hint) takes
the whole hand segment's centre instead (`segment_hand_point`).
What the segment centre still misses is not an offset: with the true hand orientation one
hand-frame offset leaves 2.3 cm per frame (per object and phase 2.1), mostly slow, as the
parts of the hand in view change. A fit of the hand model to the segment cloud
(benchmarks/bench_palm_fit.py) puts the palm at 0.56-0.87 cm median per frame while it holds
the pose. But it falls into wrong basins for runs of frames, so used alone it is worse than
this on 6 of 9 held-out recordings (median 1.90 against 1.26 cm). `palm_fit` (hint
`palm_fit_weight`, `handfit.PalmFitter`) averages a gated, faster fit, whose poses are also
judged by the depth image, into the segment-based palm instead: every 3rd frame, which the
studio asks for at 640x480 (off unless asked; numbers at `StereoHandTracker`). With the segment
kept to its largest connected part (`largest_component`) and the learned offset correction
fitted on 54 calibration recordings (`synth.studio`: a kNN one where the cloud is like the
calibration clouds, else a linear one), the held-out 640 median is 0.75 cm (0.87 linear alone).
"""

from __future__ import annotations

import sys
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from demograsp.errors import RecordingError
from demograsp.geometry.camera import StereoCamera
from demograsp.geometry.transforms import apply_transform
from demograsp.tracking.emshift import EMShiftTracker, TrackState

if TYPE_CHECKING:
    from demograsp.tracking.offset_model import KnnOffset
from demograsp.tracking.filter import (ParticleFilter3D, estimate_pixel_noise,
                                        estimate_point_noise, rts_smooth)
from demograsp.tracking.skin import find_hand



CSV_COLUMNS = ("frame", "t", "x", "y", "z", "confidence", "lost_left", "lost_right",
               "lx", "ly", "rx", "ry")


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


def _left_points(xs: np.ndarray, ys: np.ndarray, d: np.ndarray,
                 camera: StereoCamera) -> np.ndarray:
    """Left-camera 3D points (m) of left pixels (xs, ys) with disparities d (rectified)."""
    K = camera.K1
    Z = float(K[0, 0]) * float(np.linalg.norm(camera.T)) / np.asarray(d, np.float64)
    return np.c_[(xs - K[0, 2]) * Z / K[0, 0], (ys - K[1, 2]) * Z / K[1, 1], Z]


def _dense_step(width: int) -> int:
    """`dense_hand_points`' default pixel step: 2 from 480 px wide, else 1."""
    return 2 if width >= 480 else 1


def dense_hand_points(left_gray: np.ndarray, right_gray: np.ndarray, state: TrackState,
                      camera: StereoCamera, disparity_guess: float,
                      search: int | None = None, block: int | None = None,
                      n_sigma: float = 2.5, step: int | None = None,
                      mode: str | None = None, gain: np.ndarray | None = None,
                      return_pixels: bool = False):
    """3D points (left camera frame, m) of every pixel of the tracked region with a dense
    disparity, and each one's step-2 tracker weight.

    Why: two centroids of two segmentations, or one region's NCC shift, give the hand's depth
    only to a pixel or two of disparity (2-4 cm at 1 m); semi-global block matching
    (OpenCV StereoSGBM) over the tracker's region gives every hand pixel its own disparity,
    and the 3D mean of the hand's pixels is a point that corresponds in both views by
    construction. The pair must be rectified (`is_rectified`); disparities are searched within
    +-`search` px (default 16 px at 640 wide) of `disparity_guess` (left x - right x). Every
    `step`-th pixel in x and y gives a point (default 2 from 480 px wide, else 1: the mean
    hardly changes and the points cost 4x less). `gain` (H, W) multiplies each pixel's weight
    (e.g. `background_gain`: pixels that still show the scene as it was before the hand came
    count little). `return_pixels`: also each point's pixel (x, y) in the left image."""

    H, W = left_gray.shape[:2]
    search = max(8, int(round(16 * W / 640.0))) if search is None else int(search)
    block = (5 if W >= 480 else 3) if block is None else int(block)
    step = _dense_step(W) if step is None else max(1, int(step))
    x0, y0, x1, y1 = (int(v) for v in state.region)
    num = 16 * max(1, int(np.ceil(2 * search / 16.0)))
    lo = max(int(np.floor(disparity_guess)) - num // 2, 0)
    xa = max(x0 - lo - num, 0)
    empty = (np.zeros((0, 3)), np.zeros(0)) + ((np.zeros((0, 2)),) if return_pixels else ())
    if x1 - x0 < block or y1 - y0 < block or x1 <= xa:
        return empty
    disp = _sgbm_disparity(left_gray, right_gray, (y0, y1), (xa, x1), lo, num, block,
                           mode or SGBM_MODE)[::step, x0 - xa::step]
    yy, xx = np.mgrid[y0:y1:step, x0:x1:step]
    c = np.asarray(state.center, float)
    dx, dy = xx - c[0], yy - c[1]
    inv = np.linalg.inv(state.cov)
    m2 = inv[0, 0] * dx * dx + 2 * inv[0, 1] * dx * dy + inv[1, 1] * dy * dy
    w = np.zeros(disp.shape, np.float32)
    hw = state.weights[::step, ::step][:disp.shape[0], :disp.shape[1]]
    w[:hw.shape[0], :hw.shape[1]] = hw
    if gain is not None:
        w *= np.asarray(gain, np.float32)[y0:y1:step, x0:x1:step][:w.shape[0], :w.shape[1]]
    sel = (m2 < n_sigma ** 2) & (disp > lo + 0.5)
    if not sel.any():
        return empty
    X = _left_points(xx[sel], yy[sel], disp[sel], camera)
    if return_pixels:
        return X, w[sel].astype(np.float64), np.c_[xx[sel], yy[sel]].astype(np.float64)
    return X, w[sel].astype(np.float64)


def largest_component(points: np.ndarray, voxel: float) -> np.ndarray:
    """Which of `points` (N, 3) belong to their largest 3D-connected part (bool (N,)): the
    points binned in cubes of `voxel`, cubes touching at a face, edge or corner connected
    (scipy.ndimage.label), the part with the most points kept.

    Why: the segment window also holds hand-coloured things away from the hand (on studio
    seeds 34 and 35: points 13-35 cm in front of the fingers at rest, the released bottle
    15-19 cm in front of the retreating hand, which held the segment centre 6-7 cm back);
    they are not joined to the hand by points less than a voxel apart."""
    from scipy import ndimage

    P = np.asarray(points, float)
    keep = np.ones(len(P), bool)
    if len(P) < 2:
        return keep
    ijk = np.floor((P - P.min(axis=0)) / float(voxel)).astype(np.intp)
    grid = np.zeros(tuple(ijk.max(axis=0) + 1), bool)
    grid[tuple(ijk.T)] = True
    labels, n = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
    if n <= 1:
        return keep
    lab = labels[tuple(ijk.T)]
    return lab == np.argmax(np.bincount(lab, minlength=n + 1)[1:]) + 1


def hand_centroid_3d(points: np.ndarray, weights: np.ndarray, prior: np.ndarray | None = None,
                     radius: float = 0.12, iterations: int = 5, min_points: int = 20,
                     return_cov: bool = False):
    """The hand's 3D centre from dense points: mean shift with a ball of `radius` (m), each
    point weighted by its tracker weight (clipped to 0..2: hand-coloured pixels count, the
    table and the sleeve hardly), started at `prior` (the last frame's centre) or at the
    weighted points' median. NaN when too few points. `return_cov`: also the weighted 3x3
    covariance of the points inside the final ball (the visible hand's extent and
    orientation)."""
    X = np.asarray(points, float)
    wt = np.clip(np.asarray(weights, float), 0.0, 2.0)
    nan = (np.full(3, np.nan), np.full((3, 3), np.nan)) if return_cov else np.full(3, np.nan)
    if len(X) < min_points or wt.sum() <= 0:
        return nan
    has_prior = prior is not None and np.all(np.isfinite(prior))
    r2 = radius * radius

    def inside(p: np.ndarray) -> np.ndarray:
        D = X - p
        return wt * (np.einsum("ij,ij->i", D, D) < r2)

    # the prior first; the weighted points' median (a partition of all points) only if it fails
    for start in (0, 1) if has_prior else (1,):
        p = np.asarray(prior, float).reshape(3) if start == 0 else np.median(X[wt > 0], axis=0)
        found = False
        for _ in range(int(iterations)):
            k = inside(p)
            s = k.sum()
            if s <= 0:
                break
            found = True
            p_new = k @ X / s
            done = np.linalg.norm(p_new - p) < 1e-4
            p = p_new
            if done:
                break
        if found:           # a start with no hand points near it (a stale prior) is skipped
            if not return_cov:
                return p
            k = inside(p)
            D = X - p
            return p, (D * k[:, None]).T @ D / max(float(k.sum()), 1e-12)
    return nan


# `segment_hand_point` defaults, measured on studio seeds 11/12/13 (benchmarks/bench_stereo.py):
# the window (tracker-ellipse sigmas), the hand posterior a pixel needs and the ball (m)
SEGMENT_SIGMAS = 4.0
SEGMENT_POSTERIOR = 0.5
SEGMENT_RADIUS = 0.15
# how fast (m/s) the per-frame `hand_offset` vector may turn (`StereoHandTracker`)
HAND_OFFSET_RATE = 0.075
# the cloud's axes count where its covariance eigenvalues differ by this factor
HAND_AXES_RATIO = 1.5
# farther than this (degrees) from `hand_offset_ref` the per-frame offset is not believed
HAND_OFFSET_MAX_DEG = 45.0
SEGMENT_ABOVE_TABLE = 0.02      # m: nearer the table top a point counts as table
# m: voxel of the segment's 3D connectivity (`largest_component`; 0: every hand point of the
# window). Chosen on the development seeds 30-35 (benchmarks/bench_stereo.py --segment-connect,
# 3-seed filtered RMSE, median of 18): at 640x480 with the fit every 2nd frame 1.44 cm without,
# 1.34 / 1.19 cm at 2 / 1.5 cm voxels (1.5: better on 16, none worse by more than 0.013 cm,
# bottle35's 2.3 frames > 5 cm gone); 1.25 and 1 cm split hands (bottle32 1.7 and bottle34
# 1.3 frames > 5 cm), 3 cm joins the clutter again. At 320x240 (no fit) 1.68 -> 1.50 cm, book32
# 2.25 -> 1.14 and bottle34 4.15 -> 1.66 cm (17 and 19 frames > 5 cm -> 0), box33 1.96 ->
# 2.12 (the darkest skin's sparse segment). Held out (--more-seeds 20-25 --segment-connect 0,
# one run, the fit every 2nd frame): 640 1.12 -> 1.03 cm (bottle 1.73 -> 1.36), 320 1.54 -> 1.38, 27 of 36 better, 4
# worse (bottle20 640 1.12 -> 1.26); frames > 5 cm at 640: 11.3 -> 1.0 (bottle20). The bundled
# bottle demo got worse (1.41 -> 1.57 cm over its tracked frames; the grasps and retreats).
SEGMENT_CONNECT = 0.015
# the hand-model fit (`palm_fit`) runs every this many frames, the shift it found kept between
# (the studio asks for 3 at 640x480: `synth.studio.PALM_FIT_HINTS`)
PALM_FIT_EVERY = 1


def curl_shortening(cov: np.ndarray, extent: float) -> float:
    """How far (m) the hand cloud's major-axis standard deviation (sqrt of the largest
    eigenvalue of `cov`) falls short of `extent`; 0 when it is longer. Why: a hand curled round
    an object (the studio bottle's cylindrical grasp) shows a shorter cloud whose centre (the
    backs of the fingers) sits above the palm centre (`StereoHandTracker` `hand_curl_up`)."""
    ev = np.linalg.eigvalsh(np.asarray(cov, float))
    return max(0.0, float(extent) - float(np.sqrt(max(float(ev[-1]), 0.0))))


# `cloud_descriptors` groups and their sizes (`StereoHandTracker` `hand_offset_linear`)
CLOUD_DESCRIPTORS = {"axes": 9, "sigmas": 3, "curl": 1, "height_quantiles": 2, "median": 3,
                     "skew": 3}


def cloud_descriptors(points: np.ndarray, p: np.ndarray, cov: np.ndarray,
                      robot_T_left: np.ndarray, groups: list[str] | tuple[str, ...],
                      axes: np.ndarray | None = None, curl_extent: float = 0.045,
                      radius: float = SEGMENT_RADIUS) -> np.ndarray:
    """A hand segment cloud's shape as a few numbers (robot frame, m), for a linear palm-offset
    model (`StereoHandTracker` `hand_offset_linear`). `points` (N, 3) / `p` / `cov`: the
    segment's points, centre and covariance (left camera frame, `segment_hand_point`); the
    points within `radius` of `p` count. Groups, concatenated in the order given:
    "axes" the principal frame's x, y, z axes (`principal_frame`, or `axes` when given) in the
    robot frame (9); "sigmas" the square roots of `cov`'s eigenvalues, ascending (3); "curl"
    `curl_shortening(cov, curl_extent)` (1); "height_quantiles" the 5 and 95 % robot-frame
    heights of the points less the centre's (2; the 50 % one is the median's z); "median" the points' median less the centre
    (3); "skew" each robot axis' standardised third moment, clipped to +-3 (3). NaN where a
    group is not defined (axes of a round cloud, too few points).
    Why: the segment centre -> palm offset depends on how the hand is seen (turned, curled,
    partly hidden or with object points in the segment), which the cloud's shape shows."""
    T = np.asarray(robot_T_left, float)
    Tr = T[:3, :3]
    p = np.asarray(p, float).reshape(3)
    cov = np.asarray(cov, float).reshape(3, 3)
    X = np.asarray(points, float).reshape(-1, 3)
    near = X[np.sum((X - p) ** 2, axis=1) < radius * radius]
    if len(near) < 5:
        near = X
    rel = (near - p) @ Tr.T                       # the points about the centre, robot frame
    out: list[np.ndarray] = []
    for g in groups:
        if g == "axes":
            R = principal_frame(cov, p / np.linalg.norm(p), min_ratio=HAND_AXES_RATIO) \
                if axes is None else np.asarray(axes, float)
            out.append((Tr @ R).T.ravel())
        elif g == "sigmas":
            out.append(np.sqrt(np.maximum(np.linalg.eigvalsh(cov), 0.0)))
        elif g == "curl":
            out.append(np.array([curl_shortening(cov, curl_extent)]))
        elif g in ("height_quantiles", "median", "skew"):
            if len(rel) < 5:
                out.append(np.full(3, np.nan))
            elif g == "height_quantiles":
                out.append(np.percentile(rel[:, 2], [5.0, 95.0]))
            elif g == "median":
                out.append(np.median(rel, axis=0))
            else:
                r2 = rel * rel                   # products, not ** 3: float pow is 5x slower
                m2 = np.maximum(np.mean(r2, axis=0), 1e-12)
                out.append(np.clip(np.mean(r2 * rel, axis=0) / m2 ** 1.5, -3.0, 3.0))
        else:
            raise ValueError(f"unknown cloud descriptor {g!r} (one of "
                             f"{', '.join(CLOUD_DESCRIPTORS)})")
    return np.concatenate(out) if out else np.zeros(0)


def linear_offset_model(model: dict, source: str = "hand_offset_linear"
                        ) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Check a linear palm-offset model {"features": [group, ...], "weights": (k, 3),
    "bias": (3,)} (`cloud_descriptors` groups, k their total size; robot frame, m) and return
    (features, weights, bias); ValueError naming `source` and the field otherwise."""
    if not isinstance(model, dict):
        raise ValueError(f"{source} must be an object with features, weights, bias")
    feats = model.get("features")
    if not isinstance(feats, (list, tuple)) or not all(f in CLOUD_DESCRIPTORS for f in feats):
        raise ValueError(f"{source}.features must be a list of {', '.join(CLOUD_DESCRIPTORS)}")
    k = sum(CLOUD_DESCRIPTORS[f] for f in feats)
    try:
        W = np.asarray(model.get("weights"), float).reshape(k, 3)
        b = np.asarray(model.get("bias"), float).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"{source}.weights must be {k} x 3 and {source}.bias 3 numbers "
                         f"(for features {list(feats)})") from None
    if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
        raise ValueError(f"{source}.weights and bias must be finite")
    return list(feats), W, b


PACKAGE_MODEL_PREFIX = "package:"


def knn_offset_model(model: "KnnOffset | str | Path", source: str = "hand_offset_knn"
                     ) -> "KnnOffset":
    """A kNN palm-offset model (`offset_model.KnnOffset`) from itself, a file path or
    "package:NAME" (a model shipped in demograsp/data, e.g. the studio hand's); ValueError
    naming `source` and the file otherwise."""
    from demograsp.tracking.offset_model import KnnOffset

    if isinstance(model, KnnOffset):
        return model
    if not isinstance(model, (str, Path)):
        raise ValueError(f"{source} must be a KnnOffset or the path of one (.npz), not "
                         f"{type(model).__name__}")
    text = str(model)
    if text.startswith(PACKAGE_MODEL_PREFIX):
        from importlib.resources import files

        name = text[len(PACKAGE_MODEL_PREFIX):]
        if not name or "/" in name or "\\" in name or name.startswith("."):
            raise ValueError(f"{source}: {text!r} does not name a file in demograsp/data")
        path = Path(str(files("demograsp") / "data" / name))
    else:
        path = Path(text)
    try:
        return KnnOffset.load(path)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None


def linear_offset_clip(model: dict, source: str = "hand_offset_linear") -> np.ndarray | None:
    """The optional descriptor range of a linear palm-offset model (`linear_offset_model`):
    "clip" [[lo, hi], ...] (k x 2, lo <= hi, finite) -> (k, 2) array, or None without one;
    ValueError naming `source` otherwise. The tracker clips each descriptor into it before
    the correction, so a cloud unlike any the model was fitted on (a hand mostly hidden
    behind the object) is not extrapolated to."""
    if model.get("clip") is None:
        return None
    k = sum(CLOUD_DESCRIPTORS[f] for f in model["features"])
    try:
        C = np.asarray(model["clip"], float).reshape(k, 2)
    except (TypeError, ValueError):
        raise ValueError(f"{source}.clip must be {k} pairs [lo, hi]") from None
    if not (np.all(np.isfinite(C)) and np.all(C[:, 0] <= C[:, 1])):
        raise ValueError(f"{source}.clip must be finite pairs with lo <= hi")
    return C


def hand_posterior_image(tracker: EMShiftTracker, frame_bgr: np.ndarray,
                         box: tuple[int, int, int, int]) -> np.ndarray | None:
    """P(hand | feature bin) of every pixel of `box` (x0, y0, x1, y1), averaged over 3x3
    (float32, box shape), from the tracker's start-frame hand-vs-surroundings histograms
    (`EMShiftTracker.hand_prob_`); None when the tracker has none.

    Why: the step-2 weights sqrt(model / r) are relative to the current region's own
    histogram, so which hand pixels count changes with where the ellipse sits on the hand;
    the posterior is fixed at the start and means the same in every frame."""
    import cv2

    prob = getattr(tracker, "hand_prob_", None)
    if prob is None:
        return None
    bins = tracker.fx.bin_image(frame_bgr, box, 1)
    p = np.asarray(prob, np.float32)[bins]
    return cv2.blur(p, (3, 3), borderType=cv2.BORDER_REPLICATE)


def principal_frame(cov: np.ndarray, view_dir: np.ndarray, reference: np.ndarray | None = None,
                    min_ratio: float = 1.0) -> np.ndarray:
    """3x3 rotation (columns x, y, z) of a hand cloud's principal axes: x the major axis
    (along the fingers), pointing against `view_dir` (camera -> hand: the demonstrator
    reaches toward the cameras), z the minor axis (the palm normal), pointing along
    `view_dir` (the cameras see the back of the hand), y = z x x. With `reference` (the last
    frame's frame) the signs follow it instead (a hand turned sideways makes the view rule
    ambiguous). NaN for a degenerate cloud, or when an axis is not defined: an eigenvalue
    ratio (major / middle or middle / minor) below `min_ratio`."""
    C = np.asarray(cov, float)
    if not np.all(np.isfinite(C)):
        return np.full((3, 3), np.nan)
    ev, V = np.linalg.eigh(C)
    if ev[2] < min_ratio * ev[1] or ev[1] < min_ratio * max(ev[0], 1e-30):
        return np.full((3, 3), np.nan)
    v = np.asarray(view_dir, float)
    if reference is not None and np.all(np.isfinite(reference)):
        ref = np.asarray(reference, float)
        x = V[:, 2] if V[:, 2] @ ref[:, 0] >= 0 else -V[:, 2]
        z = V[:, 0] if V[:, 0] @ ref[:, 2] >= 0 else -V[:, 0]
    else:
        x = V[:, 2] if V[:, 2] @ v <= 0 else -V[:, 2]
        z = V[:, 0] if V[:, 0] @ v >= 0 else -V[:, 0]
    y = np.cross(z, x)
    n = np.linalg.norm(y)
    if n < 1e-9:
        return np.full((3, 3), np.nan)
    y /= n
    return np.c_[x, y, np.cross(x, y)]


def frame_offset(cov: np.ndarray, p: np.ndarray, offset: np.ndarray,
                 min_ratio: float = 1.0) -> np.ndarray:
    """`offset` (3,), given in the principal frame (`principal_frame`) of a hand cloud with
    covariance `cov` centred at `p` (left camera frame; the view direction is p's), turned
    into the left camera frame; NaN where the cloud's axes are not defined."""
    R = principal_frame(cov, p / np.linalg.norm(p), min_ratio=min_ratio)
    return R @ np.asarray(offset, float).reshape(3)


def segment_hand_point(left_gray: np.ndarray, right_gray: np.ndarray, left_bgr: np.ndarray,
                       state: TrackState, tracker: EMShiftTracker, camera: StereoCamera,
                       disparity_guess: float, prior: np.ndarray | None = None,
                       search: int | None = None, sigmas: float = SEGMENT_SIGMAS,
                       posterior: float = SEGMENT_POSTERIOR, radius: float = SEGMENT_RADIUS,
                       visible_radius: float = 0.12, gain: np.ndarray | None = None,
                       floor: tuple[np.ndarray, float] | None = None,
                       above: float = SEGMENT_ABOVE_TABLE,
                       offset_frame: np.ndarray | None = None, return_cov: bool = False,
                       return_window: bool = False, connect: float | None = None):
    """The 3D centre (left camera frame, m) of the whole visible hand segment, and the
    visible-hand centre it starts from: the dense points (`dense_hand_points`) of a window
    `sigmas` tracker-sigmas wide; the visible-hand centre is `hand_centroid_3d` over the
    points of the tracker's 2.5-sigma ellipse with their step-2 weights (times `gain`) in a
    ball of `visible_radius` from `prior` (the last frame's visible centre); the segment
    centre a mean shift from there, in a ball of `radius`, over the points whose pooled hand
    posterior (`hand_posterior_image`) is at least `posterior`, each counted once, and that
    belong to the largest 3D-connected part of them (`largest_component` with voxels of
    `connect` m, default `SEGMENT_CONNECT`; 0: all of them).
    `offset_frame` (3,): a hand-model offset in the segment's principal frame
    (`principal_frame` of its points in the ball) added to the centre: the palm centre moves
    with the hand's orientation, a constant camera-frame offset does not.
    `floor` (n, d): a point's height over the table is n . p + d (left frame); points less
    than `above` over it are the table, not the hand (skin-hued wood passes the posterior).
    Returns the segment centre, or with `return_cov` (qualifying points (N, 3), segment
    centre, their 3x3 covariance in the ball, visible centre); NaN where too few points
    qualify (the segment centre is the visible one when too few segment points are left).
    `return_window` (with `return_cov`): the window's depth image as well
    (`handfit.DepthWindow`: every pixel with a disparity, hand where the posterior qualifies;
    None without points), for the hand-model fit's free-space test.

    Why: the step-2-weighted centre of the 2.5-sigma region follows where the ellipse sits on
    the hand (toward the fingers on one recording, the wrist on another), so its offset to
    the palm centre differed by 2-3 cm between studio recordings; the whole segment's centre
    keeps a steadier offset (benchmarks/bench_stereo.py). Started from the visible centre
    each frame, not from its own last value, so it cannot creep along the arm. The largest
    connected part only: hand-coloured clutter in the window (a released bottle, things in
    front of the fingers) pulled the centre by several cm inside the ball, and the hand-model
    fit's cloud (all qualifying points) by more (`SEGMENT_CONNECT`)."""
    from demograsp.tracking.emshift import ellipse_box

    nan3, nan33 = np.full(3, np.nan), np.full((3, 3), np.nan)
    box = ellipse_box(state.center, state.cov, sigmas, left_gray.shape)
    post = hand_posterior_image(tracker, left_bgr, box)
    if post is None:
        post = np.zeros((box[3] - box[1], box[2] - box[0]), np.float32)
    wide = TrackState(center=state.center, cov=state.cov, weights=post, region=box,
                      iterations=state.iterations, score=state.score, lost=state.lost)
    pts, wp, xy = dense_hand_points(left_gray, right_gray, wide, camera, disparity_guess,
                                    search=search, n_sigma=sigmas, return_pixels=True)
    window = None
    if return_window:
        from demograsp.tracking.handfit import DepthWindow

        window = DepthWindow.from_points(xy, pts[:, 2], wp >= posterior, camera.K1,
                                         _dense_step(left_gray.shape[1]))

    def out(*r):
        return r + (window,) if return_window else r

    if len(pts) == 0:
        return out(pts, nan3, nan33, nan3) if return_cov else nan3
    # the visible-hand centre: the tracker's own region, ellipse and weights
    x0, y0, x1, y1 = (int(v) for v in state.region)
    ix, iy = xy[:, 0].astype(int), xy[:, 1].astype(int)
    ins = (ix >= x0) & (ix < x1) & (iy >= y0) & (iy < y1)
    d = xy - np.asarray(state.center, float)
    ins &= np.einsum("ni,ij,nj->n", d, np.linalg.inv(state.cov), d) < 2.5 ** 2
    hw = np.asarray(state.weights)
    wv = np.zeros(len(pts))
    ok = ins & (iy - y0 < hw.shape[0]) & (ix - x0 < hw.shape[1])
    wv[ok] = hw[iy[ok] - y0, ix[ok] - x0]
    if gain is not None:
        wv[ok] *= np.asarray(gain)[iy[ok], ix[ok]]
    p_vis, cov_vis = hand_centroid_3d(pts, wv, prior, radius=visible_radius, return_cov=True)
    if not np.all(np.isfinite(p_vis)):
        return out(pts[:0], nan3, nan33, nan3) if return_cov else nan3
    keep = wp >= posterior
    if floor is not None:
        keep &= pts @ np.asarray(floor[0], float) + float(floor[1]) >= above
    seg = pts[keep]
    connect = SEGMENT_CONNECT if connect is None else float(connect)
    if connect > 0 and len(seg):
        seg = seg[largest_component(seg, connect)]
    p, cov = hand_centroid_3d(seg, np.ones(len(seg)), p_vis, radius=radius, return_cov=True)
    if not np.all(np.isfinite(p)):
        return out(pts[wv > 0], p_vis, cov_vis, p_vis) if return_cov else p_vis
    if offset_frame is not None:
        off = frame_offset(cov, p, offset_frame)
        if np.all(np.isfinite(off)):
            p = p + off
    return out(seg, p, cov, p_vis) if return_cov else p


def background_gain(gray: np.ndarray, background: np.ndarray, known: np.ndarray,
                    region: tuple[int, int, int, int], threshold: float = 12.0,
                    floor: float = 0.05) -> np.ndarray:
    """Per-pixel weight gain (H, W) float32 inside `region` (x0, y0, x1, y1; 1 elsewhere): `floor`
    where the grey image still equals the `background` (the scene before the hand came there,
    |difference| <= `threshold` after a 3x3 blur) and `known` says the background pixel is
    real (not the hand itself at the start), else 1.

    Why (measured on the studio bottle recordings): while the hand closes around the bottle,
    both 2D trackers slide onto the bottle's red cap -- skin-hued, as far away as the hand, so
    epipolar, depth and speed checks all pass and the dense 3D centre sat 6-13 cm off for
    about 12 frames. The cap is a static part of the scene: pixels that have not changed since
    the start cannot be the moving hand."""
    import cv2

    H, W = gray.shape[:2]
    out = np.ones((H, W), np.float32)
    x0, y0, x1, y1 = (int(v) for v in region)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 <= x0 or y1 <= y0:
        return out
    a = gray[y0:y1, x0:x1].astype(np.int16)
    b = background[y0:y1, x0:x1].astype(np.int16)
    d = cv2.blur(np.abs(a - b).astype(np.float32), (3, 3))
    same = (d <= threshold) & known[y0:y1, x0:x1]
    out[y0:y1, x0:x1] = np.where(same, np.float32(floor), np.float32(1.0))
    return out


def _near_hand_3d(mask_l: np.ndarray, mask_r: np.ndarray, left_bgr: np.ndarray,
                  right_bgr: np.ndarray, camera: StereoCamera, radius: float = 0.15,
                  floor: tuple[np.ndarray, float] | None = None,
                  above: float = SEGMENT_ABOVE_TABLE) -> tuple[np.ndarray, np.ndarray]:
    """`StereoHandTracker(depth_model=True)`: the two hand detections' masks less the pixels
    whose dense-stereo 3D point (StereoSGBM over the left mask's box, a rectified pair) lies
    farther than `radius` m from the median of the left mask's points; the right mask loses
    the same points, shifted by their disparity. Pixels without a disparity stay. Why: the
    resting hand seen above a bottle overlaps the bottle's red cap in the image (30 cm nearer
    the cameras); a model that learned the cap's colours slid onto it during the reach.
    `floor` (n, d; height over the table n . p + d, left frame): the points less than `above`
    over it go too (`depth_model_table`), unless they are most of the mask."""
    import cv2

    ml, mr = np.asarray(mask_l, bool), np.asarray(mask_r, bool)
    if not ml.any():
        return ml, mr
    H, W = ml.shape
    g = cv2.cvtColor(np.ascontiguousarray(left_bgr), cv2.COLOR_BGR2GRAY)
    go = cv2.cvtColor(np.ascontiguousarray(right_bgr), cv2.COLOR_BGR2GRAY)
    fb = float(camera.K1[0, 0]) * float(np.linalg.norm(camera.T))
    lo = int(np.floor(fb / 2.5))
    num = 16 * int(np.ceil((fb / 0.4 - lo) / 16.0))
    block = 5 if W >= 480 else 3
    ys, xs = np.nonzero(ml)
    y0, y1 = max(int(ys.min()) - block, 0), min(int(ys.max()) + block + 1, H)
    x0, x1 = int(xs.min()), min(int(xs.max()) + block + 1, W)
    xa = max(x0 - lo - num, 0)
    disp = _sgbm_disparity(g, go, (y0, y1), (xa, x1), lo, num, block, "sgbm")
    d = disp[ys - y0, xs - xa]
    ok = d > lo + 0.5
    if ok.sum() < 20:
        return ml, mr
    X = _left_points(xs[ok], ys[ok], d[ok], camera)
    med = np.median(X, axis=0)
    far = (np.linalg.norm(X - med, axis=1) > radius) & (X[:, 2] < med[2] - 0.5 * radius)
    if far.mean() > 0.5:
        far[:] = False
    if floor is not None:
        table = X @ np.asarray(floor[0], float) + float(floor[1]) < above
        if table.mean() <= 0.5:
            far |= table
    if not far.any():
        return ml, mr
    fy, fx, fd = ys[ok][far], xs[ok][far], d[ok][far]
    out_l = ml.copy()
    out_l[fy, fx] = False
    drop_r = np.zeros_like(mr)
    xr = np.round(fx - fd).astype(int)
    inside = (xr >= 0) & (xr < W)
    drop_r[fy[inside], xr[inside]] = True
    drop_r = cv2.dilate(drop_r.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    out_r = mr & ~drop_r
    return out_l, (out_r if out_r.sum() >= 0.3 * max(int(mr.sum()), 1) else mr)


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


class _LazyGray:
    """The two frames in grey, converted on first use."""

    def __init__(self, left: np.ndarray, right: np.ndarray) -> None:
        self._bgr = (left, right)
        self._gray: list[np.ndarray | None] = [None, None]

    def __getitem__(self, i: int) -> np.ndarray:
        if self._gray[i] is None:
            import cv2

            self._gray[i] = cv2.cvtColor(self._bgr[i], cv2.COLOR_BGR2GRAY)
        return self._gray[i]


@dataclass
class _Given:
    """An initial ellipse given by the caller instead of a skin detection."""

    center: np.ndarray
    cov: np.ndarray
    mask: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, float).reshape(2)
        self.cov = np.asarray(self.cov, float).reshape(2, 2)


@dataclass
class StereoState:
    """One frame of stereo tracking. Positions in metres; NaN where unknown."""

    p_robot: np.ndarray              # (3,) the output: filtered (or raw when filter=False)
    p_raw_robot: np.ndarray          # (3,) plain triangulation of the two centres
    p_left: np.ndarray               # (3,) the output in the left camera frame
    confidence: float
    left: TrackState | None
    right: TrackState | None
    lost_left: bool
    lost_right: bool
    started: bool
    epipolar_px: float = float("nan")
    cov6: np.ndarray | None = None   # filter posterior (left frame) for offline smoothing
    reinit: bool = False
    v_left: np.ndarray | None = None  # filter velocity (left frame, m/s)
    match_right: np.ndarray | None = None  # right point matched to the left centre (px)
    match_score: float = float("nan")     # its NCC peak
    match_left: np.ndarray | None = None  # left point paired with match_right (dense mode)
    dense_cov: np.ndarray | None = None   # (3, 3) spread of the dense hand points (left frame)
    dense_points: int = 0                 # how many dense points the hand point came from


class StereoHandTracker:
    """Two EM-shift trackers + triangulation + a 3D particle filter.

    `robot_T_left` maps left-camera points to the robot frame. `features` goes to both 2D
    trackers; `filter=False` outputs the plain triangulation (the paper's 'rough' estimate).
    `epipolar_tol` (px) is the largest epipolar distance accepted between the two centres, at
    initialisation and while tracking, raised to `epipolar_rel` times the hand ellipse's mean
    standard deviation for big hands (two views of a blob never segment identically);
    `depth_range` (m) bounds plausible hand distances.
    `reinit_after` frames with both views lost trigger a new skin initialisation.
    `correspondence`: "centroid" (default) pairs the two tracked centres (the paper); "match"
    pairs the left centre with the point where the left hand region matches the right image
    (`match_right`, NCC peak >= `min_match`; else it falls back to the right centre);
    "dense" pairs the two projections of the visible hand's 3D centre from dense stereo over
    the left region (`dense_hand_points`, `hand_centroid_3d` with a ball of `dense_radius` m,
    started at the last frame's centre when `dense_prior`); a centre off the tracked ellipse
    (2.5 sigma) is not believed and the tracked centres are paired instead. `background`
    (dense only, off by default): pixels still equal to the left start frame count little
    (`background_gain`). Measured with the studio hints, skin init, filtered RMSE / worst cm
    off -> on: box 640 1.41/2.2 -> 1.00/3.6, 320 1.76/4.8 -> 1.47/3.5; book 640 1.51/2.7 ->
    1.88/3.4, 320 1.62/3.5 -> 1.69/3.3; bottle 640 3.17/12.0 -> 3.18/9.6, 320 3.01/11.7 ->
    3.09/12.1: not a win on the bottle, so not the default.
    `hand_point` (dense only): "visible" tracks that centre of the tracker's region; "segment"
    the 3D centre of the whole hand segment (`segment_hand_point`: dense points of a 4-sigma
    window with hand posterior >= 0.5, started at the visible centre, points less than 2 cm
    above the table at `table_z` (robot frame) left out), whose offset to the palm centre
    varies less between recordings; `hand_offset` (3,) adds a hand-model offset in the
    segment's principal frame (`principal_frame`) every frame, turned at most
    `HAND_OFFSET_RATE` m/s (the cloud's axes can swap between frames). Studio, skin init,
    filtered RMSE cm (4 filter seeds) with the offsets of seeds 11/12/13 (bench_stereo),
    visible -> segment -> segment + hand_offset, 640: box1 1.51 -> 1.42 -> 1.41, box11 1.38
    -> 1.12 -> 0.99, book4 1.45 -> 1.19 -> 0.73, book13 2.40 -> 1.11 -> 0.75, bottle3 2.90
    -> 2.12 -> 2.23, bottle12 4.12 -> 3.61 -> 3.45; 320: box1 1.86 -> 1.37 -> 0.99, box11
    2.06 -> 1.11 -> 1.08, book4 1.55 -> 1.24 -> 0.99, book13 1.91 -> 1.41 -> 1.24, bottle3
    2.77 -> 2.31 -> 2.50, bottle12 3.47 -> 2.52 -> 2.30.
    `hand_curl_up` (m per m, 0 = off) with `hand_curl_extent` (m): the per-frame offset gains
    `hand_curl_up` x `curl_shortening` (how far the segment cloud's major-axis sigma is below
    the extent) along the robot's up axis (`robot_T_left`). Why (error decomposed by phase,
    8 filter seeds): the bottle's grasp phase was the largest component left on the held-out
    bottle3 640 (46 % of its squared error; a steady (-0.5, +0.7, +3.2) cm, robot frame; 2.4
    cm high at 320, bottle12 2.5, the demo bottle 1.9): the hand curled round the bottle shows
    a short cloud (major sigma 3.3-3.9 cm against 6-7 cm open) of finger backs above the palm
    centre. The studio hints (extent 4.5 cm: the shortest resting, open hand of the
    calibration recordings 11/12/13; up -2.18, a robust fit over their frames; nothing else
    changed), filtered RMSE cm / worst frame / frames > 5 cm, mean over filter seeds 0-7, same
    tracks, off -> on: 640 bottle3 1.97/6.0/1.0 -> 1.36/6.2/1.1 (raw 2.02 -> 1.40), bottle12
    3.46/7.2/18 -> 3.32/7.3/17, box1 1.19, book4 0.73, box11 1.01, book13 0.75 unchanged; 320
    bottle3 1.98/7.2/7.6 -> 1.61/6.6/7.0, bottle12 2.10 -> 2.05, box1 0.99 -> 1.06 (raw 0.94
    -> 1.02: its grasp clouds are short too -- box-top points in the segment -- and not
    curled), book4 / box11 / book13 unchanged; bundled demo bottle (seed 0) 2.15/12.2/26 ->
    1.94/11.7/23, demo box / book unchanged (`demograsp demo` evaluation, all tracked frames:
    bottle 2.35/14.3 -> 2.17/17.4 cm; filter seeds 0-5 2.53/16.1 -> 2.37/17.3, the worst frame
    one where both views are lost and the filter coasts); throughput unchanged (bottle3 640,
    same run: 82.0 -> 83.1 pairs/s). Measured and dropped on the same captured clouds
    (offsets refitted on the calibration recordings each time): a curl term in the principal
    frame (3 factors: bottle3 640 1.46, but the demo bottle 2.15 -> 2.62 -- the lateral part
    flips with the side the bottle is gripped from; without it 2.32); the cloud's median, its
    kernel-density mode, the mean trimmed along the viewing ray or along the finger axis,
    offsets along the mean viewing ray (with or without a constant or the principal axes): no
    better than the principal-frame offset (held-out per-frame RMSE 1.36-2.2 against 1.46
    cm); the filter's measurement weight scaled by the cloud's point count against its
    running median (bottle3 640 1.97 -> 1.94, book13 320 1.22 -> 1.30); `accel_sigma` 8 or
    12 in place of 4 (16 filter seeds: bottle3 640 1.43 -> 1.54 / 1.48, bottle3 320 1.58 ->
    1.52); EM weights of pixels still equal to the start frame (both views) damped to 0.05,
    alone or with `depth_model` (seed 0: bottle3 640 2.01 -> 2.36, box1 640 1.27 -> 1.40 /
    1.36, bottle12 640 3.45 -> 3.33 / 3.25); the segment's points still equal to the start
    frame (`background_gain` over the 4-sigma window: the box top, the cap) left out (seed 0:
    box1 640 1.27 -> 1.64, bottle3 640 1.37 -> 1.47, book4 640 0.74 -> 0.72).
    `hand_offset_linear` ({"features", "weights", "bias"}, robot frame, m; None = off): a
    learned linear correction of that per-frame offset from the segment cloud's shape
    (`cloud_descriptors`), added where the cloud's axes are defined (the curl term stays);
    with an optional "clip" range (`linear_offset_clip`) the descriptors are clipped into it
    first. Why: what the hand-built offset missed follows how the hand is seen (turned, curled,
    partly behind the object). The studio hints: ridge (alpha 3, standardised, robust;
    `offset_model.fit_linear_offset`) of the truth - offset-centre residual on axes (9) +
    sigmas + 5/95 % heights + median of calibration-only recordings (11/12/13 and the three
    objects at seeds 40-47, both sizes; `benchmarks/calibrate_hand_offset.py`),
    `palm_offset_left` refitted. The numbers below are from when it was fitted on 11/12/13
    alone (`synth.studio` has today's). Filtered
    RMSE / worst / frames > 5 cm, filter seeds 0-7, each recording tracked end to end with
    and without it (same code): held-out 640 box1 1.19/2.2/0 -> 1.11/2.3/0, book4 0.73 ->
    0.71, bottle3 1.36/6.2/1.1 -> 1.24/6.2/1.6; 320 box1 1.06 -> 1.00, book4 0.97 -> 1.02,
    bottle3 1.61/6.6/7.0 -> 1.51/6.1/5.6; demo bottle 2.07/15.1/25 -> 1.86/11.6/23, box
    1.21 -> 1.08, book 1.36 -> 1.31; calibration 640 box11 1.01 -> 0.97, book13 0.75 -> 0.59,
    bottle12 3.32/7.3/16.5 -> 2.95/7.0/13.4; 320 box11 1.12 -> 1.01, book13 1.23 -> 1.28,
    bottle12 2.05 -> 1.76. `demograsp demo` evaluation (all tracked frames, seed 0): bottle
    2.17/17.4 -> 2.19/15.1, box 1.24/4.4 -> 1.06/4.1, book 1.36/5.0 -> 1.30/5.0 cm, 10/10
    everywhere. About 0.3 ms a frame (the quantiles). It is learned from the same three
    objects: left out one calibration object at a time, every variant was worse than the
    hand-built offset on the object left out (per-frame 1.58 -> 1.7-2.2 cm) -- a new object
    needs its own calibration recording. Measured and dropped (4 filter seeds, offline on
    the captured clouds, HEAD 1.20 / 0.73 / 1.35 at 640): the hand-built offset replaced by
    a linear model (every group plus absolute height and depth: book4 640 0.99, 320 1.15);
    corrections on the sigmas alone (box1 640 1.23), axes + sigmas at alpha 1 (box1 640
    1.27), sigmas + heights + median (bottle3 320 1.58 -> 1.83), every group with curl and
    skew (8 seeds: book4 640 0.83), alpha 10 (half the gain); the segment's points whose
    depth equals the start frame's at that pixel (within 2 cm: static scene -- box top,
    cap) left out, offsets refitted (book4 640 0.99, demo bottle 2.28: the fingers on the
    object are at its depth; box1's grasp bias (+1.6, +0.7, +0.2) cm stayed, so it is not
    box-top points); the filter's pixel sigma halved (demo mean 1.55 -> 1.42 but held-out
    1.150 -> 1.164, bottle3 640 1.40).
    `hand_offset_knn` (an `offset_model.KnnOffset`, its .npz path or "package:NAME"; None =
    off): that correction as the mean of the k calibration frames whose clouds look most
    alike (every descriptor group, standardised; the studio's: k = 15 of 33448 frames), in
    place of the linear one wherever the cloud's k-th neighbour is within the model's gate
    (the distance 99 % of the calibration frames' own are within); beyond it, the linear
    one. Why: the residual is not linear in
    the cloud's shape -- a hand opening to let go of the bottle, fingers towards the camera,
    needed 5 cm more depth than the linear correction gave (development bottle50 640, frames
    289-294). Development recordings (seeds 30-35 both sizes and bottles 50-59, each tracked
    end to end, 3 filter seeds), median filtered RMSE against the linear correction alone:
    fitted on the linear model's 54 calibration recordings with k = 10, 640 0.938 -> 0.736
    cm (17 of 18 better), 320 1.342 -> 0.995, bottles 1.275 -> 1.075, frames > 5 cm 24.0 ->
    24.7; on those and 48 more (seeds 60-67, 102 recordings) with k = 10: 0.721 / 0.979 /
    0.998, 22.0; with k = 15 (shipped): 0.697 / 0.930 / 1.002, 21.7. Without the gate, a
    cloud just after a lost view (book35 320 frame 149, 10th neighbour at 6.3 against the
    gate's 5.6) took a 7 cm correction that the offset's rate limit then held for 10 frames
    (10 frames > 5 cm). Held out (bench_stereo --product-only --more-seeds 20-25), the 54-
    recording k = 10 model: 640 0.874 -> 0.753 cm (21 of 27 better), 320 1.146 -> 0.999;
    frames > 5 cm 640 5.3 -> 3.7, 320 2.3 -> 25.0 (book19, the hand at rest at the end, where
    the 10 neighbours' offsets spread 2-4 cm); the shipped model, held out once after it was
    chosen: 640 0.874 -> 0.765 (22 of 27 better; 16 -> 24 <= 1 cm), 320 1.146 -> 0.934,
    frames > 5 cm 640 5.3 -> 16.0 (bottle22 12.7: after a lost view at frame 128 the track
    went another way), 320 2.3 -> 0. About 0.9 ms a frame (the descriptors, and the query of
    `scipy.spatial.cKDTree`).
    A view lost (or dropped as inconsistent) for `reseed_after` frames while the other tracks
    is re-seeded: the good view's hand region is searched along the epipolar line in the
    lost view (`epipolar_box`, depths within `reseed_depth` of the filter's estimate) and the
    lost tracker restarts at a match with NCC >= `reseed_min`.
    Both trackers jumping together onto another skin-coloured object (the face) is caught in
    3D: a triangulated point farther from the last accepted one than `max_speed` (m/s) allows
    marks both views lost, for at most `max_jump_frames` frames in a row (then the new place
    is believed).
    `rescue` (default on): when a view's score falls below `rescue_ratio` (0.85) times its
    median over the last 50 frames, EM restarts with the start ellipse from the result and 4
    points `rescue_sigmas` (1.5) start-sigmas around it, keeping the best score (`_rescue`).
    Why (studio bottle, frames ~226-237): both trackers slide onto the bottle's skin-hued cap
    while the hand closes around the bottle; EM started at the true centre then scores
    0.86-0.90 against 0.55-0.69 where the track sits, so the right basin wins on the score
    once a start lands in it. Filtered RMSE / mean worst frame cm over 4 filter seeds (demo: 3),
    off -> on: bottle3 320 2.92/10.3 -> 2.83/8.7, bottle12 320 4.19/17.0 -> 3.48/9.6,
    bottle3 640 3.10/9.9 -> 2.96/7.7, bottle12 640 4.23/11.8 -> 4.13/6.5, demo bottle
    2.79/12.6 -> 2.82/11.3, demo book 1.90/5.4 -> 1.88/4.9; the other box / book recordings
    within 0.04 cm. The ratio matters: 0.75 was worse than off on the bottles, 0.8 between.
    Measured and dropped: a second EM start from a constant-velocity 3D prediction (bottle12
    320 4.19 -> 4.54 cm: the dense 3D points follow the drifting trackers, so their velocity
    points the wrong way).
    `last_gate` (default on): 2D positions are checked against the last accepted 3D point
    (projected; reach in px = `max_speed` x time since + 5 cm, `_reach_px`). Why (demo
    bottle, 320x240): a lost view's own search re-acquired the demonstrator's neck ~150 px
    away, scoring higher (0.72) than the hand (0.55-0.62), so the lower-scoring, correct view
    was dropped and the neck's single ray steered the filter (9-12 cm). Now, with no filter
    in the loop (offline tracking), of two inconsistent views the one out of reach goes
    (else the lower score, as before); a view tracking alone out of reach is not believed
    (both lost); and a view dropped for such a jump is re-seeded with its own model (EM
    from the epipolar match, `relocate`) -- a new model from the match had stuck on the
    bottle's cap. Filtered RMSE cm / worst frame cm / frames > 5 cm, off -> on, same run,
    studio hints with `hand_point="segment"`: demo bottle 2.46/11.8/55 -> 2.19/11.1/28,
    bottle3 320 2.00/10.4/7 -> 1.84/5.7/5 (with the visible-hand point, 3 filter seeds:
    3.00/11.1/74 -> 2.65/11.2/49 and 2.83/8.5/13.3 -> 2.76/7.8/9.3); every other studio
    recording (both sizes) and the demo box / book unchanged to the digit; `demograsp demo`
    bottle track 2.95/12.4 -> 2.74/12.4 cm, 10/10 everywhere. Measured and dropped: the same re-seed with the old model for
    every lost view (book13 640 1.48 -> 2.75 cm, box1 320 1.81 -> 11.1 cm); a search window
    around the last point for a lost view's own re-acquisition (demo bottle 3.00 -> 4.16 cm,
    495 frames > 5 cm); in EMShiftTracker, EM weights damped on pixels unchanged for 4
    frames (bottle12 640 4.13 -> 4.91 cm: the cap next to the moving hand counts as moving),
    motion-masked weight peaks as rescue starts (bottle3 640 2.97 -> 3.38 cm), weight peaks
    within 5 sigmas as rescue starts (bottle12 640 4.13 -> 9.43: the box's print scores
    0.93), a model damped on the start frame's other skin-coloured blobs (worse everywhere).
    `depth_model` (off by default): the skin initialisation's hand masks lose the pixels
    that dense stereo puts well in front of the hand (`_near_hand_3d`) before the models are
    built. Why (studio bottle12 640, frames 271-283): the resting hand, seen above the
    bottle, overlaps the bottle's red cap in the image, so the motion-found hand mask holds
    the cap (hand posterior 1.0 there) and both trackers later stop on the cap while the
    hand reaches behind the bottle. Filtered RMSE cm (mean of filter seeds 0-3) / frames
    > 5 cm, off -> on, same captured runs: bottle12 640 3.46/18.2 -> 3.39/20.5, 320
    2.09/4.0 -> 2.19/8.2; bottle3 640 1.97/1.0 -> 1.97/1.0, 320 1.92/6.0 -> 1.92/6.0; box1
    640 1.20 -> 1.22, 320 0.98 -> 0.94; box11 640 1.00 -> 1.01, 320 1.10 -> 1.10; book4
    640 0.73 -> 0.72, 320 1.01 -> 0.95; book13 0.75 -> 0.75, 1.22 -> 1.22 (the bundled
    demo bottle and box unchanged to the digit, 2.15 / 1.24 cm): the cap drift
    goes (raw worst frame bottle12 640 12.7 -> 7.0 cm) but the trackers then stop on the
    skin-hued table beside the bottle instead, so not the default. Also dropped: every far
    pixel rather than only nearer ones (bottle12 640 3.30, box1 640 1.28, 320 1.09,
    bottle12 320 2.21); the mask cut to `skin_mask` pixels (bottle12 320 2.09 -> 2.79,
    box1 640 1.31); painting grey the start frame's still hand-hued pixels above the table
    until they change (bottle12 640 3.45 -> 4.06). What remains on bottle12 640 is mostly
    not drift: its 185 rest frames sit 3.5 cm off (mean error (-3.0, -1.5, -0.4) cm, robot
    frame: the fingers hang toward the cameras in that rest pose, pulling the segment
    centre and the hand-frame offset), against 0.4 cm on bottle3; a palm point (distance-
    transform maximum of the segment's image mask) was worse on every recording (2.8-4.2
    cm after each recording's own constant offset, against 0.65-2.7).
    `depth_model_table` (m, 0 = off; with `depth_model` and `table_z`): the start masks also
    lose the pixels whose dense 3D point lies less than this over the table top (skin-hued
    wood). Filtered RMSE cm / worst / frames > 5 cm, filter seeds 0-7, same code, shipped ->
    `depth_model` -> with 0.02: 640 bottle3 1.36/6.2/1.1 -> 1.36/6.2/1.1 -> 1.32/4.9/0.4,
    bottle12 3.32/7.3/16.5 -> 3.21/6.9/18.6 -> 3.20/7.2/18.6, box1 1.19 -> 1.23 -> 1.30
    (book4 0.73, box11 1.01, book13 0.75 -> 0.70, 0.95, 0.76 with it); 320 bottle3
    1.61/6.6/7.0 -> 1.61 -> 1.54/5.9/5.1, bottle12 2.05/6.2/3.6 -> 2.13/7.4/8.6 ->
    2.11/7.7/9.2, box1 1.06 -> 0.99 (book4 0.97, box11 1.12, book13 1.23 -> 0.98, 1.15,
    1.25); 0.01: bottle3 640 1.34, box1 640 1.27, bottle12 320 2.16. Not the default: box1
    640 and bottle12 320 get worse (on box1 the cut takes finger tips of the resting hand,
    6 cm over the table). On bottle3 the start mask holds no cap at all (`depth_model`
    drops nothing there, the table cut 6 of 2833 left pixels): its reach drift (frames
    224-235, the left centre 15-34 px off, on the cap and the fingers over it) comes from
    cap colours the model scores high without having seen them, which no start-mask change
    reaches; its small gain here is of the size that a few changed mask pixels give.
    Measured and dropped: the EM mean-shift weights of pixels the start frame's dense stereo
    put on the table (< 2 cm) and that still look as then (largest BGR difference <= 12),
    damped, with `depth_model_table`: x0.3 / x0.05 bottle3 640 1.41 / 1.49, 320 1.64 /
    2.35, bottle12 640 3.23, 320 2.29, box1 640 1.32 (x0.3), at 25-27 pairs/s at 640
    against 38-49 in neighbouring runs (the change test over both whole frames; loaded
    machine); with a grey-level change test x0.05 was worse still (seed 0: bottle3 640
    1.72, 320 2.79 cm). Also dropped (so that the cap's colours meet the model's
    background): `EMShiftTracker`'s start ring (whose histogram damps the model and sets
    the hand posterior) widened from 4 to 6 / 5 sigmas, seed 0, shipped -> 6 / 5: bottle3
    640 1.37 -> 1.45 / 1.41, 320 1.66 -> 1.37 / 2.17, bottle12 640 3.41 -> 2.63 / 3.04,
    320 1.99 -> 5.87 / 3.29 (worst 27 / 17 cm), box1 640 1.27 -> 1.19 / 1.20, 320 0.99 ->
    1.35 / 1.41; 6 sigmas for the model's damping only (the posterior's ring kept): bottle12
    320 3.51, 640 3.35, bottle3 320 1.48, 640 1.46, box1 640 1.25, 320 1.52.
    `tracker_kw` / `filter_kw` go to `EMShiftTracker` / `ParticleFilter3D`. The filter's
    `pixel_sigma` follows the centres' measured noise over the last `noise_window` frames
    (`estimate_pixel_noise`) unless `filter_kw` fixes it.
    Offline filter (`track_recording` -> `filter_centres`), frames > 5 cm and filtered
    above raw, decomposed per frame on the captured pairs (8 filter seeds): bottle3 640
    231-235 the hand behind the bottle (segment points 840 -> 124, raw 4-6 cm as well) and
    one right-lost frame; bottle12 640 a retreat / rest pose 4-6 cm off in the raw points
    too (172-182, 340-351) and the reach behind the bottle (273-282, 44-164 points of 570,
    raw 5-13 cm); the demo bottle's worst frames were the filter's own: rough centroid pairs
    right after a re-acquisition (6 frames, raw 17-27 cm) that the smoother spread to their
    neighbours, and depth lag in fast moves (frames 1320-1333: raw 0.3-1.6 cm, filtered 5.3)
    because the filter's pixel-noise model gave dense pairs 3-4 cm of depth noise where
    they have 0.3 cm; the same lag and a 2.4 cm wide cloud (seed spread 0.24 cm at rest)
    put the demo box / book above raw. Now the filter uses the pairs' measured 3D noise
    (`filter_centres` `measurement_noise`), takes the left view alone where a dense
    recording gives a centroid pair, and takes the depth from its motion model where the
    dense segment has shrunk (`occlusion_depth_scale`: below 0.6 of its running median,
    variance along the ray x (0.6 / q)^4; ratio / power 0.6/4, 0.7/4, 0.6/8 -> calibration
    mean 1.335 / 1.342 / 1.335 cm, 4 filter seeds, without it 1.365). Filtered RMSE / worst
    / frames > 5 cm (raw RMSE), filter seeds 0-7, each recording tracked end to end, HEAD ->
    now: 640 held-out box1 1.11/2.3/0 -> 1.11/2.3/0 (1.12), book4 0.71/1.7/0 -> 0.65/1.4/0
    (0.69), bottle3 1.24/6.2/1.6 -> 1.06/3.9/0 (1.25); calibration box11 0.97 -> 0.93
    (0.96), book13 0.59 -> 0.56 (0.58), bottle12 2.95/7.0/13.4 -> 2.82/5.6/7.6 (3.03); demo
    bottle 1.86/11.6/22.8 -> 1.49/5.0/1.2 (1.87), box 1.08/4.0 -> 0.86/2.3 (0.95), book
    1.31/4.7 -> 1.10/3.9/0 (1.16); 320 box1 1.00 -> 0.91 (0.94), book4 1.02 -> 0.85 (1.00),
    bottle3 1.51/6.1/5.6 -> 1.31/5.3/3.6 (1.56), box11 1.01 -> 0.95 (1.02), book13 1.28 ->
    1.11 (1.13), bottle12 1.76/6.1/3.4 -> 1.66/5.0/1.0 (2.00): filtered below raw on all
    15; throughput unchanged (same run, whole tracker, loaded machine: bottle3 640 42 -> 44,
    book4 40 -> 43 pairs/s). Without the occlusion term (measured noise and centroid pairs
    only): bottle3 640 1.11/4.8/0.2, 320 1.38/6.1/7.6, bottle12 640 2.88/6.8/11.4, 320
    1.78/7.1/5.9, the rest within 0.03 cm. `demograsp demo` evaluation (all tracked
    frames, seed 0): bottle 2.19/15.1 -> 1.58/9.9, box 1.06/4.1 -> 0.86/2.2, book 1.30/5.0
    -> 1.10/4.4 cm, 10/10 everywhere. Since then the same factor to the power
    `OCCLUSION_LATERAL` (0.5) scales the whole measurement covariance as well: the visible
    part of a hand behind the bottle (its wrist) is off across the ray too.
    Measured and dropped, offline over 4 filter seeds (mean filtered RMSE of the 9
    recordings at 640 + demos): the Student-t inflation of the measurement
    (`robust_measurement`, 1.053 -> 1.050 held-out, 1.365 -> 1.386 calibration at scale 4,
    bottle12 320 frames > 5 cm 5.8 -> 6.2); scores relative to their running median (with
    the measured noise 1.248 -> 1.257); with the pixel model: roughening 0 / 0.02 / 0.05
    and a Gaussian likelihood (demo book 1.26 -> 1.28 / 1.27 / 1.23 / 1.34), 3000
    particles (1.26 -> 1.22 at twice the filter's cost); with the measured noise:
    `score_power` 4 (1.235 -> 1.247), `accel_sigma` 8 (1.234). Left: the occluded reaches
    (hand behind the bottle: the visible part's centre is off in 3D while the 2D centres
    are only a few px off) and bottle12's rest pose; box1 640 at 1.11 cm is pose bias
    (raw 1.12), which no filter setting moves.

    `pair_disparity_tol` (px at 640 wide; 0 = off): a skin initialisation's two detections,
    and each pair a re-acquisition considers, must see one surface -- their centres'
    disparity within this of the left region's dense disparity (`_same_surface`); a rectified
    pair's epipolar check cannot tell two things at one height apart. On six further studio
    recordings (seeds 14-19) the trackers failed outright on four (of 12 at both sizes); with
    the size rule of `skin.hand_from_motion` (a fingertip-sized start region refused), this
    check and `regrow` (a track that never grew to a hand's size restarts on a hand-sized
    detection), filtered RMSE (frames > 5 cm), filter seed 0: 640 box17 6.12 (59) -> 1.25
    (0), bottle18 8.90 (36) -> 4.28 (17); 320 book16 4.26 (100) -> 1.60 (0), box17 5.76 (203)
    -> 3.36 (58) -> 1.60 (0) with `track_recording`'s backward re-tracking of the frames
    before a regrow, bottle18 3.73 (14) -> 1.91 (0) -> 1.79 (0); demo bottle 1.49 -> 1.41;
    the other 21 recordings unchanged. Good pairs are -9..+3 px from the dense disparity at
    640, bottle18's wrong re-initialisation 35-47 px. Left: bottle18 640's reach behind the
    bottle (a view re-seeded with a new model slides onto the skin-hued table beside it,
    both views follow). Measured and
    dropped (same recordings): re-seeding with the existing model (bottle18 640 1.33, but
    box1 320 0.90 -> 6.31, bottle18 320 3.73 -> 5.78, book13 640 0.55 -> 0.98; with a new model
    where relocation fails: box1 320 1.04, bottle18 320 7.45); growing a partial start mask
    to the skin pixels above the table in 3D (box17 320 -> 2.2: the smooth palm has no
    disparity, the wood between the fingers has the fingers'); refusing detections under
    40-70 cm^2 at their depth (box17 320 1.7 at 70, but box1 320 0.90 -> 1.4: its first
    detections are as small); sampling the start ring at a hand's size (box17 320 5.76 ->
    4.5-5.3); the fraction of a region's dense points on the table plane as a table test
    (good 0.10-0.30, wrong 0.06-0.61); the one-surface check on the tracked pair every 1 / 3
    frames, the disagreeing view dropped (bottle18 640 4.28 -> 4.22 / 2.78, but box1 320
    0.90 -> 2.31 / 3.61, bottle3 320 1.36 -> 1.26 / 2.84, bottle12 640 2.84 -> 5.79 / 2.86,
    demo bottle 1.41 -> 1.85 / 1.42); re-seeding only from a good view scoring at least
    0.70 / 0.75 / 0.78 / 0.80 (bottle18 640 4.28 -> 4.28 / 1.68 / 1.41 / 1.34, but bottle12
    640 2.84 -> 5.55 / 2.89 / 3.27 / 3.27 and bottle12 320 1.68 -> 1.68 / 1.68 / 1.96 / 2.04:
    no threshold is safe, 0.75 only by luck of these recordings).

    `palm_fit` (0-1, default 0 = off; needs `hand_point="segment"` and dense pairing): every
    `palm_fit_every` frames `handfit.PalmFitter` fits the hand model to the segment cloud,
    judging its candidate poses also by the left view's depth around the hand (a pose the
    cameras saw the background through is wrong, `handfit.DepthWindow`); where the fit is
    accepted (within 3 cm of the segment-based palm, little seen through) the two palms are
    averaged with this weight on the fit, and that shift is kept until the next fit. The two
    err differently (the fit can slide along a flat hand; the segment centre moves with the
    visible part), which their mean uses. Measured, 0.5 every frame (benchmarks/bench_stereo.py
    --palm-fit 0.5, filter seeds 0-2, both ways in one run): the 27 held-out 640 recordings
    1.26 -> 1.08 cm median (12 of 27 <= 1 cm against 7; box 1.10 -> 0.77, book 1.10 -> 0.82,
    bottle 1.70 -> 1.51), 21 better and 3 worse (bottle3 1.03 -> 1.19, book4 0.65 -> 0.80,
    book23 1.56 -> 1.64); frames > 5 cm bottle18 6.3 -> 6.0, bottle22 3.7 -> 2.7, bottle23
    0.3 -> 1.0; 320: 1.56 -> 1.57 (1 better, 1 worse). Development seeds 30-35 (17 at 640,
    replayed on their captured clouds): 1.59 -> 1.49, 12 better, none worse. The same fit
    without the depth (the cloud's residual alone chose the pose, as before): 1.17 cm, 11
    better and 14 worse. A prior drawing the fit to the segment-based palm made the mean worse
    (1.27 -> 1.42 on 5 development recordings: the errors no longer differ). Since the fit was
    batched (`handfit.SurfaceModels.icp_many`, `near`) it costs ~9 ms a fitted frame. Every
    2nd frame (held out 1.28 -> 1.12 cm, 17 better and 6 worse, one run of
    benchmarks/bench_stereo.py --palm-fit 0) it ran at 59-65 pairs/s against 64-85 without the
    fit. With the segment's connectivity step (`segment_connect`) the fit searches more often
    (box1 640: 8 -> 19 searches in 150 frames) and every 2nd frame fell to 52-58 pairs/s;
    the studio asks for every 3rd frame (`synth.studio.PALM_FIT_HINTS`): 62-64 pairs/s
    (frames in memory, one core, three runs), held out 1.03 cm median as with every 2nd frame
    (by object box 0.81 / book 0.79 / bottle 1.37 against 0.77 / 0.77 / 1.36; 5 better and 9
    worse). Off unless asked: the generic hand model is the studio's.

    `segment_connect` (m, `hand_point="segment"`): the segment keeps the largest 3D-connected
    part of its hand points, in cubes of this size (`largest_component`; 0: all of them);
    measured at `SEGMENT_CONNECT`.

    `reacquire_dense` (dense pairing): views re-acquired together (`_reacquire`) are paired
    densely too (`_dense_pair`, kept when its 3D point is in the workspace) where no tracked
    dense pair was accepted in the last second or since the track started; otherwise the
    two re-acquired centres stay a rough pair (`track_recording` gives the filter their left
    view alone). Why: on book30 640 (a fresh seed) the hand came to rest at the image's edge,
    the start's pair was refused and the trackers swapped between face and hand, so the
    restarted filter had only single rays and sat 70 cm off (14.76 cm RMSE, 13 frames
    > 5 cm): 0.82 cm, no frame > 5 cm. Dense-pairing every re-acquired frame instead broke
    bottle23 640 (1.68 -> 2.26 cm: a wrong re-acquisition, 26 cm off, whose dense depth
    entered the filter mid-track); with the one-second rule it stays 1.68.
    """

    def __init__(self, camera: StereoCamera, robot_T_left: np.ndarray | None = None,
                 features: str = "color+texture", filter: bool = True, fps: float = 25.0,
                 epipolar_tol: float = 12.0, epipolar_rel: float = 0.5,
                 depth_range: tuple[float, float] = (0.2, 3.0),
                 reinit_after: int = 10, tracker_kw: dict | None = None,
                 filter_kw: dict | None = None, seed: int | np.random.Generator | None = 0,
                 noise_window: int = 50, correspondence: str = "centroid",
                 match_search: int = 24, min_match: float = 0.3, reseed_after: int = 2,
                 reseed_min: float = 0.5, reseed_depth: float = 0.3,
                 max_speed: float = 3.0, max_jump_frames: int = 12,
                 workspace: tuple | None = None, reinit_outside: int = 3,
                 reacquire_min: float = 0.45, keep_model_frames: int = 25,
                 static_frames: int = 8, motion_gap: int = 4, dense_radius: float = 0.12,
                 dense_prior: bool = True, background: bool = False,
                 hand_point: str = "visible", table_z: float | None = None,
                 hand_offset: tuple | np.ndarray | None = None,
                 hand_offset_ref: tuple | np.ndarray | None = None,
                 hand_curl_up: float = 0.0, hand_curl_extent: float = 0.045,
                 hand_offset_linear: dict | None = None,
                 hand_offset_knn: "KnnOffset | str | Path | None" = None, rescue: bool = True,
                 rescue_ratio: float = 0.85, rescue_sigmas: float = 1.5,
                 last_gate: bool = True, depth_model: bool = False,
                 depth_model_table: float = 0.0, pair_disparity_tol: float = 12.0,
                 regrow_area: float = 0.008, regrow_every: int = 5,
                 regrow_near: float = 0.15, palm_fit: float = 0.0,
                 palm_fit_every: int = PALM_FIT_EVERY, reacquire_dense: bool = True,
                 segment_connect: float = SEGMENT_CONNECT) -> None:
        if correspondence not in ("match", "centroid", "dense"):
            raise ValueError(f"correspondence must be 'match', 'centroid' or 'dense', not "
                             f"{correspondence!r}")
        if correspondence == "dense" and not is_rectified(camera):
            correspondence = "match"     # dense block matching needs row-aligned images
        self.correspondence = correspondence
        self.rescue, self.rescue_ratio = bool(rescue), float(rescue_ratio)
        self.rescue_sigmas = float(rescue_sigmas)
        self.last_gate = bool(last_gate)
        self.depth_model = bool(depth_model)
        self.depth_model_table = float(depth_model_table)
        self.pair_disparity_tol = float(pair_disparity_tol)
        self.regrow_area, self.regrow_near = float(regrow_area), float(regrow_near)
        self.regrow_every = int(regrow_every)
        self.regrows, self._updates = 0, 0
        self._hand_sized = False
        self._frames: tuple[deque, deque] = (deque(maxlen=5), deque(maxlen=5))
        self._jumped = [False, False]
        self._score_hist = (deque(maxlen=50), deque(maxlen=50))
        self.rescues = 0
        self.dense_radius = float(dense_radius)
        self.dense_prior = bool(dense_prior)
        self.background = bool(background)
        if hand_point not in ("visible", "segment"):
            raise ValueError(f"hand_point must be 'visible' or 'segment', not {hand_point!r}")
        self.hand_point = hand_point
        if not 0.0 <= float(palm_fit) <= 1.0:
            raise ValueError(f"palm_fit must be a weight in [0, 1], not {palm_fit!r}")
        self.reacquire_dense = bool(reacquire_dense)
        if not float(segment_connect) >= 0.0:
            raise ValueError(f"segment_connect must be a voxel size >= 0 (m), not "
                             f"{segment_connect!r}")
        self.segment_connect = float(segment_connect)
        self._dense_age = np.inf
        self.palm_fit = float(palm_fit)
        if int(palm_fit_every) != palm_fit_every or palm_fit_every < 1:
            raise ValueError(f"palm_fit_every must be a whole number >= 1, not "
                             f"{palm_fit_every!r}")
        self.palm_fit_every = int(palm_fit_every)
        self._fit_age = 0                            # frames since the last fit
        self._fit_shift: np.ndarray | None = None    # its palm - the segment-based palm
        self.palm_fitter = None
        if self.palm_fit > 0:
            if hand_point != "segment" or self.correspondence != "dense":
                raise ValueError("palm_fit needs the dense segment cloud: hand_point='segment' "
                                 "with correspondence='dense' on a rectified pair")
            from demograsp.tracking.handfit import PalmFitter
            self.palm_fitter = PalmFitter()
        self._vis_last: np.ndarray | None = None
        self._seg_last: np.ndarray | None = None    # segment centre, before hand_offset
        self._off_last: np.ndarray | None = None
        self.hand_offset_ref = None if hand_offset_ref is None else np.asarray(
            hand_offset_ref, float).reshape(3)
        self.hand_offset_rate = HAND_OFFSET_RATE
        self.hand_curl_up = float(hand_curl_up)
        self.hand_curl_extent = float(hand_curl_extent)
        self.hand_offset_linear = None if hand_offset_linear is None else \
            linear_offset_model(hand_offset_linear)
        self.hand_offset_clip = None if hand_offset_linear is None else \
            linear_offset_clip(hand_offset_linear)
        self.hand_offset_knn = None if hand_offset_knn is None else \
            knn_offset_model(hand_offset_knn)
        self.table_z = None if table_z is None else float(table_z)
        self.hand_offset = None if hand_offset is None else np.asarray(hand_offset,
                                                                       float).reshape(3)
        self._bg: np.ndarray | None = None
        self._bg_known: np.ndarray | None = None
        self._dense_last: np.ndarray | None = None
        self.match_search = int(match_search)
        self.min_match = float(min_match)
        self.reseed_after = int(reseed_after)
        self.reseed_min = float(reseed_min)
        self.reseed_depth = float(reseed_depth)
        self._one_lost = [0, 0]
        self.reseeds = 0
        self.max_speed = float(max_speed)
        self.max_jump_frames = int(max_jump_frames)
        self.workspace = None if workspace is None else np.asarray(workspace, float).reshape(3, 2)
        self.reinit_outside = int(reinit_outside)
        self.reacquire_min = float(reacquire_min)
        self.keep_model_frames = int(keep_model_frames)
        self._restarts = 0
        self.static_frames = int(static_frames)
        self.motion_gap = int(motion_gap)
        self._grays: tuple[deque, deque] = (deque(maxlen=self.motion_gap + 1),
                                            deque(maxlen=self.motion_gap + 1))
        self._static = 0
        self.static_restarts = 0
        self.reacquisitions = 0
        self._outside = 0
        self._last_p: np.ndarray | None = None
        self._since_p = 0
        self._jumps = 0
        self.camera = camera
        self._F = fundamental_matrix(camera)
        self.robot_T_left = np.eye(4) if robot_T_left is None else np.asarray(robot_T_left,
                                                                               float)
        self.features = features
        self.use_filter = bool(filter)
        self.fps = float(fps)
        self.epipolar_tol = float(epipolar_tol)
        self.epipolar_rel = float(epipolar_rel)
        self.depth_range = (float(depth_range[0]), float(depth_range[1]))
        self.reinit_after = int(reinit_after)
        self.tracker_kw = dict(tracker_kw or {})
        fk = {"dt": 1.0 / self.fps, "seed": seed}
        fk.update(filter_kw or {})
        self.filter_kw = fk
        self.adapt_noise = "pixel_sigma" not in (filter_kw or {})
        self._recent = (deque(maxlen=int(noise_window)), deque(maxlen=int(noise_window)))
        self.left_tracker: EMShiftTracker | None = None
        self.right_tracker: EMShiftTracker | None = None
        self.pf: ParticleFilter3D | None = None
        self.started = False
        self._both_lost = 0
        self.last_rejection = ""

    # ------------------------------------------------------------------ initialisation
    def start(self, left: np.ndarray | list[np.ndarray], right: np.ndarray | list[np.ndarray],
              init_left: tuple[np.ndarray, np.ndarray] | None = None,
              init_right: tuple[np.ndarray, np.ndarray] | None = None) -> StereoState:
        """Skin initialisation in both views (a frame each, or a few recent frames each so
        that the moving hand is preferred over the face). Starts only when the detections are
        epipolar-consistent; otherwise returns a not-started state (`last_rejection` says
        why) and the caller tries again on a later frame. `init_left` / `init_right`
        ((centre, cov) ellipses, e.g. a user's selection) replace skin detection in that
        view; the epipolar and surface checks still apply."""
        lefts = [left] if isinstance(left, np.ndarray) else list(left)
        rights = [right] if isinstance(right, np.ndarray) else list(right)
        det_l = _Given(*init_left) if init_left is not None else find_hand(lefts)
        det_r = _Given(*init_right) if init_right is not None else find_hand(rights)
        if (self.workspace is not None and self.left_tracker is not None
                and self._restarts < self.keep_model_frames
                and init_left is None and init_right is None):
            # lost after a good start: look for the hand with the models of the initial hand
            # (the detections only add candidates) -- a new model from a detection made
            # during a fast reach may be the arm or the table, and sticks there
            self._restarts += 1
            found = self._reacquire(lefts[-1], rights[-1],
                                    tuple(() if d is None else (d.center,) for d in
                                          (det_l, det_r)))
            if found is None:
                self.last_rejection = "hand not re-acquired with the initial models"
                return self._not_started()
            self._one_lost = [0, 0]
            self._jumped = [False, False]
            self.started = True
            self._both_lost = 0
            self._restarts = 0
            self._dense_age = np.inf
            return self._combine(found[0], found[1], lefts[-1], rights[-1], reinit=True)
        if det_l is None or det_r is None:
            self.last_rejection = "no skin blob in " + " and ".join(
                v for v, d in (("left", det_l), ("right", det_r)) if d is None)
            return self._not_started()
        why = self._pair_rejection(det_l, det_r, lefts[-1], rights[-1])
        if why:
            self.last_rejection = why
            return self._not_started()
        return self._start_from(det_l, det_r, lefts, rights)

    def _pair_rejection(self, det_l, det_r, left: np.ndarray, right: np.ndarray) -> str:
        """Why two start detections cannot be one hand ("" when they can): the epipolar,
        depth and workspace checks (`_consistent`), then the one-surface check."""
        ok, why, _epi = self._consistent(det_l.center, det_r.center,
                                         self._tolerance(det_l.cov, det_r.cov))
        if not ok:
            return why
        if not self._same_surface(_LazyGray(left, right), det_l.center, det_l.cov,
                                  det_r.center):
            return "the two detections are not one surface (disparity)"
        return ""

    def _start_from(self, det_l, det_r, lefts: list[np.ndarray], rights: list[np.ndarray]
                    ) -> StereoState:
        """New trackers (new models) on two checked detections."""
        self._hand_sized = False
        self.left_tracker = EMShiftTracker(self.features, **self.tracker_kw)
        self.right_tracker = EMShiftTracker(self.features, **self.tracker_kw)
        mask_l, mask_r = det_l.mask, det_r.mask
        if self.depth_model and mask_l is not None and mask_r is not None \
                and is_rectified(self.camera):
            floor = None if self.table_z is None or self.depth_model_table <= 0 else (
                self.robot_T_left[2, :3], self.robot_T_left[2, 3] - self.table_z)
            mask_l, mask_r = _near_hand_3d(mask_l, mask_r, lefts[-1], rights[-1], self.camera,
                                           floor=floor, above=self.depth_model_table)
        st_l = self.left_tracker.start(lefts[-1], center=det_l.center, cov=det_l.cov,
                                       mask=mask_l)
        st_r = self.right_tracker.start(rights[-1], center=det_r.center, cov=det_r.cov,
                                        mask=mask_r)
        self.pf = ParticleFilter3D(self.camera, **self.filter_kw) if self.use_filter else None
        if self.correspondence == "dense" and self.background:
            self._set_background(lefts[-1], st_l)
        for q in self._recent:
            q.clear()
        self._one_lost = [0, 0]
        self._jumped = [False, False]
        self._last_p, self._since_p, self._jumps = None, 0, 0
        self._outside = 0
        self.started = True
        self.reacquisitions = 0
        self._restarts = 0
        self._dense_age = np.inf
        self._both_lost = 0
        self.last_rejection = ""
        return self._combine(st_l, st_r, lefts[-1], rights[-1], reinit=True)

    def regrow(self, left: np.ndarray | list[np.ndarray], right: np.ndarray | list[np.ndarray],
               state: StereoState) -> StereoState | None:
        """Restart on a fresh skin detection while the track has never been a hand's size
        (both views tracked; since the trackers started, the left ellipse's 2-sigma area at
        the tracked depth has stayed under `regrow_area` m^2 -- a whole hand's is 110-150
        cm^2) and a fresh detection is a hand's size (at least twice the region and 1.75 x
        `regrow_area`), near the tracked point (`regrow_near` m) and passes the start checks. `update` calls it
        every `regrow_every` frames with the last 5. Returns the new state, or None (nothing
        changed). `left` / `right`: recent frames, as for `start`. Why: a tracker started on
        part of the hand (the fingers, which move at rest over a wooden table) learns the rest
        of the hand as background and stays on the part for the whole recording (studio
        box17 320, 5.8 cm RMSE); once the hand moves, the detection holds all of it. Only
        while never hand-sized: later the region shrinks when the hand goes behind an object,
        and a detection then may be the object (with any track that shrank below 50-60 cm^2:
        bottle12 640 2.84 -> 3.3-3.6, bottle15 320 1.56 -> 3.55 cm)."""
        if not self.started or state.lost_left or state.lost_right or state.left is None:
            return None
        p = np.asarray(state.p_left, float)
        if not (np.all(np.isfinite(p)) and p[2] > 0):
            return None
        K = self.camera.K1
        scale = p[2] * p[2] / (float(K[0, 0]) * float(K[1, 1]))
        area = 4.0 * np.pi * float(np.sqrt(max(np.linalg.det(state.left.cov), 0.0))) * scale
        if area >= self.regrow_area:
            self._hand_sized = True
        if self._hand_sized:
            return None
        lefts = [left] if isinstance(left, np.ndarray) else list(left)
        rights = [right] if isinstance(right, np.ndarray) else list(right)
        det_l, det_r = find_hand(lefts), find_hand(rights)
        if det_l is None or det_r is None or self._pair_rejection(det_l, det_r, lefts[-1],
                                                                   rights[-1]):
            return None
        with np.errstate(divide="ignore", invalid="ignore"):
            q = self.camera.triangulate(det_l.center[None], det_r.center[None])[0]
        if not np.all(np.isfinite(q)) or np.linalg.norm(q - p) > self.regrow_near:
            return None
        det_area = float(det_l.mask.sum()) * scale if det_l.mask is not None else 0.0
        if det_area < max(2.0 * area, 1.75 * self.regrow_area):
            return None
        self.regrows += 1
        return self._start_from(det_l, det_r, lefts, rights)

    def _set_background(self, left: np.ndarray, st: TrackState) -> None:
        """Keep the left start frame as the scene's background for `background_gain`; the
        hand's own pixels there (its ellipse to 3 sigma, doubled) are not background."""
        import cv2

        g = cv2.cvtColor(np.ascontiguousarray(left), cv2.COLOR_BGR2GRAY)
        H, W = g.shape
        known = np.ones((H, W), bool)
        c = np.asarray(st.center, float)
        sd = 6.0 * np.sqrt(np.maximum(np.diag(st.cov), 1.0))
        x0, y0 = int(max(c[0] - sd[0], 0)), int(max(c[1] - sd[1], 0))
        x1, y1 = int(min(c[0] + sd[0] + 1, W)), int(min(c[1] + sd[1] + 1, H))
        known[y0:y1, x0:x1] = False
        self._bg, self._bg_known = g, known

    def _same_surface(self, gray: "_LazyGray", c_l: np.ndarray, cov_l: np.ndarray,
                      c_r: np.ndarray) -> bool:
        """Do a left region and a right centre see one surface? Their disparity (left x -
        right x) must lie within `pair_disparity_tol` px (at 640 wide) of the left region's
        dense disparity (`region_disparity`, searched within 4 tolerances of their disparity);
        True when it cannot be told (not rectified, the check off, too few matched pixels).
        Why: epipolar lines of a rectified pair are rows, so
        two regions on different things at one height pass the epipolar check; on the studio
        bottle18 640 a skin re-initialisation paired the fingers in front of the bottle (left)
        with the hand beside it (right): 35 px of disparity too many, 30 cm off in 3D."""
        if self.pair_disparity_tol <= 0 or not is_rectified(self.camera):
            return True
        tol = self.pair_disparity_tol * gray[0].shape[1] / 640.0
        pair = float(c_l[0]) - float(c_r[0])
        fb = float(self.camera.K1[0, 0]) * float(np.linalg.norm(self.camera.T))
        # searched: 4 tolerances either side of the pair's own disparity, in the depth range
        lo = max(pair - 4 * tol, fb / self.depth_range[1])
        hi = min(pair + 4 * tol, fb / self.depth_range[0])
        if hi <= lo:
            return True
        d = region_disparity(gray[0], gray[1], c_l, cov_l, (lo, hi))
        return not np.isfinite(d) or abs(pair - d) <= tol

    def _tolerance(self, cov_l: np.ndarray, cov_r: np.ndarray) -> float:
        """Epipolar tolerance (px) for two ellipses: fixed, or relative to their size."""
        sd = 0.5 * (np.sqrt(np.trace(cov_l) / 2.0) + np.sqrt(np.trace(cov_r) / 2.0))
        return max(self.epipolar_tol, self.epipolar_rel * float(sd))

    def _consistent(self, c_l: np.ndarray, c_r: np.ndarray, tol: float
                    ) -> tuple[bool, str, float]:
        epi = float(epipolar_distance(self.camera, c_l, c_r, self._F)[0])
        if epi > tol:
            return False, f"epipolar distance {epi:.1f} px > {tol:.1f} px", epi
        with np.errstate(divide="ignore", invalid="ignore"):
            p = self.camera.triangulate(np.reshape(c_l, (1, 2)), np.reshape(c_r, (1, 2)))[0]
        if not (self.depth_range[0] <= p[2] <= self.depth_range[1]):
            return False, f"triangulated depth {p[2]:.2f} m outside {self.depth_range}", epi
        if not self.in_workspace(p):
            return False, "triangulated point outside the workspace", epi
        return True, "", epi

    def in_workspace(self, p_left: np.ndarray) -> bool:
        """Is a left-camera point inside `workspace` (robot-frame box; True when unset)? The
        demonstrating hand stays over the table below the face: a track that leaves the box
        has jumped onto the face or the person's body."""
        if self.workspace is None:
            return True
        q = apply_transform(self.robot_T_left, np.asarray(p_left, float).reshape(3))
        return bool(np.all(np.isfinite(q)) and np.all(q >= self.workspace[:, 0])
                    and np.all(q <= self.workspace[:, 1]))

    def _not_started(self) -> StereoState:
        nan3 = np.full(3, np.nan)
        return StereoState(nan3, nan3.copy(), nan3.copy(), 0.0, None, None, True, True, False)

    def _plausible(self, p_left: np.ndarray) -> bool:
        """Is a new triangulated point reachable from the last accepted one at `max_speed`?
        Accepted points (and, after `max_jump_frames` refusals, the refused place) become the
        new reference."""
        if self._last_p is None or not np.isfinite(self.max_speed):
            ok = True
        else:
            reach = self.max_speed * self._since_p / self.fps + 0.05
            ok = float(np.linalg.norm(p_left - self._last_p)) <= reach
        if ok or self._jumps >= self.max_jump_frames:
            self._last_p, self._since_p, self._jumps = p_left.copy(), 0, 0
            return True
        self._jumps += 1
        return False

    def _reach_px(self, view: int, uv: np.ndarray) -> tuple[float, float]:
        """(distance in px of `uv` from the last accepted 3D point's projection in `view`,
        the reach in px that `max_speed` allows since then, as `_plausible` does in 3D)."""
        p = np.asarray(self._last_p, float)
        proj = self.camera.project(p[None], ("left", "right")[view])[0]
        if view == 1:
            p = self.camera.R @ p + np.asarray(self.camera.T, float).ravel()
        K = self.camera.K1 if view == 0 else self.camera.K2
        if not (np.all(np.isfinite(proj)) and p[2] > 0):
            return 0.0, np.inf
        reach = (self.max_speed * self._since_p / self.fps + 0.05) * float(K[0, 0]) / p[2]
        return float(np.hypot(*(np.asarray(uv, float) - proj))), float(reach)

    def _reseed(self, view: int, good: TrackState, gray: "_LazyGray",
                frame: np.ndarray) -> TrackState | None:
        """Search the good view's hand region along its epipolar line in the lost view (depths
        near the filter's estimate when there is one) and restart the lost view's tracker
        there when the match is convincing."""
        src, dst = (1, 0) if view == 0 else (0, 1)
        lo, hi = self.depth_range
        if self.pf is not None and self.pf.initialised:
            z = float(self.pf.position[2])
            lo, hi = max(lo, z - self.reseed_depth), min(hi, z + self.reseed_depth)
            if lo >= hi:
                lo, hi = self.depth_range
        box = epipolar_box(self.camera, good.center, ("left", "right")[src], (lo, hi))
        m = match_region(gray[src], gray[dst], good, box)
        if m is None or m[1] < self.reseed_min:
            return None
        tracker = self.left_tracker if view == 0 else self.right_tracker
        assert tracker is not None
        if self._jumped[view]:
            # the view had jumped onto a far distractor: its model is still the hand's, and a
            # new one from the match (which may overlap a skin-hued object) could stick there
            st = tracker.relocate(frame, m[0])
            if st.lost or st.score < self.reacquire_min:
                return None
            tracker.accept(st)
            self._jumped[view] = False
            return st
        try:
            st = tracker.start(frame, center=m[0], cov=good.cov)
        except ValueError:
            return None
        return st if not st.lost else None

    def _reacquire(self, left: np.ndarray, right: np.ndarray, extra: tuple = ((), ())
                   ) -> tuple[TrackState, TrackState, np.ndarray] | None:
        """Both views lost or off the workspace: look for the hand in both views at once with
        the trackers' existing hand models (the model from the initial hand, not a new skin
        detection that may pick the face or the arm). Candidates are peaks of each view's
        weight image plus the last accepted position; a pair is kept when it is epipolar-
        consistent, in the depth range and in the workspace; the best has the highest summed
        score, less a penalty for its distance from the last accepted point. The trackers
        restart there."""
        lt, rt = self.left_tracker, self.right_tracker
        if lt is None or rt is None or lt.model_ is None or rt.model_ is None:
            return None
        seeds = [[], []]
        for v, (tr, fr) in enumerate(((lt, left), (rt, right))):
            cs = list(tr.candidates(fr)) + [np.asarray(c, float) for c in extra[v]]
            if self._last_p is not None:
                uv = self.camera.project(self._last_p[None], ("left", "right")[v])[0]
                if np.all(np.isfinite(uv)):
                    cs.append(np.asarray(uv, float))
            for c in cs:
                st = tr.relocate(fr, c)
                if st.score >= self.reacquire_min:
                    seeds[v].append(st)
        best, best_score = None, -np.inf
        gray = _LazyGray(left, right)
        for a in seeds[0]:
            for b in seeds[1]:
                ok, _why, _epi = self._consistent(a.center, b.center,
                                                  self._tolerance(a.cov, b.cov))
                if not ok or not self._same_surface(gray, a.center, a.cov, b.center):
                    continue
                p = self.camera.triangulate(a.center[None], b.center[None])[0]
                sc = a.score + b.score
                if self._last_p is not None:
                    sc -= float(np.linalg.norm(p - self._last_p))
                if sc > best_score:
                    best, best_score = (a, b, p), sc
        if best is None:
            return None
        lt.accept(best[0])
        rt.accept(best[1])
        self._last_p, self._since_p, self._jumps = best[2].copy(), 0, 0
        self._outside = 0
        return best

    # ------------------------------------------------------------------ tracking
    def update(self, left: np.ndarray, right: np.ndarray) -> StereoState:
        """Track one stereo pair (after a successful `start`)."""
        if not self.started or self.left_tracker is None or self.right_tracker is None:
            raise RuntimeError("call start() (and check .started) before update()")
        st_l = self.left_tracker.update(left)
        st_r = self.right_tracker.update(right)
        if self.rescue:
            st_l = self._rescue(0, self.left_tracker, left, st_l)
            st_r = self._rescue(1, self.right_tracker, right, st_r)
        out = self._combine(st_l, st_r, left, right, reinit=False)
        if self.workspace is not None and self.static_frames > 0 and self.started:
            self._check_static(left, right, out)
        if self.regrow_area > 0 and self.regrow_every > 0:
            self._frames[0].append(left)
            self._frames[1].append(right)
            self._updates += 1
            if self._updates % self.regrow_every == 0:
                new = self.regrow(list(self._frames[0]), list(self._frames[1]), out)
                if new is not None:
                    return new
        return out

    def _rescue(self, view: int, tracker: EMShiftTracker, frame: np.ndarray,
                st: TrackState) -> TrackState:
        """When a view's score falls below `rescue_ratio` times its recent median, EM is
        restarted (`relocate`, the start ellipse and the existing model) from the result and
        from 4 points `rescue_sigmas` start-sigmas around it; the best-scoring one replaces
        the result when it scores higher."""
        hist = self._score_hist[view]
        if st.lost:
            return st
        if len(hist) >= 10 and st.score < self.rescue_ratio * float(np.median(hist)) \
                and tracker.ref_cov_ is not None:
            sx, sy = self.rescue_sigmas * np.sqrt(np.diag(tracker.ref_cov_))
            c = np.asarray(st.center, float)
            best = st
            for d in ((0, 0), (sx, 0), (-sx, 0), (0, sy), (0, -sy)):
                cand = tracker.relocate(frame, c + np.asarray(d, float))
                if cand.score > best.score:
                    best = cand
            if best is not st:
                tracker.accept(best)
                self.rescues += 1
                st = best
        hist.append(st.score)
        return st

    def _check_static(self, left: np.ndarray, right: np.ndarray, st: StereoState) -> None:
        """Loss detector for a track stuck on a static thing (the table, a bottle cap) while the
        hand moves elsewhere: in both views the densest frame change over the last
        `motion_gap` frames is far (> 3 motion sigmas) from the tracked centre and the
        tracked region itself hardly changes (< a quarter of that density). After
        `static_frames` such frames in a row the trackers and their models are dropped and
        the next frames start afresh (skin/motion initialisation)."""
        import cv2

        stuck = [False, False]
        for v, (fr, ts) in enumerate(((left, st.left), (right, st.right))):
            g = cv2.cvtColor(np.ascontiguousarray(fr), cv2.COLOR_BGR2GRAY)
            q = self._grays[v]
            q.append(g)
            if len(q) < q.maxlen or ts is None:
                continue
            H, W = g.shape
            sig = static_sigma(g.shape)
            moving = (cv2.absdiff(g, q[0]) > 12).astype(np.float32)
            dens = cv2.GaussianBlur(moving, (0, 0), sig)
            iy, ix = np.unravel_index(int(np.argmax(dens)), dens.shape)
            peak = float(dens[iy, ix])
            cx = int(np.clip(round(ts.center[0]), 0, W - 1))
            cy = int(np.clip(round(ts.center[1]), 0, H - 1))
            far = np.hypot(ix - ts.center[0], iy - ts.center[1]) > 3 * sig
            stuck[v] = peak > 0.15 and far and float(dens[cy, cx]) < 0.25 * peak
        self._static = self._static + 1 if all(stuck) else 0
        if self._static >= self.static_frames:
            self.started = False
            self.left_tracker = self.right_tracker = None
            self._static = 0
            self.static_restarts += 1

    def _segment_point(self, gray: "_LazyGray", left: np.ndarray, st_l: TrackState,
                       guess: float, search: int | None, prior: np.ndarray | None,
                       gain: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`hand_point="segment"`: (dense points, `segment_hand_point`, its points' 3x3
        covariance), in place of the visible-hand centre of the tracker's region; the visible
        centre is kept as the next frame's start (`prior` None: start afresh)."""
        assert self.left_tracker is not None
        vis_prior = self._vis_last if prior is not None else None
        # the hand-model fit runs this frame (every `palm_fit_every` frames, and at a start):
        # only then is the depth window around the hand needed
        fit_due = self.palm_fitter is not None and (
            prior is None or self._fit_age + 1 >= self.palm_fit_every)
        pts, p, cov, self._vis_last, *window = segment_hand_point(
            gray[0], gray[1], left, st_l, self.left_tracker, self.camera, guess, vis_prior,
            search=search, visible_radius=self.dense_radius, gain=gain, return_cov=True,
            floor=None if self.table_z is None else (self.robot_T_left[2, :3],
                                                     self.robot_T_left[2, 3] - self.table_z),
            return_window=fit_due, connect=self.segment_connect)
        self._seg_last = p                   # the next frame's depth guess: without the offset
        if self.hand_offset is not None and np.all(np.isfinite(p)):
            off = self._palm_offset(p, cov, prior is not None, pts)
            if off is not None:
                p = p + off
            self._off_last = off
        if self.palm_fitter is not None and np.all(np.isfinite(p)):
            # the hand model fitted to the segment cloud (every `palm_fit_every` frames): its
            # palm and this one averaged; between fits the last fit's shift is kept (what the
            # segment-based palm misses changes slowly, with the pose)
            self._fit_age += 1
            if fit_due:
                fit = self.palm_fitter.update(pts, self._seg_last, p,
                                              tracking=prior is not None, window=window[0])
                self._fit_age = 0
                self._fit_shift = fit.palm - p if fit is not None and fit.accepted else None
            if self._fit_shift is not None:
                p = p + self.palm_fit * self._fit_shift
        v = self._vis_last
        if np.all(np.isfinite(v)) and v[2] > 0:
            # the visible centre off the tracked ellipse (2.5 sigma): not believed (the segment
            # centre itself may lie outside it: the palm behind the knuckles)
            h = self.camera.K1 @ v
            dv = h[:2] / h[2] - st_l.center
            if float(dv @ np.linalg.inv(st_l.cov) @ dv) > 2.5 ** 2:
                p = np.full(3, np.nan)
        return pts, p, cov

    def _turned_from(self, off: np.ndarray, ref: np.ndarray | None) -> bool:
        """Whether `off` points more than `HAND_OFFSET_MAX_DEG` away from `ref` (never without
        a `ref`)."""
        return ref is not None and float(off @ ref) < np.cos(np.radians(
            HAND_OFFSET_MAX_DEG)) * float(np.linalg.norm(off) * np.linalg.norm(ref))

    def hand_built_offset(self, p: np.ndarray, cov: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """This frame's segment centre -> palm centre offset before the linear correction
        (left frame, m) and the cloud's principal frame: (R, offset, curl term). The offset is
        `hand_offset` in the principal frame (`principal_frame`), or `hand_offset_ref` (curl
        term 0) where that turns more than `HAND_OFFSET_MAX_DEG` from it; NaN where the
        cloud's axes are undefined. `benchmarks/calibrate_hand_offset.py` fits the linear
        correction to what this leaves."""
        assert self.hand_offset is not None
        R = principal_frame(cov, p / np.linalg.norm(p), min_ratio=HAND_AXES_RATIO)
        off = R @ self.hand_offset               # NaN where the cloud's axes are undefined
        extra = np.zeros(3)
        if not np.all(np.isfinite(off)):
            return R, off, extra
        if self.hand_curl_up:
            # a curled hand's palm centre lies below its cloud's centre (robot up, left frame)
            extra = (self.hand_curl_up * curl_shortening(cov, self.hand_curl_extent)
                     * self.robot_T_left[2, :3])
        if self._turned_from(off, self.hand_offset_ref):
            off, extra = self.hand_offset_ref, np.zeros(3)   # the cloud's axes are not the hand's
        return R, off, extra

    def _palm_offset(self, p: np.ndarray, cov: np.ndarray, tracking: bool,
                     points: np.ndarray | None = None) -> np.ndarray | None:
        """The segment centre -> palm centre offset of this frame (left frame, m; None before
        any is known): `hand_built_offset`, the last one where the axes are undefined, plus the
        learned correction from the cloud's `points` (only where the axes are defined):
        `hand_offset_knn`'s where the cloud is within its gate, else `hand_offset_linear`'s;
        turned at most `hand_offset_rate` m/s from the last frame's while `tracking` (not
        after a restart)."""
        R, off, extra = self.hand_built_offset(p, cov)
        corr = np.zeros(3)
        cloud = p[None] if points is None or len(points) == 0 else points
        by_knn = False
        if self.hand_offset_knn is not None and np.all(np.isfinite(off)):
            x = cloud_descriptors(cloud, p, cov, self.robot_T_left,
                                  self.hand_offset_knn.features_, axes=R,
                                  curl_extent=self.hand_curl_extent)
            knn = self.hand_offset_knn.predict(x)    # NaN: unlike the calibration clouds
            by_knn = bool(np.all(np.isfinite(knn)))
            if by_knn:
                corr = self.robot_T_left[:3, :3].T @ knn
        if self.hand_offset_linear is not None and np.all(np.isfinite(off)) and not by_knn:
            feats, W, b = self.hand_offset_linear
            x = cloud_descriptors(cloud, p, cov, self.robot_T_left, feats, axes=R,
                                  curl_extent=self.hand_curl_extent)
            if np.all(np.isfinite(x)):
                if self.hand_offset_clip is not None:
                    x = np.clip(x, self.hand_offset_clip[:, 0], self.hand_offset_clip[:, 1])
                # robot-frame correction of the hand-built offset, into the left frame
                corr = self.robot_T_left[:3, :3].T @ (x @ W + b)
        if not np.all(np.isfinite(off)):
            off, extra = self._off_last, np.zeros(3)
            # the last offset (its curl part included) as it was, with a curl term
            if off is not None and not self.hand_curl_up and self._turned_from(
                    off, self.hand_offset_ref):
                off = self.hand_offset_ref
        if off is not None:
            off = off + extra + corr
        if off is not None and tracking and self._off_last is not None:
            # the hand turns smoothly; the cloud's axes can swap from one frame to the next
            step = off - self._off_last
            n, top = float(np.linalg.norm(step)), self.hand_offset_rate / self.fps
            off = self._off_last + (step * (top / n) if n > top else step)
        return off

    def _dense_pair(self, gray: "_LazyGray", left: np.ndarray, st_l: TrackState,
                    st_r: TrackState, reinit: bool) -> tuple:
        """Dense pairing of two tracked views: (dense points, left point, right point, score,
        points' 3x3 covariance); the two points are None when the dense 3D centre fails (the
        pair stays the tracked centres). Sets the next frame's depth prior."""
        prior = self._dense_last if (self.dense_prior and not reinit) else None
        guess = float(st_l.center[0] - st_r.center[0])
        search = None
        if prior is not None:         # the last frame's depth: robust to one drifted view
            guess = float(self.camera.K1[0, 0] * np.linalg.norm(self.camera.T) / prior[2])
            search = 8                # and a narrower one (about +-15 cm at 1 m, 640 px)
        gain = None
        if self.background and self._bg is not None and self._bg_known is not None \
                and self._bg.shape == gray[0].shape:
            gain = background_gain(gray[0], self._bg, self._bg_known, st_l.region)
        if self.hand_point == "segment":   # the whole hand segment's 3D centre
            pts, p3, dcov = self._segment_point(gray, left, st_l, guess, search, prior, gain)
        else:
            pts, wts = dense_hand_points(gray[0], gray[1], st_l, self.camera, guess,
                                         search=search, gain=gain)
            p3, dcov = hand_centroid_3d(pts, wts, prior, radius=self.dense_radius,
                                        return_cov=True)
        if np.all(np.isfinite(p3)) and p3[2] > 0:
            # a rectified pair (dense needs one): plain pinhole projections, no distortion
            hl = self.camera.K1 @ p3
            hr = self.camera.K2 @ (p3 + np.asarray(self.camera.T, float).ravel())
            uv3, uv3_r = hl[:2] / hl[2], hr[:2] / hr[2]
            dv = uv3 - st_l.center
            inv = np.linalg.inv(st_l.cov)
            if float(dv @ inv @ dv) > 2.5 ** 2 and self.hand_point != "segment":
                p3 = np.full(3, np.nan)          # off the tracked hand: not believed
        if np.all(np.isfinite(p3)) and p3[2] > 0:
            mscore = float(min(1.0, len(pts) / max(float(np.prod(np.shape(st_l.weights))),
                                                    1.0)))
            self._dense_last = p3 if self.hand_point != "segment" else self._seg_last
            return pts, uv3, uv3_r, mscore, dcov
        self._dense_last = None
        return pts, None, None, float("nan"), dcov

    def _combine(self, st_l: TrackState, st_r: TrackState, left: np.ndarray,
                 right: np.ndarray, reinit: bool) -> StereoState:
        gray = _LazyGray(left, right)          # converted only if a match needs it
        lost_l, lost_r = bool(st_l.lost), bool(st_r.lost)
        pts: np.ndarray | tuple = ()
        epi = float("nan")
        if not lost_l and not lost_r:
            epi = float(epipolar_distance(self.camera, st_l.center, st_r.center, self._F)[0])
            bad = epi > self._tolerance(st_l.cov, st_r.cov)
            if not bad:
                with np.errstate(divide="ignore", invalid="ignore"):
                    z = self.camera.triangulate(st_l.center[None], st_r.center[None])[0, 2]
                bad = not (self.depth_range[0] <= z <= self.depth_range[1])
            if bad:
                # one tracker has jumped: drop the view that disagrees with the filter's
                # prediction (or the one with the lower score when there is no filter)
                if self.pf is not None and self.pf.initialised:
                    pl, pr = self.pf.project(self.pf.position[None])
                    d_l = np.linalg.norm(self.camera.undistort(st_l.center, "left") - pl[0])
                    d_r = np.linalg.norm(self.camera.undistort(st_r.center, "right") - pr[0])
                    drop_left = d_l > d_r
                else:
                    drop_left = st_l.score < st_r.score
                    if self.last_gate and self._last_p is not None:
                        # no filter (offline tracking): a view out of reach of the last
                        # accepted 3D point (a far blob re-acquired) goes, else the lower score
                        far = [off > reach for off, reach in (self._reach_px(0, st_l.center),
                                                              self._reach_px(1, st_r.center))]
                        if far[0] != far[1]:
                            drop_left = far[0]
                            self._jumped[0 if drop_left else 1] = True
                lost_l, lost_r = (True, lost_r) if drop_left else (lost_l, True)
        if self.last_gate and lost_l != lost_r and self._last_p is not None:
            # one view alone: it must lie within reach (max_speed) of the last accepted point,
            # or a far skin blob it re-acquired would steer the filter through its single ray
            v = 1 if lost_l else 0
            off, reach = self._reach_px(v, (st_l, st_r)[v].center)
            if off > reach:
                lost_l = lost_r = True
        # a view lost while the other tracks well is re-seeded through the epipolar geometry
        self._one_lost = [self._one_lost[0] + 1 if (lost_l and not lost_r) else 0,
                          self._one_lost[1] + 1 if (lost_r and not lost_l) else 0]
        for v in (0, 1):
            if self._one_lost[v] >= self.reseed_after:
                good = st_r if v == 0 else st_l
                new = self._reseed(v, good, gray, (left, right)[v])
                if new is not None:
                    if v == 0:
                        st_l, lost_l = new, False
                    else:
                        st_r, lost_r = new, False
                    self._one_lost[v] = 0
                    self.reseeds += 1
        self._jumped = [self._jumped[0] and lost_l, self._jumped[1] and lost_r]
        uv_l, uv_r = st_l.center, st_r.center
        matched, mscore, matched_l, dcov = None, float("nan"), None, None
        if self.correspondence == "match" and not lost_l and not lost_r:
            m = match_right(gray[0], gray[1], st_l, st_r.center, search=self.match_search)
            if m is not None:
                matched, mscore = m
                if mscore >= self.min_match:
                    uv_r = matched
        elif self.correspondence == "dense" and not lost_l and not lost_r:
            pts, matched_l, matched, mscore, dcov = self._dense_pair(gray, left, st_l, st_r,
                                                                     reinit)
            if matched_l is not None:
                uv_l, uv_r = matched_l, matched
        if lost_l or lost_r:
            self._dense_last = None
        raw_left = np.full(3, np.nan)
        if not lost_l and not lost_r:
            raw_left = self.camera.triangulate(uv_l[None], uv_r[None])[0]
            if not self.in_workspace(raw_left):
                self._outside += 1
                lost_l = lost_r = True
                raw_left = np.full(3, np.nan)
            elif not self._plausible(raw_left):
                lost_l = lost_r = True
                raw_left = np.full(3, np.nan)
        reacquired = False
        if lost_l and lost_r and self.workspace is not None:
            found = self._reacquire(left, right)
            if found is not None:
                st_l, st_r, raw_left = found
                uv_l, uv_r = st_l.center, st_r.center
                matched, mscore, matched_l, dcov = None, float("nan"), None, None
                self._dense_last = None
                lost_l = lost_r = False
                self.reacquisitions += 1
                reacquired = True
                if self.correspondence == "dense" and self.reacquire_dense \
                        and self._dense_age > self.fps:
                    # no tracked dense pair in the last second (or since the track started):
                    # the filter's depth is stale or none, and the two centres are a rough
                    # pair, so pair the re-acquired views densely
                    pts, m_l, m_r, ms, dc = self._dense_pair(gray, left, st_l, st_r, True)
                    if m_l is not None:
                        p_dense = self.camera.triangulate(m_l[None], m_r[None])[0]
                        if self.in_workspace(p_dense):
                            uv_l, uv_r, raw_left = m_l, m_r, p_dense
                            matched_l, matched, mscore, dcov = m_l, m_r, ms, dc
                        else:
                            self._dense_last = None
        # frames since the last dense pair of two tracked (not re-acquired) views
        tracked_dense = not lost_l and not lost_r and matched_l is not None and not reacquired
        self._dense_age = 0 if tracked_dense else self._dense_age + 1
        self._since_p += 1
        self._both_lost = self._both_lost + 1 if (lost_l and lost_r) else 0
        conf = 0.0
        cov6 = v_left = None
        nan2 = np.full(2, np.nan)
        both = not lost_l and not lost_r
        self._recent[0].append(uv_l if both else nan2)
        self._recent[1].append(uv_r if both else nan2)
        if self.pf is not None and self.adapt_noise and len(self._recent[0]) >= 12:
            sig = [estimate_pixel_noise(np.array(q)) for q in self._recent]
            self.pf.pixel_sigma = float(np.sqrt(0.5 * (sig[0] ** 2 + sig[1] ** 2)))
        if self.pf is not None:
            if not self.pf.initialised and (lost_l and lost_r):
                p_left = np.full(3, np.nan)
            else:
                if self.pf.initialised:
                    self.pf.predict(coast=lost_l != lost_r)
                est = self.pf.update(None if lost_l else uv_l,
                                     None if lost_r else uv_r,
                                     st_l.score, st_r.score)
                reinit = reinit or est.reinit
                p_left, conf, cov6, v_left = est.p_left, est.confidence, est.cov6, est.v_left
        else:
            p_left = raw_left
            conf = 0.0 if not np.all(np.isfinite(raw_left)) else \
                float(0.5 * (st_l.score + st_r.score))
        if not (lost_l and lost_r):
            self._outside = 0
        if self._both_lost >= self.reinit_after or (self.workspace is not None and
                                                    self._outside >= self.reinit_outside):
            self.started = False          # the caller runs `start` again on the next frames
        p_robot = apply_transform(self.robot_T_left, p_left)
        p_raw = apply_transform(self.robot_T_left, raw_left)
        return StereoState(p_robot, p_raw, p_left, float(conf), st_l, st_r, lost_l, lost_r,
                           True, epi, cov6, reinit, v_left,
                           None if matched is None else np.asarray(matched), mscore,
                           None if matched_l is None else np.asarray(matched_l),
                           dcov if matched_l is not None else None,
                           len(pts) if matched_l is not None else 0)


# --------------------------------------------------------------------------- whole recordings
@dataclass
class HandTrack:
    """The hand's 3D track over a recording (robot frame, metres; NaN before the hand is found).

    `states_left` / `states_right`: the per-view `TrackState` of each frame (None before the
    trackers start, or when `keep_states=False`); their `weights` feed the posture stage."""

    frame: np.ndarray                 # (N,) int
    t: np.ndarray                     # (N,) s
    p_robot: np.ndarray               # (N, 3) filtered (smoothed) or raw triangulation
    confidence: np.ndarray            # (N,)
    lost_left: np.ndarray             # (N,) bool
    lost_right: np.ndarray            # (N,) bool
    centers_left: np.ndarray          # (N, 2) px
    centers_right: np.ndarray         # (N, 2) px
    scores_left: np.ndarray | None = None
    scores_right: np.ndarray | None = None
    p_raw_robot: np.ndarray | None = None   # (N, 3) plain triangulation
    right_measured: np.ndarray | None = None  # (N, 2) right point paired with the left centre
    #                                           (NaN: none; the filter takes the left alone)
    match_score: np.ndarray | None = None     # (N,) its NCC peak (NaN: centroid pairing)
    dense_cov: np.ndarray | None = None       # (N, 3, 3) dense hand points' spread (left frame)
    left_measured: np.ndarray | None = None   # (N, 2) left point of the pair (dense pairing:
    #                                           the projected 3D hand centre; else = lx, ly)
    depth_scale: np.ndarray | None = None     # (N,) the filter's depth-variance factor
    #                                           (`occlusion_depth_scale`; None: all 1)
    states_left: list = field(default_factory=list)
    states_right: list = field(default_factory=list)
    raw: bool = False
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # added to p_robot

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def xyz(self) -> np.ndarray:
        """(N, 3) the output positions (p_robot)."""
        return self.p_robot

    def write_csv(self, path: str | Path) -> None:
        """`frame,t,x,y,z,confidence,lost_left,lost_right,lx,ly,rx,ry` (+ score_left,
        score_right, raw_x, raw_y, raw_z, mrx, mry, match_score), atomically."""
        from demograsp.io import write_csv

        cols = {"frame": self.frame.astype(int), "t": self.t,
                "x": self.p_robot[:, 0], "y": self.p_robot[:, 1], "z": self.p_robot[:, 2],
                "confidence": self.confidence,
                "lost_left": self.lost_left.astype(int), "lost_right": self.lost_right.astype(int),
                "lx": self.centers_left[:, 0], "ly": self.centers_left[:, 1],
                "rx": self.centers_right[:, 0], "ry": self.centers_right[:, 1]}
        if self.scores_left is not None and self.scores_right is not None:
            cols["score_left"] = self.scores_left
            cols["score_right"] = self.scores_right
        if self.p_raw_robot is not None:
            cols.update(raw_x=self.p_raw_robot[:, 0], raw_y=self.p_raw_robot[:, 1],
                        raw_z=self.p_raw_robot[:, 2])
        if self.right_measured is not None:
            cols.update(mrx=self.right_measured[:, 0], mry=self.right_measured[:, 1])
        if self.left_measured is not None:
            cols.update(mlx=self.left_measured[:, 0], mly=self.left_measured[:, 1])
        if self.match_score is not None:
            cols["match_score"] = self.match_score
        write_csv(path, cols)

    @classmethod
    def read_csv(cls, path: str | Path) -> "HandTrack":
        """Read a track written by `write_csv` (extra columns optional)."""
        from demograsp.io import read_csv

        c = read_csv(path, CSV_COLUMNS)
        f = lambda k: np.asarray(c[k], float)  # noqa: E731
        raw = np.c_[f("raw_x"), f("raw_y"), f("raw_z")] if "raw_x" in c else None
        return cls(frame=np.asarray(c["frame"], int), t=f("t"),
                   p_robot=np.c_[f("x"), f("y"), f("z")], confidence=f("confidence"),
                   lost_left=f("lost_left") > 0.5, lost_right=f("lost_right") > 0.5,
                   centers_left=np.c_[f("lx"), f("ly")], centers_right=np.c_[f("rx"), f("ry")],
                   scores_left=f("score_left") if "score_left" in c else None,
                   scores_right=f("score_right") if "score_right" in c else None,
                   p_raw_robot=raw,
                   right_measured=np.c_[f("mrx"), f("mry")] if "mrx" in c else None,
                   left_measured=np.c_[f("mlx"), f("mly")] if "mlx" in c else None,
                   match_score=f("match_score") if "match_score" in c else None)

    def with_offset(self, offset: np.ndarray) -> "HandTrack":
        """A copy with `offset` (robot frame, m) added to every output point: e.g. the
        blob-centre-to-palm-centre offset measured by `estimate_offset` on studio truth."""
        import copy

        out = copy.copy(self)
        out.offset = self.offset + np.asarray(offset, float).reshape(3)
        out.p_robot = self.p_robot + np.asarray(offset, float).reshape(3)
        return out


def estimate_offset(track: HandTrack, truth_xyz: np.ndarray, valid: np.ndarray | None = None
                    ) -> np.ndarray:
    """Median (robust) constant offset truth - track over frames where both are known."""
    d = np.asarray(truth_xyz, float) - track.p_robot
    ok = np.all(np.isfinite(d), axis=1)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    if not ok.any():
        return np.zeros(3)
    return np.median(d[ok], axis=0)


# particles of the offline filter (`filter_centres`; the live tracker keeps the filter's own
# 1500). Why: the smoothed track's Monte Carlo noise. Seeds 30-35 at 640, book30, rest frames:
# the spread between filter seeds 0.11 cm with 1500, 0.036 with 10000. The 46 development
# recordings (3 filter seeds), 1500 -> 4000, median filtered RMSE: seeds 30-35 at 640 0.949 ->
# 0.938 cm (10 better, 4 worse), at 320 1.345 -> 1.342 (11 / 5), bottles 50-59 1.293 -> 1.275
# (7 / 2); frames > 5 cm 25.3 -> 23.6. Cost: 1.1 -> 2.3 ms a frame offline (bottle50 640).
OFFLINE_PARTICLES = 4000


def filter_centres(camera: StereoCamera, centers_left: np.ndarray, centers_right: np.ndarray,
                   scores_left: np.ndarray, scores_right: np.ndarray, lost_left: np.ndarray,
                   lost_right: np.ndarray, fps: float, robot_T_left: np.ndarray | None = None,
                   pixel_sigma: float | str = "auto", smooth: bool = True,
                   restarts: np.ndarray | None = None, score_power: float = 8.0,
                   measurement_noise: str = "auto", noise_scale: float = 16.0,
                   score_reference: str = "absolute", score_window: int = 50,
                   depth_scale: np.ndarray | None = None,
                   occlusion_lateral: float | None = None, smooth_across_reinit: bool = True,
                   n_particles: int = OFFLINE_PARTICLES,
                   **filter_kw) -> tuple[np.ndarray, np.ndarray, dict]:
    """Run the 3D particle filter over recorded per-view centres (offline).

    The 2D trackers do not depend on the filter, so a recording is tracked once and filtered
    afterwards: `pixel_sigma="auto"` measures each view's centre noise first
    (`estimate_pixel_noise`); `smooth` adds the RTS backward pass. Frames with both views lost
    are predicted only; frames before the first tracked one stay NaN; `restarts` (T,) bool
    marks frames where the trackers were re-initialised (the filter restarts there too).
    `score_power` (`ParticleFilter3D`): each view's tracking score (Bhattacharyya, ~0.88 on a
    well-tracked hand) is raised to this power before it scales the measurement's pixel
    variance (sigma^2 / score), so frames whose histogram match drops (0.55-0.65 while both
    trackers lag a fast reach and slide onto the bottle's skin-hued cap, consistently in both
    views, so no epipolar or depth check fires) count far less against the motion model; the
    typical likelihood is broader too (fewer starved particles). Measured over 6 filter seeds
    on the recorded centres of the studio recordings (skin init, shipped hints), filtered RMSE
    / mean worst frame cm, power 1 -> 8: bottle 640 3.18/11.1 -> 3.08/9.3, 320 3.14/13.5 ->
    2.96/10.4; box 640 1.43/3.1 -> 1.42/2.4, 320 1.80/6.1 -> 1.83/5.7; book 640 1.51/2.8 ->
    1.53/2.8, 320 1.64/3.4 -> 1.66/3.4. The worst frame varies by 2-4 cm with the filter's
    seed alone (even a 1e-16 change in the inputs): compare variants over seeds. Power 4
    against 8, filter seeds 0-3 on the same captured centres (shipped studio path): box1 640
    1.20 -> 1.17, 320 0.98 -> 0.91, bottle12 640 3.46 -> 3.44, 320 2.09 -> 2.03, but bottle3
    640 1.97 -> 2.03 (frames > 5 cm 1.0 -> 3.8), 320 frames > 5 cm 6.0 -> 8.5, book4 320
    1.01 -> 1.04, box11 320 1.10 -> 1.13 (mean over the 12: 1.453 -> 1.448): kept at 8.
    `measurement_noise="measured"`: the triangulated pairs' 3D noise covariance is
    measured from their second differences (`estimate_point_noise`) and scaled by
    `noise_scale`; the filter's optimal proposal uses it (`ParticleFilter3D`
    `measurement_cov`); "pixel": the filter's own model from `pixel_sigma` (two independent
    views); "auto" (default): the measured one where its trace is below the pixel model's
    (at the middle tracked frame), i.e. where the two views' errors are correlated as dense
    pairs' are (on every studio recording and demo), else the pixel model (independent
    centres: centroid pairing). Why (error decomposed per frame, studio 640 and the bundled
    demos): the pixel model said 3-4 cm of depth noise where the dense pairs had 0.3 cm
    (both views' points are projections of one 3D point), so the filter took depth from its
    motion model:
    its cloud was 2.4 cm wide against a Kalman filter's 0.7, its seed-to-seed spread 0.24 cm
    at rest, and it lagged fast moves in depth (demo bottle retreat, frames 1320-1333: raw
    0.3-1.6 cm, forward filter up to 8.6, smoothed 5.3); demo box / book ended above raw.
    The second differences see only the frame-to-frame part of an error that is correlated
    over frames (the segment cloud changes slowly), hence the scale: chosen on the
    calibration recordings 11/12/13 at both sizes, mean filtered RMSE (4 filter seeds) with
    scale 1 / 2 / 4 / 8 / 16 / 32 / 64: 1.418 / 1.412 / 1.383 / 1.378 / 1.365 / 1.364 /
    1.388 cm (pixel model 1.430). `score_reference="running"` divides each view's score
    by its median over the last `score_window` tracked frames (`relative_scores`): with the
    pixel model it helped (demo bottle 1.86 -> 1.66, bottle3 640 1.33 -> 1.19; box1 640
    1.10 -> 1.14), with the measured noise not (mean of 9 recordings 1.248 -> 1.257), so off.
    `depth_scale` (T,) >= 1 or None: each frame's measurement variance along the viewing ray
    is multiplied by it (`occlusion_depth_scale`; `ParticleFilter3D.update`), and the whole
    covariance by it to the power `occlusion_lateral` before (None: `OCCLUSION_LATERAL`).
    `smooth_across_reinit`: the RTS pass runs across a frame where the filter restarted
    itself (`FilterEstimate.reinit`: its cloud far from both views), not only across
    tracker restarts (`restarts`, always cut). Why: the filter restarts after it coasted on a
    hand hidden behind the bottle (the visible part drifting, one view lost); cut there, the
    frames before kept the forward filter's drift (studio bottle55 640, frames 111-117:
    5-9 cm, restart at 118); smoothed across, the later frames pull them back. Over 6 filter
    seeds: bottle55 1.56 -> 1.28 cm, frames > 5 cm 3.8 -> 1.0; the other 9 development
    bottles (seeds 50-59) and seeds 30-35 at both sizes are unchanged, bit for bit.
    `n_particles`: the filter's particles (`OFFLINE_PARTICLES`, more than the live tracker's:
    offline, time matters less than the smoothed track's Monte Carlo noise).
    Returns (p_robot (T, 3), confidence (T,), info dict with the pixel sigma used and the
    measurement covariance).
    """
    cl = np.asarray(centers_left, float)
    cr = np.asarray(centers_right, float)
    ll = np.asarray(lost_left, bool) | ~np.all(np.isfinite(cl), axis=1)
    lr = np.asarray(lost_right, bool) | ~np.all(np.isfinite(cr), axis=1)
    n = len(cl)
    T = np.eye(4) if robot_T_left is None else np.asarray(robot_T_left, float)
    if pixel_sigma == "auto":
        both = ~ll & ~lr
        sig_l = estimate_pixel_noise(cl, both)
        sig_r = estimate_pixel_noise(cr, both)
        sigma = float(np.sqrt(0.5 * (sig_l ** 2 + sig_r ** 2)))
        sigma = max(sigma, 0.5)      # sharper likelihoods starved the particles (1500)
    else:
        sigma = float(pixel_sigma)
    if measurement_noise not in ("auto", "pixel", "measured"):
        raise ValueError(f"measurement_noise must be 'auto', 'pixel' or 'measured', not "
                         f"{measurement_noise!r}")
    if score_reference not in ("absolute", "running"):
        raise ValueError(f"score_reference must be 'absolute' or 'running', not "
                         f"{score_reference!r}")
    sc_l = np.asarray(scores_left, float)
    sc_r = np.asarray(scores_right, float)
    if score_reference == "running":
        both = ~ll & ~lr
        sc_l = relative_scores(sc_l, both, score_window)
        sc_r = relative_scores(sc_r, both, score_window)
    kw = {"dt": 1.0 / float(fps), "score_power": float(score_power),
          "n_particles": int(n_particles),
          "occlusion_lateral": OCCLUSION_LATERAL if occlusion_lateral is None
          else float(occlusion_lateral)}
    both = ~ll & ~lr
    if measurement_noise != "pixel" and both.sum() >= 10:
        pts = np.full((n, 3), np.nan)
        with np.errstate(divide="ignore", invalid="ignore"):
            pts[both] = camera.triangulate(cl[both], cr[both])
        C = estimate_point_noise(pts, both) * float(noise_scale)
        use = measurement_noise == "measured"
        if not use:
            # "auto": the measured noise only where it is below what the pixel model says
            # (pairs whose views err together: dense pairing); independent centres keep it
            j = int(np.flatnonzero(both)[np.sum(both) // 2])
            probe = ParticleFilter3D(camera, n_particles=1)
            _z, R_pix = probe._triangulate_cov(camera.undistort(cl[j][None], "left")[0],
                                               camera.undistort(cr[j][None], "right")[0],
                                               sigma ** 2, sigma ** 2)
            use = bool(np.isfinite(np.trace(R_pix)) and np.trace(C) < np.trace(R_pix))
        if use:
            kw["measurement_cov"] = C
    kw.update(filter_kw)
    kw["pixel_sigma"] = sigma
    pf = ParticleFilter3D(camera, **kw)
    means = np.full((n, 6), np.nan)
    covs = np.full((n, 6, 6), np.nan)
    conf = np.zeros(n)
    breaks = np.zeros(n, bool)
    rs = np.zeros(n, bool) if restarts is None else np.asarray(restarts, bool)
    for i in range(n):
        if rs[i] and pf.initialised:
            pf = ParticleFilter3D(camera, **kw)
        if not pf.initialised and ll[i] and lr[i]:
            continue
        if pf.initialised:
            pf.predict(coast=bool(ll[i]) != bool(lr[i]))
        est = pf.update(None if ll[i] else cl[i], None if lr[i] else cr[i],
                        float(sc_l[i]), float(sc_r[i]),
                        1.0 if depth_scale is None else float(depth_scale[i]))
        means[i] = np.r_[est.p_left, est.v_left]
        covs[i] = est.cov6
        conf[i] = est.confidence
        breaks[i] = est.reinit
    if smooth:
        ok = np.all(np.isfinite(means), axis=1)
        idx = np.flatnonzero(ok)
        # the smoother runs across the filter's own restarts (not across the trackers')
        cut = rs if smooth_across_reinit else (rs | breaks)
        cuts = np.flatnonzero((np.diff(idx) > 1) | cut[idx[1:]]) + 1 if idx.size else []
        for seg in (np.split(idx, cuts) if idx.size else []):
            if len(seg) >= 2:
                means[seg], covs[seg] = rts_smooth(means[seg], covs[seg], 1.0 / float(fps),
                                                   pf.accel_sigma,
                                                   velocity_tau=pf.velocity_tau)
    p_robot = apply_transform(T, means[:, :3])
    return p_robot, conf, {"pixel_sigma": sigma, "restarts": int(breaks.sum()),
                           "measurement_cov": kw.get("measurement_cov")}


def relative_scores(scores: np.ndarray, valid: np.ndarray, window: int = 50) -> np.ndarray:
    """Each frame's tracking score over the median of the last `window` valid frames' scores
    (capped at 1; the whole run's median while fewer than 5 are known).

    Why: a view's histogram match has its own level (one camera sees the hand's side, the
    other its back: 0.71 against 0.87 on the bundled bottle demo, frame after frame); the
    filter's score weighting is meant for a match that drops (the trackers sliding onto the
    bottle's cap), and an absolute score raised to the 8th power had the lower view
    count a fifth as much all along, so the depth came from the motion model and lagged."""
    sc = np.asarray(scores, float)
    ok = np.asarray(valid, bool) & np.isfinite(sc)
    if not ok.any():
        return sc.copy()
    ref = _trailing_median(sc, ok, window)
    ref = np.where(np.isfinite(ref), ref, float(np.median(sc[ok])))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.minimum(sc / np.where(ref > 0, ref, 1.0), 1.0)


def _trailing_median(values: np.ndarray, valid: np.ndarray, window: int,
                     min_count: int = 5) -> np.ndarray:
    """(T,) per frame i the median of `values` over the `valid` frames in [i - window, i);
    NaN where fewer than `min_count` of them."""
    v = np.asarray(values, float)
    idx = np.flatnonzero(np.asarray(valid, bool))
    frames = np.arange(len(v))
    pos = np.searchsorted(idx, frames)                 # valid frames before frame i
    lo = np.searchsorted(idx, frames - int(window))
    vals = v[idx]
    out = np.full(len(v), np.nan)
    for i in np.flatnonzero(pos - lo >= min_count):
        out[i] = np.median(vals[lo[i]:pos[i]])
    return out


OCCLUSION_RATIO = 0.6
OCCLUSION_POWER = 4.0
# the power of the depth scale that multiplies the measurement's whole covariance as well
# (`filter_centres`, `ParticleFilter3D(occlusion_lateral=...)`): while the hand reaches behind
# the bottle its visible part (the wrist, the arm) is off across the ray too. Chosen on the
# development bottles (seeds 50-59, 640x480, shipped hints, 6 filter seeds): frames > 5 cm
# 36.8 -> 29.8 (0.75: 29.5, 1: whole covariance only, 34.2), median 1.302 -> 1.305 cm; seeds
# 30-35 at 640 0.946 -> 0.949 cm (3 filter seeds)
OCCLUSION_LATERAL = 0.5


def static_sigma(shape: tuple[int, ...]) -> float:
    """The static-track detector's scale in px for an image of `shape` (H, W, ...): its motion
    blur sigma (2.5 % of the shorter side), which also sets how far is "far" from the track."""
    return max(2.0, 0.025 * min(int(shape[0]), int(shape[1])))


def stuck_since(centers_left: np.ndarray, centers_right: np.ndarray, first: int, last: int,
                radius: float, max_back: int, skip: np.ndarray | None = None) -> int:
    """The first frame of the run of frames ending at `last` in which both views' tracked
    centres stayed within `radius` px of where they sat in frames `first`..`last` (the frames
    the static detector counted), looking back at most `max_back` frames before `first`
    (fewer where a centre is NaN or `skip` is set: frames already lost in both views).

    Why: the detector counts a frame only while the hand moves far from the track, so the
    frames in which the track had already settled on the still thing, with the hand still
    near it, were not counted and stayed tracked: studio bottle50 640, frames 75-79, both
    trackers on the bottle's cap (the filtered point 5.6-6.4 cm from the palm), 1-11 px from
    where they sat when dropped at frame 87 (radius 12 px at 640x480)."""
    cl = np.asarray(centers_left, float)
    cr = np.asarray(centers_right, float)
    a = int(first)
    seen = np.all(np.isfinite(cl[a:last + 1]), axis=1) & np.all(np.isfinite(cr[a:last + 1]),
                                                                 axis=1)
    if not seen.any():
        return a
    ml, mr = cl[a:last + 1][seen].mean(axis=0), cr[a:last + 1][seen].mean(axis=0)
    k = a - 1
    while k >= 0 and a - k <= max_back and not (skip is not None and skip[k]):
        dl, dr = np.hypot(*(cl[k] - ml)), np.hypot(*(cr[k] - mr))
        if not (dl < radius and dr < radius):       # NaN fails too
            break
        k -= 1
    return k + 1


def occlusion_depth_scale(points: np.ndarray, valid: np.ndarray, ratio: float = OCCLUSION_RATIO,
                          power: float = OCCLUSION_POWER, window: int = 50) -> np.ndarray:
    """Per-frame factor (>= 1) on the measurement's depth variance from the dense point count.

    `points` (T,): how many dense points each frame's hand point came from (0 = none);
    `valid` (T,) the frames where both views track. A frame whose count q falls below `ratio`
    times the median of the last `window` valid frames' counts gets (ratio / q)^`power`
    (q as that fraction), else 1. Why (studio bottle recordings, per frame): while the hand
    reaches behind the bottle its segment shrinks (840 -> 124 points on bottle3 640) and
    the visible part's 3D centre is off by 4-8 cm, mostly along the viewing ray, while the
    2D centres are only a few px off; so the filter keeps the views' rays there and takes
    the depth from its motion model. A measurement weight by point count for all three axes
    had not helped (pixel noise model: bottle3 640 1.97 -> 1.94, book13 320 1.22 -> 1.30)."""
    n = np.asarray(points, float)
    ok = np.asarray(valid, bool) & (n > 0)
    ref = _trailing_median(n, ok, window)
    q = np.full(len(n), np.inf)
    use = ok & np.isfinite(ref)
    q[use] = n[use] / ref[use]
    out = np.ones(len(n))
    low = q < ratio
    out[low] = (ratio / q[low]) ** power
    return out


def carry_pair_offset(centers: np.ndarray, measured: np.ndarray, lost_this: np.ndarray,
                      lost_other: np.ndarray, max_gap: int = 25) -> np.ndarray:
    """One view's filter input (T, 2) where it tracks alone: its tracked centre plus the last
    (measured - centre) difference of a frame where both views tracked (within `max_gap`
    frames); elsewhere `measured` as it is.

    Why: with dense pairing the pair fed to the filter is the projection of one 3D point (the
    hand segment's centre, plus the palm offset), several px from the view's own ellipse
    centre; a frame with one view lost fed that centre instead, a jump the filter followed
    along the single ray (studio box1 640: worst frame 3.5 -> 2.3 cm, RMSE 1.29 -> 1.20 over 4
    filter seeds). With centroid pairing the difference is zero and nothing changes."""
    c = np.asarray(centers, float)
    out = np.array(measured, float, copy=True)
    lt, lo = np.asarray(lost_this, bool), np.asarray(lost_other, bool)
    d, age = None, 0
    for i in range(len(c)):
        if not lt[i] and not lo[i]:
            diff = out[i] - c[i]
            d, age = (diff, 0) if np.all(np.isfinite(diff)) else (d, age)
        elif not lt[i] and lo[i] and d is not None and age < max_gap and np.all(
                np.isfinite(c[i])):
            out[i] = c[i] + d
            age += 1
    return out


def track_recording(path: str | Path, features: str = "color+texture", raw: bool = False,
                    progress: bool = True, smooth: bool = True, keep_states: bool = True,
                    init_frames: int = 5, max_frames: int | None = None,
                    pixel_sigma: float | str = "auto", filter_kw: dict | None = None,
                    init: str = "skin", workspace: tuple | str | None = "auto",
                    palm_offset: np.ndarray | str | None = "auto", back_frames: int = 75,
                    static_drop: bool = True, static_bridge: bool = True,
                    static_extend: bool = True, **kw) -> HandTrack:
    """Track the hand through a recording folder (Recording.open) -> HandTrack.

    Both views are tracked first (two EM-shift trackers, skin initialisation with the epipolar
    check); `raw=True` outputs their plain triangulation; otherwise the particle filter runs
    over the recorded centres (`filter_centres`: pixel noise measured from the data when
    `pixel_sigma="auto"`, RTS-smoothed backwards when `smooth`, since the future is known
    offline). `init_frames`: how many recent frames skin initialisation compares to find the
    moving hand. `init="truth"` (studio recordings only) starts both trackers from the true
    hand-mask ellipses of truth/frames.csv instead of skin detection: it separates the 3D
    stage's accuracy from initialisation failures in benchmarks. `workspace` (robot-frame box
    the hand must stay in), `palm_offset` (left-camera frame, m, added to the filtered
    output: the tracked point is the matched visible blob centre, not the palm centre the
    learner wants; `HandTrack.offset` holds it in the robot frame): "auto" takes them from the
    recording's `tracking_hints` (none when absent), None turns them off, or give them. The
    hints may also set `correspondence` ("match": the left hand region found in the right
    image, the same pixels in both views — two centroids of two segmentations differ by
    about a pixel of disparity, several cm in depth; "dense": the 3D centre of the hand's
    dense-stereo points, the studio's choice), `match_search`, `init_wait_frames`, `hand_point`
    ("segment": the whole hand segment's 3D centre, `segment_hand_point`, the studio's
    choice) and `table_z_robot` (-> `table_z`).
    `back_frames`: when the trackers regrow (`StereoHandTracker.regrow`: a track that never
    reached a hand's size restarts on the whole hand), up to this many frames since the start
    are tracked again backwards, newest first, with the new trackers (`_track_back`; the
    frames are kept in memory only until the track is hand-sized: 75 pairs are 35 MB at
    320x240, 140 MB at 640x480; 0 = off). Studio box17 320: 3.36 cm, 58 frames > 5 cm (the
    first 60 frames tracked on the fingers) -> 1.60 cm, none.
    `static_drop`: when the trackers are dropped for sitting on something still
    (`StereoHandTracker._check_static`, after `static_frames` such frames in a row), those
    frames are marked lost in both views: by the detector's own evidence they are not the
    hand's. `static_bridge`: a new start within a second then does not restart the filter,
    so the smoother carries the hand from the last good frame across the gap to it. Studio
    bottle18 640 (twice the track stayed on the table / bottle while the hand moved on, up to
    28 cm off): on the frames tracked before, 4.28 -> 2.36 cm RMSE (3.68 without the bridge:
    the filter coasts on the stuck track's velocity); on the frames both views
    now track (12 fewer) 4.28 -> 1.93 cm, 17 -> 6 frames > 5 cm; the other 26 studio
    recordings have no static restart and are unchanged (filter seed 0).
    `static_extend`: the frames before those, back to where both views' tracked centres
    settled within `static_sigma` px of where they were dropped (at most `static_frames`
    more; `stuck_since`), are marked lost too. Studio bottle50 640 (both trackers on the
    cap from frame 75, dropped at 87), 6 filter seeds: on the frames both views track 2.04
    -> 1.91 cm, 16.0 -> 11.2 frames > 5 cm; on all frames (the filter's estimate, lost ones
    included) 2.29 -> 2.18 cm, 24.3 -> 18.2 frames > 5 cm. It was the only static drop in
    the 82 studio recordings tracked (development and held-out seeds, both sizes); the
    others are unchanged.
    Other keywords go to `StereoHandTracker`; they win over the recording's hints, and a
    hand-model fit the hints ask for (`palm_fit_weight`) is dropped when the keywords choose a
    pairing or hand point without the dense segment cloud. The filter is fed `left_measured` /
    `right_measured` (the pair actually used; the tracked centres lx, ly / rx, ry stay in
    the CSV as they were).
    """
    from demograsp.recording import Recording

    rec = Recording.open(path)
    if init not in ("skin", "truth"):
        raise ValueError(f"init must be 'skin' or 'truth', not {init!r}")
    given = _truth_ellipses(rec) if init == "truth" else None
    n = rec.n_frames if max_frames is None else min(rec.n_frames, int(max_frames))
    if n <= 0:
        raise RecordingError("recording has no frames", path)
    hints = tracking_hints(rec.meta, rec.path / "recording.json")
    if isinstance(workspace, str):
        if workspace != "auto":
            raise ValueError(f"workspace must be 'auto', a box or None, not {workspace!r}")
        workspace = hints.get("workspace_robot")
    if isinstance(palm_offset, str):
        if palm_offset != "auto":
            raise ValueError(f"palm_offset must be 'auto', a 3-vector or None, not "
                             f"{palm_offset!r}")
        palm_offset = hints.get("palm_offset_left")
    asked_fit = "palm_fit" in kw
    for key, value in hint_tracker_kwargs(hints).items():
        kw.setdefault(key, value)
    if not asked_fit and kw.get("palm_fit", 0.0) and not has_segment_cloud(kw):
        # the recording's hint asks for the hand-model fit, but the caller chose a pairing or
        # a hand point without the dense segment cloud: the hint gives way (asked for
        # explicitly, the fit is refused by the tracker; a pair that is not rectified, below)
        kw["palm_fit"] = 0.0
    if kw.get("palm_fit", 0.0) and not is_rectified(rec.camera):
        raise RecordingError("the hand-model fit (palm_fit) needs the dense segment cloud, "
                             "and dense pairing needs a rectified pair; this calibration is "
                             "not rectified", rec.path / "calibration.yaml")
    wait_frames = int(hints.get("init_wait_frames", 0))
    tracker = StereoHandTracker(rec.camera, rec.robot_T_left, features=features, filter=False,
                                fps=rec.fps, workspace=workspace, **kw)
    Praw = np.full((n, 3), np.nan)
    conf_raw = np.zeros(n)
    lost_l = np.ones(n, bool)
    lost_r = np.ones(n, bool)
    cl = np.full((n, 2), np.nan)
    cr = np.full((n, 2), np.nan)
    mr = np.full((n, 2), np.nan)
    ml = np.full((n, 2), np.nan)
    dc = np.full((n, 3, 3), np.nan)
    ms = np.full(n, np.nan)
    sl = np.zeros(n)
    sr = np.zeros(n)
    restarts = np.zeros(n, bool)
    dense_pair = np.zeros(n, bool)
    dense_n = np.zeros(n)
    states_l: list = [None] * n
    states_r: list = [None] * n
    recent_l: deque = deque(maxlen=max(1, int(init_frames)))
    recent_r: deque = deque(maxlen=max(1, int(init_frames)))
    back: deque = deque(maxlen=max(1, int(back_frames)))   # frames of a not yet hand-sized track

    def record(i: int, st: StereoState) -> None:
        Praw[i], conf_raw[i] = st.p_raw_robot, st.confidence
        lost_l[i], lost_r[i] = st.lost_left, st.lost_right
        cl[i], cr[i] = st.left.center, st.right.center
        sl[i], sr[i] = st.left.score, st.right.score
        ms[i] = st.match_score
        use = st.match_right is not None and (st.match_left is not None
                                              or st.match_score >= tracker.min_match)
        mr[i] = st.match_right if use else st.right.center
        ml[i] = st.match_left if (use and st.match_left is not None) else st.left.center
        dense_pair[i] = use and st.match_left is not None
        dense_n[i] = st.dense_points if dense_pair[i] else 0
        dc[i] = st.dense_cov if st.dense_cov is not None else np.nan
        if keep_states:
            states_l[i], states_r[i] = st.left, st.right

    bar = _progress(n, progress, str(path))
    bridge, dropped_at = False, -1
    for i, _t, left, right in rec.frames():
        if i >= n:
            break
        dropped = False
        recent_l.append(left)
        recent_r.append(right)
        if not tracker.started:
            if given is not None:
                if not given[2][i]:
                    bar(i + 1)
                    continue
                st = tracker.start(list(recent_l), list(recent_r), given[0][i], given[1][i])
            elif i + 1 < wait_frames:
                bar(i + 1)    # over a skin-coloured table the hand is found by motion
                continue
            else:
                st = tracker.start(list(recent_l), list(recent_r))
            # after a static drop the smoother bridges the dropped frames from the last good
            # one (the track was the hand's until it stuck) instead of restarting, when the
            # new track starts within a second
            restarts[i] = st.started and not (bridge and i - dropped_at <= rec.fps)
            bridge = bridge and not st.started
            back.clear()                # a new track: nothing before it to track again
        else:
            regrows, statics = tracker.regrows, tracker.static_restarts
            st = tracker.update(left, right)
            dropped = static_drop and tracker.static_restarts != statics
            if tracker.regrows != regrows:
                # new trackers on the whole hand: the frames since the start were tracked on
                # part of it; track them again backwards from here with the new trackers
                first = _track_back(tracker, back, record) if back else i
                restarts[first] = True                   # the filter restarts there
                back.clear()
        if st.started:
            record(i, st)
        if dropped:
            # the track sat on something still for the last static_frames frames (this one
            # included): their points are not the hand's; nor are those of the frames
            # before, in which it already sat there (`stuck_since`)
            a = max(0, i - tracker.static_frames + 1)
            if static_extend:
                a = stuck_since(cl, cr, a, i, static_sigma(left.shape),
                                tracker.static_frames, lost_l & lost_r)
            lost_l[a:i + 1] = lost_r[a:i + 1] = True
            Praw[a:i + 1] = np.nan
            bridge, dropped_at = static_bridge, i
        if back_frames > 0 and tracker.started and tracker.regrow_area > 0 \
                and not tracker._hand_sized:
            back.append((i, left, right))
        elif back:
            back.clear()
        bar(i + 1)
    bar(None)
    dscale = None
    if tracker.hand_point == "segment":
        # a frame with both views tracked but no dense pair (the segment point failed, or the
        # views were just re-acquired) would feed the filter the two tracked centres: a rough
        # pair, 17-27 cm off on the bundled bottle demo among dense pairs within 7 cm. The
        # filter gets its left view alone there (with the pair's offset, below; the right
        # point NaN = not measured) and carries the depth on its motion model (demo bottle,
        # filter seeds 0-3: 1.57/6.5/2.8 -> 1.49/4.6/0 cm RMSE / worst / frames > 5 cm; no
        # other recording has such frames).
        rough = ~lost_l & ~lost_r & ~dense_pair if tracker.correspondence == "dense" \
            else np.zeros(n, bool)
        # a view tracked alone gets the point of the pair, not its own centre (measured with
        # the segment point; on the bundled bottle demo with the visible centre it was worse)
        ml = carry_pair_offset(cl, ml, lost_l, lost_r | rough)
        mr = carry_pair_offset(cr, mr, lost_r, lost_l)
        mr[rough] = np.nan
        # the hand partly hidden (its dense segment shrunk): depth from the motion model
        dscale = occlusion_depth_scale(dense_n, ~lost_l & ~lost_r & dense_pair)
    if raw:
        P, conf = Praw.copy(), conf_raw
    else:
        P, conf, _info = filter_centres(rec.camera, ml, mr, sl, sr, lost_l, lost_r, rec.fps,
                                        rec.robot_T_left, pixel_sigma=pixel_sigma,
                                        smooth=smooth, restarts=restarts,
                                        depth_scale=dscale, **(filter_kw or {}))
    off_robot = np.zeros(3)
    if palm_offset is not None and not raw:
        off_left = np.asarray(palm_offset, float).reshape(3)
        off_robot = np.asarray(rec.robot_T_left, float)[:3, :3] @ off_left
        P = P + off_robot
    return HandTrack(frame=np.arange(n), t=np.arange(n) / rec.fps, p_robot=P, offset=off_robot,
                     confidence=conf, lost_left=lost_l, lost_right=lost_r, centers_left=cl,
                     centers_right=cr, scores_left=sl, scores_right=sr, p_raw_robot=Praw,
                     right_measured=mr, left_measured=ml, dense_cov=dc, match_score=ms,
                     depth_scale=dscale,
                     states_left=states_l if keep_states else [],
                     states_right=states_r if keep_states else [], raw=raw)


def _track_back(tracker: "StereoHandTracker", frames: deque, record) -> int:
    """Track `frames` ((index, left, right), oldest first) backwards, newest first, with a
    copy of `tracker` just restarted after them, `record`ing each state; stops where both views
    are lost. Returns the oldest index re-tracked (the frame after the newest when none)."""
    import copy

    bt = copy.deepcopy(tracker)
    bt.regrow_area = 0.0                 # this copy only follows the new models back
    first = frames[-1][0] + 1 if frames else 0
    for j, left, right in reversed(frames):
        st = bt.update(left, right)
        if not bt.started or (st.lost_left and st.lost_right):
            break
        record(j, st)
        first = j
    return first


def hint_tracker_kwargs(hints: dict) -> dict:
    """The `StereoHandTracker` keywords a recording's tracking hints set (`tracking_hints`):
    pairing, search, hand point, table height, hand-frame palm offset (offline and live
    tracking read them the same way)."""
    kw = {k: hints[k] for k in ("correspondence", "match_search", "hand_point") if k in hints}
    if "table_z_robot" in hints:
        kw["table_z"] = float(hints["table_z_robot"])
    if "palm_offset_hand" in hints:
        kw["hand_offset"] = np.asarray(hints["palm_offset_hand"], float)
    if "palm_offset_hand_ref_left" in hints:
        kw["hand_offset_ref"] = np.asarray(hints["palm_offset_hand_ref_left"], float)
    if "palm_offset_curl_up" in hints:
        kw["hand_curl_up"] = float(hints["palm_offset_curl_up"])
    if "hand_curl_extent_m" in hints:
        kw["hand_curl_extent"] = float(hints["hand_curl_extent_m"])
    if "palm_offset_linear" in hints:
        kw["hand_offset_linear"] = dict(hints["palm_offset_linear"])
    if "palm_offset_knn" in hints:
        kw["hand_offset_knn"] = hints["palm_offset_knn"]
    if "palm_fit_weight" in hints:
        kw["palm_fit"] = float(hints["palm_fit_weight"])
    if "palm_fit_every" in hints:
        kw["palm_fit_every"] = int(hints["palm_fit_every"])
    return kw


def has_segment_cloud(hints: dict) -> bool:
    """Whether tracking with these hints (`tracking_hints`) builds the dense hand segment cloud
    that the hand-model fit (`palm_fit`) needs."""
    return hints.get("hand_point") == "segment" and hints.get("correspondence") == "dense"


def tracking_hints(meta: dict, source: str | Path = "recording.json") -> dict:
    """What a recording says about its own scene for the tracker (`recording.json` key
    `tracking`, all optional): `workspace_robot` [[x0, x1], [y0, y1], [z0, z1]] (where the hand
    can be, robot frame), `palm_offset_left` [dx, dy, dz] (tracked blob centre -> palm centre,
    left-camera frame, m — a hand-model calibration measured on other recordings),
    `correspondence` ("dense"|"match"|"centroid"), `match_search` (px), `init_wait_frames`
    (frames to collect before skin initialisation, so the hand is found by motion),
    `hand_point` ("visible"|"segment": which dense 3D point is tracked, `StereoHandTracker`),
    `table_z_robot` (height of the table top in the robot frame, m: `segment_hand_point`
    leaves out points just above it), `palm_offset_hand` [dx, dy, dz] (segment centre -> palm
    centre in the segment's principal frame, m, `hand_point="segment"` only: applied per
    frame before the filter; `palm_offset_left` is then what remains),
    `palm_offset_hand_ref_left` [dx, dy, dz] (the constant segment-centre -> palm offset, left
    frame, m: used where the per-frame one turns more than `HAND_OFFSET_MAX_DEG` from it),
    `palm_offset_curl_up` (m per m) and `hand_curl_extent_m` (m): the per-frame offset gains
    curl_up x (how far the segment cloud's major-axis sigma is below the extent,
    `curl_shortening`) along the robot's up axis, for a hand curled round an object
    (`StereoHandTracker` `hand_curl_up`); `palm_offset_linear` {"features": [...], "weights":
    k x 3, "bias": 3, optional "clip": k x [lo, hi]} (robot frame, m): a linear correction of
    that per-frame offset from the segment cloud's `cloud_descriptors`, clipped into "clip"
    first (`StereoHandTracker` `hand_offset_linear`); `palm_offset_knn` (a kNN model file,
    `offset_model.KnnOffset`, relative to the recording.json's folder, or "package:NAME" for
    one shipped in demograsp/data): the correction from the most alike calibration clouds,
    taken in place of the linear one wherever the cloud is within the model's gate
    (`StereoHandTracker` `hand_offset_knn`);
    `palm_fit_weight` (0-1): the weight of the palm of a hand model fitted to the segment cloud
    in the mean with the segment-based palm (`StereoHandTracker` `palm_fit`, `handfit`);
    `palm_fit_every` (whole number >= 1, default `PALM_FIT_EVERY`): fit every this many
    frames, keeping the fit's shift in between."""
    from demograsp.errors import RecordingError

    h = (meta or {}).get("tracking") or {}
    if not isinstance(h, dict):
        raise RecordingError("field 'tracking' must be an object", source)
    out = dict(h)
    if "workspace_robot" in out:
        ws = np.asarray(out["workspace_robot"], float)
        if ws.shape != (3, 2):
            raise RecordingError("tracking.workspace_robot must be [[x0,x1],[y0,y1],[z0,z1]]",
                                 source)
        out["workspace_robot"] = ws
    if "palm_offset_left" in out:
        off = np.asarray(out["palm_offset_left"], float)
        if off.shape != (3,):
            raise RecordingError("tracking.palm_offset_left must be [dx, dy, dz]", source)
        out["palm_offset_left"] = off
    if out.get("hand_point", "visible") not in ("visible", "segment"):
        raise RecordingError("tracking.hand_point must be 'visible' or 'segment'", source)
    if "palm_offset_hand" in out:
        off = np.asarray(out["palm_offset_hand"], float)
        if off.shape != (3,):
            raise RecordingError("tracking.palm_offset_hand must be [dx, dy, dz]", source)
        out["palm_offset_hand"] = off
    if "palm_offset_hand_ref_left" in out:
        off = np.asarray(out["palm_offset_hand_ref_left"], float)
        if off.shape != (3,):
            raise RecordingError("tracking.palm_offset_hand_ref_left must be [dx, dy, dz]",
                                 source)
        out["palm_offset_hand_ref_left"] = off
    if "palm_offset_linear" in out:
        try:
            feats, W, b = linear_offset_model(out["palm_offset_linear"],
                                              "tracking.palm_offset_linear")
            clip = linear_offset_clip(out["palm_offset_linear"], "tracking.palm_offset_linear")
        except ValueError as e:
            raise RecordingError(str(e), source) from None
        out["palm_offset_linear"] = {"features": feats, "weights": W, "bias": b}
        if clip is not None:
            out["palm_offset_linear"]["clip"] = clip
    if "palm_offset_knn" in out:
        v = out["palm_offset_knn"]
        if not isinstance(v, str) or not v.strip():
            raise RecordingError("tracking.palm_offset_knn must be the path of a kNN palm-offset "
                                 f"model (.npz) or {PACKAGE_MODEL_PREFIX}NAME", source)
        if not v.startswith(PACKAGE_MODEL_PREFIX):
            path = Path(v).expanduser()
            if not path.is_absolute():          # beside the recording.json that names it
                path = Path(source).parent / path
            if not path.is_file():
                raise RecordingError(f"tracking.palm_offset_knn: no model file {path}", source)
            v = str(path)
        try:
            out["palm_offset_knn"] = knn_offset_model(v, "tracking.palm_offset_knn")
        except ValueError as e:
            raise RecordingError(str(e), source) from None
    for key in ("palm_offset_curl_up", "hand_curl_extent_m", "palm_fit_weight"):
        if key in out:
            try:
                out[key] = float(out[key])
            except (TypeError, ValueError):
                raise RecordingError(f"tracking.{key} must be a number", source) from None
    if "palm_fit_every" in out:
        v = out["palm_fit_every"]
        whole = (isinstance(v, int) and not isinstance(v, bool)) \
            or (isinstance(v, str) and v.strip().isdigit())
        if not whole or int(v) < 1:
            raise RecordingError("tracking.palm_fit_every must be a whole number >= 1", source)
        out["palm_fit_every"] = int(v)
    if not 0.0 <= out.get("palm_fit_weight", 0.0) <= 1.0:
        raise RecordingError("tracking.palm_fit_weight must be a weight in [0, 1]", source)
    if out.get("palm_fit_weight", 0.0) > 0 and not has_segment_cloud(out):
        raise RecordingError("tracking.palm_fit_weight needs hand_point 'segment' and "
                             "correspondence 'dense' (the fit needs the segment cloud)", source)
    if "table_z_robot" in out:
        try:
            out["table_z_robot"] = float(out["table_z_robot"])
        except (TypeError, ValueError):
            raise RecordingError("tracking.table_z_robot must be a number (m)", source) from None
    return out


def _truth_ellipses(rec) -> tuple[list, list, np.ndarray]:
    """Per-frame (centre, cov) of the true hand masks of a studio recording, both views."""
    from demograsp.errors import RecordingError as _RE

    f = rec.truth().frames
    need = [f"{v}_{k}" for v in "lr" for k in ("mx", "my", "cov_xx", "cov_xy", "cov_yy")]
    missing = [k for k in need if k not in f]
    if missing:
        raise _RE(f"truth/frames.csv lacks {', '.join(missing)} (needed by init='truth')",
                  rec.path)
    out = []
    for v in "lr":
        c = np.c_[f[f"{v}_mx"], f[f"{v}_my"]].astype(float)
        cov = np.stack([np.c_[f[f"{v}_cov_xx"], f[f"{v}_cov_xy"]],
                        np.c_[f[f"{v}_cov_xy"], f[f"{v}_cov_yy"]]], axis=1).astype(float)
        out.append([(c[i], cov[i]) for i in range(len(c))])
    ok = np.array([np.all(np.isfinite(a[0])) and np.all(np.isfinite(b[0])) and
                   np.all(np.isfinite(a[1])) and np.all(np.isfinite(b[1]))
                   for a, b in zip(*out)])
    return out[0], out[1], ok


def _progress(n: int, enabled: bool, name: str):
    """A tqdm bar on stderr when enabled (and stderr is a terminal or enabled explicitly)."""
    if not enabled:
        return lambda i: None
    try:
        from tqdm import tqdm
    except ImportError:          # pragma: no cover - tqdm is a dependency
        return lambda i: None
    bar = tqdm(total=n, desc=f"track {Path(name).name}", unit="pair", file=sys.stderr,
               leave=False)
    state = {"k": 0}

    def update(i):
        if i is None:
            bar.close()
            return
        bar.update(i - state["k"])
        state["k"] = i
    return update
