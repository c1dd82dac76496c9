"""The hand's dense 3D points and its segment in a tracked region (`StereoHandTracker`
`correspondence="dense"`, `hand_point="segment"`).

StereoSGBM disparities over the left tracker's region give every pixel a 3D point
(`dense_hand_points`); a weighted 3D mean shift gives the visible hand's centre
(`hand_centroid_3d`), and the whole hand segment's centre (`segment_hand_point`: the points
whose start-frame hand posterior qualifies, their largest 3D-connected part) is the studio's hand
point. `background_gain` and `_near_hand_3d` drop what is not the hand: unchanged background,
an object in front of the hand, the table under it. Paper §IV-A: the tracked hand region,
triangulated; here densely rather than by its centre alone.
"""

from __future__ import annotations

import numpy as np

from demograsp.geometry.camera import StereoCamera
from demograsp.tracking.emshift import EMShiftTracker, TrackState
from demograsp.tracking.stereo_match import SGBM_MODE, _sgbm_disparity


# `segment_hand_point` defaults, measured on studio seeds 11/12/13 (benchmarks/bench_stereo.py):
# the window (tracker-ellipse sigmas), the hand posterior a pixel needs and the ball (m)
SEGMENT_SIGMAS = 4.0
SEGMENT_POSTERIOR = 0.5
SEGMENT_RADIUS = 0.15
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
