"""EM-like mean-shift tracker of an elliptical region (Zivkovic & Kröse, CVPR 2004), paper §IV-A.

State: centre theta and 2x2 covariance V of an ellipse. Per frame, steps 1-6 of the paper:
  1. r_m = sum_i N(x_i; theta, V) delta[b(x_i) - m]   Gaussian-weighted region histogram
  2. w_i = sqrt(o_b / r_b)                            (r_b > 0 guarded; o = object model)
  3. q_i = w_i N(x_i; theta, V) / sum                 4. theta' = sum q_i x_i
  5. V' = beta sum q_i (x_i - theta)(x_i - theta)^T   6. stop when no new pixels enter
The kernel is cut at `kernel_sigmas` (k) standard deviations: only pixels with Mahalanobis
distance < k enter the region, and features are computed only in the box around it.

beta (`fixed_point_beta`): a uniform elliptical target of covariance C has its edge at
Mahalanobis radius 2. When V = C the Gaussian-weighted covariance of the target pixels is
m(R) C with m(R) = (1 - e^-s (1 + s)) / (1 - e^-s), s = R^2 / 2, R = min(k, 2) -- the per-axis
second moment of a unit 2-D Gaussian truncated to radius R. So beta = 1 / m(min(k, 2)) makes
V = C the fixed point (k = 2.5: beta = 1.456). With V smaller than C the target fills the whole
kernel and V grows by beta m(k) per iteration, so beta must exceed 1 / m(k) (1.167 at k = 2.5)
or the ellipse collapses; larger beta over-sizes the ellipse (beta = 2: 1.6x). k <= 2 leaves no
stable fixed point, so k must exceed 2. Both failure modes are also guarded by clamping V: a
minimum sigma, a maximum aspect ratio, an area range relative to the initial ellipse and a
per-frame area change.

Beyond the paper (each an option, chosen by bench_tracking.py):
- background-weighted model (`background_weighting`, default 5): model bins that the ring
  around the initial target (2.5..4 sigma) shares are down-weighted, o_b <- o_b^2 / (o_b + l g_b)
  (cf. Comaniciu's background-weighted histogram). Over the studio's skin-hued wood this took
  the median error from 8 to 4 px and stopped the ellipse growing to the area guard.
- reported centre. The EM fixed point is a mode of the kernel-weighted density, pulled toward
  the dense palm and away from thin fingers and thumb; the truth users mean (and the studio's)
  is the centroid of the whole hand. The EM state itself (`TrackState.em_center`) drives the
  next frame; `center` is the centroid of a hand segment:
  * `center_estimate="weights"` (the previous default): pixels inside the kernel's 2.5-sigma
    cut with step-2 weight >= 1 or hand posterior `hand_prob_` >= 0.9 (from the start
    frame's target-vs-ring histograms). Measured against the studio's hand masks, its error
    (median 3.2-3.7 px on the box / bottle recordings) is bias, not noise: the mean offset is
    ~2.7-2.9 px of it, toward the palm. Two causes, each measured: the cut itself (a
    perfectly classified segment cut at 2.5 sigma of the tracked ellipse is still 2.1-2.8 px
    off -- thumb and finger tips reach past it, and the ellipse is ~0.85x the hand's area)
    and the per-pixel rule's misses (recall 0.5-0.8: thumb, nails, shading).
  * `center_estimate="segment"` (default): the segment is looked for in a wider window
    (`segment_sigmas` = 3.5) and bounded by connectivity instead of the kernel: pixels whose
    posterior pooled over 3x3 reaches `segment_pooled` (0.7) or whose own reaches 0.9, in the
    8-connected components that reach the 1-sigma core. It is trusted only where the start
    frame shows the classifier separates hand from surroundings: its false-alarm rate on the
    start ring (`segment_fpr_`) must be <= `segment_max_fpr` (0.03; measured 0.014-0.016 on
    the studio's box/bottle recordings, 0.047 on the tan hand over its same-coloured table,
    0.11-0.13 on procedural wood, 0.09 on the real video); otherwise "weights" is used.
    Studio median error 3.65 / 3.18 -> 2.22 / 1.21 px (box, bottle), tan and wood unchanged.
- pixel budget (`pixel_budget`, 10000): the kernel ellipse is sampled every `step`-th pixel
  so that it holds at most about that many pixels -- a near, large hand (the real video's,
  sigma ~32 px) costs what a studio hand does; weights stay full-resolution (nearest
  sample). Studio hands (sigma ~19 px) stay at step 1.
- palm refinement (`refine="palm"`, off by default; on in `demograsp track` for videos): re-
  centre on the hand part of the skin blob under the ellipse (largest inscribed circle,
  forearm cut at the wrist), on the tracker's sampling grid. On the real video the plain
  tracker slides down the forearm (same colour, same texture); this keeps it on the hand.
  It switches itself off for the whole track when the start ring is skin-hued (skin-mask
  fraction `ring_skin_` > `refine_max_ring_skin` = 0.2; studio tables 0.37-0.45 and
  procedural wood 1.0, where blobs mean nothing and the refinement lost the tan hand; the
  real video 0.09), and per frame when skin covers most of the surroundings. While it is
  on, EM only has to follow the motion (further iterations slide down the forearm): at most
  `refine_max_iter` iterations on a sparser grid (`refine_pixel_budget`, 4000). The cap was
  5 (Zivkovic's demo); EM hit it on 97 % of the real video's frames without converging, and
  1 or 2 iterations track as well (bench_tracking.py, same run, 600 frames: centre in the
  labelled box 97.0 / 97.2 / 96.5 % at 5 / 2 / 1, IoU >= 0.3 95.2 / 94.8 / 94.7 %), so 2.
  Only the reported state is finished (score, weight image): EM's own final state is
  neither scored (the refinement's gate uses the last iteration's histogram) nor given a
  weight image, and the refined state reuses EM's bin image when it covers it. Real video,
  this path, each against CamShift in its own run: 3.09 ms/frame = 5.9x CamShift before,
  1.26 ms = 2.5x after (Dec 2026; 1.70 ms = 3.4x with the old cap of 5 on the new code).

Loss and re-acquisition: the score is the Bhattacharyya coefficient of the model and the
final region histogram; below `lost_threshold` the target is lost. While lost, every frame is
searched: the model's weight image over the whole frame (skin-coloured pixels only) is smoothed
with the target's kernel, its strongest peaks and the last position seed EM runs, and the
best is accepted when its score reaches `reacquire_threshold`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from demograsp.errors import ConfigError
from demograsp.tracking.features import FeatureExtractor, bhattacharyya, histogram, subsample


def kernel_second_moment(radius: float) -> float:
    """Per-axis second moment of a unit 2-D Gaussian truncated to the disc of `radius`."""
    s = radius * radius / 2.0
    e = np.exp(-s)
    return float((1.0 - e * (1.0 + s)) / (1.0 - e))


def fixed_point_beta(kernel_sigmas: float = 2.5) -> float:
    """beta for which V equals a uniform elliptical target's covariance at the fixed point."""
    if kernel_sigmas <= 2.0:
        raise ConfigError(f"kernel_sigmas must exceed 2 (got {kernel_sigmas}): a kernel cut inside "
                          "the target's 2-sigma edge has no stable size")
    return 1.0 / kernel_second_moment(min(kernel_sigmas, 2.0))


def collapse_beta(kernel_sigmas: float = 2.5) -> float:
    """Below this beta the ellipse shrinks every iteration (collapse)."""
    return 1.0 / kernel_second_moment(kernel_sigmas)


@dataclass
class TrackState:
    """One frame's result. `weights` is the step-2 weight image over `region` (x0, y0, x1, y1)."""

    center: np.ndarray
    cov: np.ndarray
    weights: np.ndarray
    region: tuple[int, int, int, int]
    iterations: int
    score: float
    lost: bool
    em_center: np.ndarray | None = None   # the EM fixed point when `center` is the segment's

    def axes(self, n_sigma: float = 2.0) -> tuple[float, float, float]:
        """(semi-major, semi-minor, angle in degrees) of the n-sigma ellipse, for drawing."""
        evals, evecs = np.linalg.eigh(self.cov)
        a, b = n_sigma * np.sqrt(np.maximum(evals[::-1], 0))
        ang = float(np.degrees(np.arctan2(evecs[1, 1], evecs[0, 1])))
        return float(a), float(b), ang

    def bbox(self, n_sigma: float = 2.0) -> tuple[float, float, float, float]:
        """Axis-aligned box (x0, y0, x1, y1) of the n-sigma ellipse."""
        hx, hy = n_sigma * np.sqrt(np.diag(self.cov))
        cx, cy = self.center
        return float(cx - hx), float(cy - hy), float(cx + hx), float(cy + hy)


def ellipse_box(center: np.ndarray, cov: np.ndarray, n_sigma: float, shape: tuple[int, ...],
                margin: float = 1.0) -> tuple[int, int, int, int]:
    """Integer box (x0, y0, x1, y1), clipped to the frame, around the n-sigma ellipse * margin."""
    H, W = shape[:2]
    # scalar math: called several times per EM iteration, where numpy's per-call cost shows
    s = margin * n_sigma
    hx = s * math.sqrt(max(float(cov[0][0]), 1e-6)) + 1.0
    hy = s * math.sqrt(max(float(cov[1][1]), 1e-6)) + 1.0
    cx, cy = float(center[0]), float(center[1])
    x0, x1 = math.floor(max(cx - hx, 0)), math.ceil(min(cx + hx + 1, W))
    y0, y1 = math.floor(max(cy - hy, 0)), math.ceil(min(cy + hy + 1, H))
    return x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)


def mask_moments(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid (x, y) and covariance of the True pixels of a boolean image."""
    ys, xs = np.nonzero(mask)
    if xs.size < 3:
        raise ValueError("mask has fewer than 3 pixels")
    pts = np.stack([xs, ys], 1).astype(np.float64)
    c = pts.mean(0)
    d = pts - c
    cov = d.T @ d / len(pts) + np.eye(2) / 12.0  # + pixel quantisation variance
    return c, cov


def _fast_moments(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`mask_moments` of pixel lists, with 1-D reductions (the palm refinement's per-frame use;
    equal up to rounding)."""
    x, y = xs.astype(np.float64), ys.astype(np.float64)
    cx, cy = x.mean(), y.mean()
    x -= cx
    y -= cy
    n = float(x.size)
    xy = float(x @ y) / n
    return np.array([cx, cy]), np.array([[float(x @ x) / n + 1 / 12.0, xy],
                                         [xy, float(y @ y) / n + 1 / 12.0]])


def _inv2(cov: np.ndarray) -> tuple[float, float, float]:
    """(a, b, c) of the inverse of a symmetric 2x2 matrix [[a, b], [b, c]]."""
    xx, xy, yy = float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1])
    det = xx * yy - xy * xy
    return yy / det, -xy / det, xx / det


def _eig2f(xx: float, xy: float, yy: float) -> tuple[float, float, float, float]:
    """Eigenvalues (small, large) and the large one's unit eigenvector (vx, vy) of the
    symmetric 2x2 [[xx, xy], [xy, yy]], closed form on Python floats (no numpy call: this runs
    several times per EM iteration)."""
    m, d = 0.5 * (xx + yy), float(np.hypot(0.5 * (xx - yy), xy))
    l1, l2 = m - d, m + d
    if d < 1e-12:
        return l1, l2, 1.0, 0.0
    vx, vy = (l2 - yy, xy) if abs(xy) > 1e-12 or xx >= yy else (0.0, 1.0)
    if vx == 0.0 and vy == 0.0:
        vx = 1.0
    n = float(np.hypot(vx, vy))
    return l1, l2, vx / n, vy / n


def _eig2(cov: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Eigenvalues (small, large) and the large one's unit eigenvector of a symmetric 2x2."""
    l1, l2, vx, vy = _eig2f(float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1]))
    return l1, l2, np.array([vx, vy])


def _det2(cov: np.ndarray) -> float:
    c = cov.tolist() if isinstance(cov, np.ndarray) else cov
    return float(c[0][0] * c[1][1] - c[0][1] * c[1][0])


class _Region:
    """Bin indices of a box of the frame (computed once per box) and its pixel grid."""

    def __init__(self, fx: FeatureExtractor | None, frame: np.ndarray | None,
                 box: tuple[int, int, int, int], step: int = 1):
        self.box = box
        self.step = st = max(int(step), 1)
        x0, y0, x1, y1 = box
        self.bins2d = fx.bin_image(frame, box, st) if fx is not None else None
        self.bins = self.bins2d.ravel() if self.bins2d is not None else None
        self.gx = np.arange(x0, x1, st, dtype=np.float32)
        self.gy = np.arange(y0, y1, st, dtype=np.float32)
        self.w = len(self.gx)
        self._xf: np.ndarray | None = None
        self._yf: np.ndarray | None = None

    def sub(self, box: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(bins, xs, ys) of the grid samples inside `box` (which this region contains)."""
        x0, y0 = self.box[0], self.box[1]
        st = self.step
        i0, i1 = -(-(box[1] - y0) // st), -(-(box[3] - y0) // st)
        j0, j1 = -(-(box[0] - x0) // st), -(-(box[2] - x0) // st)
        return self.bins2d[i0:i1, j0:j1], self.gx[j0:j1], self.gy[i0:i1]

    def full_res(self, values: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        """values[bins2d] for every pixel of `box` (nearest grid sample at step > 1)."""
        x0, y0 = self.box[0], self.box[1]
        st = self.step
        if st == 1:
            return values[self.bins2d[box[1] - y0:box[3] - y0, box[0] - x0:box[2] - x0]]
        ky = np.minimum((np.arange(box[1], box[3]) - y0 + st // 2) // st, len(self.gy) - 1)
        kx = np.minimum((np.arange(box[0], box[2]) - x0 + st // 2) // st, len(self.gx) - 1)
        # look the values up on the sparse grid, then spread them (np.take beats fancy indexing)
        return np.take(np.take(values[self.bins2d], ky, 0), kx, 1)

    def contains(self, box: tuple[int, int, int, int], shape: tuple[int, ...]) -> bool:
        x0, y0, x1, y1 = self.box
        bx0, by0, bx1, by1 = box
        return bx0 >= x0 and by0 >= y0 and bx1 <= x1 and by1 <= y1

    def mahalanobis2(self, center: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of every pixel of the box, flattened (float32).

        Separable form a dx^2 + 2b dx dy + c dy^2: the squares are 1-D, one outer product."""
        a, b, c = _inv2(cov)
        dx = self.gx - np.float32(center[0])
        dy = self.gy - np.float32(center[1])
        d2 = np.multiply.outer(dy * np.float32(2 * b), dx)
        d2 += (np.float32(a) * dx * dx)[None, :]
        d2 += (np.float32(c) * dy * dy)[:, None]
        return d2.ravel()

    def coords(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x, y (float64) of flat indices (the flat coordinate images are built once per region:
        the EM iterations look them up every iteration)."""
        if self._xf is None:
            self._xf = np.tile(self.gx.astype(np.float64), len(self.gy))
            self._yf = np.repeat(self.gy.astype(np.float64), self.w)
        return self._xf[idx], self._yf[idx]


class EMShiftTracker:
    """EM-like mean-shift tracker on hue x saturation (x LBP) histograms.

    features: "color" (64 bins) or "color+texture" (512 bins, the paper's). beta: None derives
    it from `kernel_sigmas` (`fixed_point_beta`). Fit-like use: `start()` builds the object
    model `model_` and the initial state, `update()` tracks one frame.
    """

    def __init__(self, features: str = "color+texture", bins: int = 8,
                 beta: float | None = None, kernel_sigmas: float = 2.5, max_iter: int = 12,
                 lost_threshold: float = 0.55, reacquire_threshold: float | None = None,
                 pixel_tol: float = 0.01, shift_tol: float = 0.3, area_tol: float = 0.01,
                 min_sigma: float = 2.0, max_aspect: float = 2.0,
                 scale_range: tuple[float, float] = (0.5, 1.5), max_frame_growth: float = 1.3,
                 motion_prediction: bool = True, velocity_smoothing: float = 0.5,
                 reacquire: bool = True, n_candidates: int = 3,
                 background_weighting: float = 5.0, model_pixels: str = "mask",
                 refine: str | None = None, max_skin_fraction: float = 0.55,
                 center_estimate: str = "segment", segment_threshold: float = 1.0,
                 segment_prob: float = 0.9, segment_pooled: float = 0.7,
                 segment_max_fpr: float = 0.03, refine_max_ring_skin: float = 0.2,
                 refine_max_iter: int = 2, refine_pixel_budget: int | None = 4000,
                 model_sigmas: float = 2.0, segment_sigmas: float | None = None,
                 lbp_quantiser: str = "orient", hue_offset: int = 0,
                 lbp_smoothing: float = 0.8, lbp_tolerance: int = 3,
                 pixel_budget: int | None = 10000) -> None:
        self.fx = FeatureExtractor(features, bins, lbp_quantiser=lbp_quantiser,
                                   hue_offset=hue_offset, lbp_smoothing=lbp_smoothing,
                                   lbp_tolerance=lbp_tolerance)
        self.features = features
        self.bins = bins
        self.kernel_sigmas = float(kernel_sigmas)
        self.beta = fixed_point_beta(kernel_sigmas) if beta is None else float(beta)
        if self.beta <= collapse_beta(kernel_sigmas):
            raise ConfigError(f"beta={self.beta:.3f} collapses the ellipse with a kernel cut at "
                              f"{kernel_sigmas} sigma (needs > {collapse_beta(kernel_sigmas):.3f})")
        self.max_iter = int(max_iter)
        self.lost_threshold = float(lost_threshold)
        self.reacquire_threshold = (float(reacquire_threshold) if reacquire_threshold is not None
                                    else min(0.95, self.lost_threshold + 0.1))
        self.pixel_tol, self.shift_tol, self.area_tol = pixel_tol, shift_tol, area_tol
        self.min_sigma, self.max_aspect = float(min_sigma), float(max_aspect)
        self.scale_range = (float(scale_range[0]), float(scale_range[1]))
        self.max_frame_growth = float(max_frame_growth)
        self.motion_prediction = motion_prediction
        self.velocity_smoothing = float(velocity_smoothing)
        self.reacquire = reacquire
        self.n_candidates = int(n_candidates)
        self.background_weighting = float(background_weighting)
        if model_pixels not in ("mask", "ellipse"):
            raise ConfigError(f"model_pixels must be 'mask' or 'ellipse', got {model_pixels!r}")
        self.model_pixels = model_pixels
        if refine not in (None, "palm"):
            raise ConfigError(f"refine must be None or 'palm', got {refine!r}")
        self.refine = refine
        if center_estimate not in ("em", "weights", "segment"):
            raise ConfigError("center_estimate must be 'em', 'weights' or 'segment', got "
                              f"{center_estimate!r}")
        self.center_estimate = center_estimate
        self.segment_threshold = float(segment_threshold)
        self.segment_prob = float(segment_prob)
        self.segment_pooled = float(segment_pooled)
        self.segment_max_fpr = float(segment_max_fpr)
        self.segment_fpr_: float = 1.0
        self.refine_max_ring_skin = float(refine_max_ring_skin)
        self.refine_max_iter = int(refine_max_iter)
        self.refine_pixel_budget = int(refine_pixel_budget) if refine_pixel_budget else 0
        self._refining = False
        self.ring_skin_: float = 1.0
        self.model_sigmas = float(model_sigmas)
        if segment_sigmas is None:
            segment_sigmas = 3.5 if center_estimate == "segment" else self.kernel_sigmas
        self.segment_sigmas = float(segment_sigmas)
        # the EM region's box is made large enough for the segment window (one feature pass)
        self._segment_margin = max(1.25, self.segment_sigmas / self.kernel_sigmas
                                   if center_estimate == "segment" else 1.25)
        self._region_margin = self._segment_margin
        self.max_skin_fraction = float(max_skin_fraction)
        self.pixel_budget = int(pixel_budget) if pixel_budget else 0
        self.model_: np.ndarray | None = None
        self.hand_prob_: np.ndarray | None = None
        self.state_: TrackState | None = None
        self.ref_area_: float = 1.0
        self.ref_cov_: np.ndarray | None = None
        self.velocity_ = np.zeros(2)
        self.n_frames_ = 0

    # ------------------------------------------------------------------ model
    def start(self, frame_bgr: np.ndarray, center: np.ndarray | None = None,
              cov: np.ndarray | None = None, mask: np.ndarray | None = None) -> TrackState:
        """Build the object model and the initial state.

        From `mask` (bool, frame-sized; e.g. skin pixels of the hand) the model counts only the
        mask's pixels and centre/covariance default to its moments. From `center`/`cov` alone
        the model uses the skin pixels inside the 2-sigma ellipse when they make up at least a
        quarter of it, else all of the ellipse (a box selection includes background).
        """
        frame_bgr = self._check_frame(frame_bgr)
        H, W = frame_bgr.shape[:2]
        if mask is not None:
            mask = np.asarray(mask, bool)
            if mask.shape != (H, W):
                raise ValueError(f"mask shape {mask.shape} != frame {(H, W)}")
            mc, mcov = mask_moments(mask)
            center = mc if center is None else center
            cov = mcov if cov is None else cov
        if center is None or cov is None:
            raise ValueError("start() needs a mask or both center and cov")
        center = np.asarray(center, np.float64).reshape(2)
        cov = self._sane_cov(np.asarray(cov, np.float64).reshape(2, 2))
        region = _Region(self.fx, frame_bgr, ellipse_box(center, cov, self.kernel_sigmas,
                                                        frame_bgr.shape))
        d2 = region.mahalanobis2(center, cov)
        if mask is None:
            from demograsp.tracking.skin import skin_mask
            x0, y0, x1, y1 = region.box
            inside2 = d2 < self.model_sigmas ** 2
            skin = skin_mask(frame_bgr[y0:y1, x0:x1]).ravel()
            sel = inside2 & skin if (inside2 & skin).sum() >= 0.25 * inside2.sum() else inside2
        else:
            x0, y0, x1, y1 = region.box
            sel = mask[y0:y1, x0:x1].ravel() & (d2 < self.kernel_sigmas ** 2)
            if self.model_pixels == "ellipse":
                sel = d2 < 4.0
                mask = None
        if sel.sum() < 3:
            raise ValueError("the initial region holds fewer than 3 model pixels")
        kern = np.exp(-0.5 * d2[sel])
        model = histogram(region.bins[sel], kern, self.fx.n_bins)
        ring = self._ring_histogram(frame_bgr, center, cov, mask)
        # P(hand | bin) with equal priors, from the target and its surroundings at start:
        # the segment whose centroid is reported (center_estimate="weights")
        self.hand_prob_ = (np.where(model + ring > 0, model / np.maximum(model + ring, 1e-300),
                                    0.0) if ring is not None else (model > 0).astype(float))
        if self.background_weighting > 0 and ring is not None:
            denom = model + self.background_weighting * ring
            bw = np.where(denom > 0, model * model / np.maximum(denom, 1e-300), 0.0)
            if bw.sum() > 0:
                model = bw / bw.sum()
        self.model_ = model
        self.segment_fpr_ = self._segment_false_rate(frame_bgr, center, cov, mask)
        self.ring_skin_ = self._ring_skin_fraction(frame_bgr, center, cov, mask)
        # with the palm refinement on and the segment untrusted, EM's region need not hold the
        # segment window: the kernel's box x 1.25 (a fifth less area to compute features on).
        # Not otherwise: leaving the region skips that iteration's convergence test, so the
        # margin changes the iterations the unrefined tracker runs.
        refining = self.refine == "palm" and self.ring_skin_ <= self.refine_max_ring_skin
        self._region_margin = 1.25 if refining and self.segment_fpr_ > self.segment_max_fpr \
            else self._segment_margin
        self.ref_area_ = float(np.sqrt(np.linalg.det(cov)))
        self.ref_cov_ = cov.copy()
        self.velocity_ = np.zeros(2)
        self.n_frames_ = 0
        self.state_ = self._finish(region, center, cov, 0, lost=False, frame=frame_bgr)
        return self.state_

    def _hand_segment(self, bins: np.ndarray) -> np.ndarray:
        """Pixels (bool, shape of `bins`) whose hand posterior, pooled over 3x3, reaches
        `segment_pooled` or whose own posterior reaches `segment_prob`."""
        p = self.hand_prob_.astype(np.float32)[bins]
        pooled = cv2.blur(p, (3, 3), borderType=cv2.BORDER_REPLICATE)
        return (pooled >= self.segment_pooled) | (p >= self.segment_prob)

    def _segment_false_rate(self, frame: np.ndarray, center: np.ndarray, cov: np.ndarray,
                            mask: np.ndarray | None) -> float:
        """Fraction of the start frame's surroundings (the 2.5..4 sigma ring, minus the mask)
        that `_hand_segment` calls hand: how far the wide segment can be trusted."""
        if self.center_estimate != "segment" or self.hand_prob_ is None:
            return 1.0
        reg = _Region(self.fx, frame, ellipse_box(center, cov, 4.0, frame.shape))
        d2 = reg.mahalanobis2(center, cov).reshape(reg.bins2d.shape)
        ring = (d2 >= self.kernel_sigmas ** 2) & (d2 < 16.0)
        if mask is not None:
            x0, y0, x1, y1 = reg.box
            ring &= ~mask[y0:y1, x0:x1]
        if ring.sum() < 10:
            return 1.0
        return float(self._hand_segment(reg.bins2d)[ring].mean())

    def _ring_skin_fraction(self, frame: np.ndarray, center: np.ndarray, cov: np.ndarray,
                            mask: np.ndarray | None) -> float:
        """Fraction of skin-coloured pixels (`skin.skin_mask`) in the start ring (2.5..4 sigma,
        minus the mask): above `refine_max_ring_skin` the surroundings are skin-hued (a wooden
        table) and skin blobs cannot delimit the hand, so `refine="palm"` stays off."""
        from demograsp.tracking.skin import skin_mask
        box = ellipse_box(center, cov, 4.0, frame.shape)
        x0, y0, x1, y1 = box
        d2 = _Region(None, None, box).mahalanobis2(center, cov).reshape(y1 - y0, x1 - x0)
        ring = (d2 >= self.kernel_sigmas ** 2) & (d2 < 16.0)
        if mask is not None:
            ring &= ~mask[y0:y1, x0:x1]
        if ring.sum() < 10:
            return 1.0
        return float(skin_mask(frame[y0:y1, x0:x1])[ring].mean())

    def _ring_histogram(self, frame: np.ndarray, center: np.ndarray, cov: np.ndarray,
                        mask: np.ndarray | None) -> np.ndarray | None:
        """Histogram g of a ring (2.5..4 sigma, minus the mask) around the initial target: the
        background-weighted model o_b <- o_b^2 / (o_b + l g_b) (cf. Comaniciu's background-
        weighted histogram) keeps bins only the target has and damps shared ones."""
        ring_region = _Region(self.fx, frame, ellipse_box(center, cov, 4.0, frame.shape))
        d2 = ring_region.mahalanobis2(center, cov)
        ring = (d2 >= self.kernel_sigmas ** 2) & (d2 < 16.0)
        if mask is not None:
            x0, y0, x1, y1 = ring_region.box
            ring &= ~mask[y0:y1, x0:x1].ravel()
        if ring.sum() < 10:
            return None
        return histogram(ring_region.bins[ring], None, self.fx.n_bins)

    # ------------------------------------------------------------------ tracking
    def update(self, frame_bgr: np.ndarray) -> TrackState:
        """Track one frame: EM iterations from the motion-predicted state; loss and search."""
        if self.model_ is None or self.state_ is None:
            raise RuntimeError("call start() before update()")
        frame_bgr = self._check_frame(frame_bgr)
        prev = self.state_
        self.n_frames_ += 1
        if not prev.lost:
            base = prev.em_center if prev.em_center is not None else prev.center
            c0 = base + (self.velocity_ if self.motion_prediction else 0.0)
            refining = self.refine == "palm" and self.ring_skin_ <= self.refine_max_ring_skin
            self._refining = refining
            st = (self._track_refined(frame_bgr, c0, prev.cov) if refining
                  else self._track(frame_bgr, c0, prev.cov, prev.cov))
            if st.score < self.lost_threshold:
                st.lost = True
                st.center, st.cov = prev.center.copy(), prev.cov.copy()
                st.em_center = None if prev.em_center is None else prev.em_center.copy()
                self.velocity_ = np.zeros(2)
            else:
                a = self.velocity_smoothing
                moved = st.em_center - base if st.em_center is not None else st.center - base
                self.velocity_ = a * self.velocity_ + (1 - a) * moved
            self.state_ = st
            return st
        st = self._search(frame_bgr, prev)
        self.state_ = st
        return st

    def _track_refined(self, frame: np.ndarray, c0: np.ndarray, prev_cov: np.ndarray
                       ) -> TrackState:
        """EM then the palm refinement (`refine="palm"`), finishing (score, weight image) only
        the state that is reported. EM only has to follow the motion here -- the refinement
        places the result, and further iterations slide on down the forearm -- so it runs at
        most `refine_max_iter` iterations; the refined state's histogram reuses EM's bin image
        when that covers it (one feature pass per frame)."""
        region, c, v, it, d2, r_last = self._track(
            frame, c0, prev_cov, prev_cov, max_iter=min(self.max_iter, self.refine_max_iter),
            finish=False)
        # the gate (is EM still on the target?) uses the last iteration's histogram, one
        # iteration behind the final state: the refined state is scored on its own below
        if r_last is not None and bhattacharyya(self.model_, r_last) >= self.lost_threshold:
            st = self._refine_palm(frame, region, c, v, it, prev_cov)
            if st is not None:
                return st
        return self._finish(region, c, v, it, lost=False, frame=frame, d2=d2)

    def _track(self, frame: np.ndarray, center: np.ndarray, cov: np.ndarray,
               frame_ref_cov: np.ndarray, max_iter: int | None = None, finish: bool = True):
        """Steps 1-6 from (center, cov); the state is clamped against `frame_ref_cov`.
        Returns the finished `TrackState`, or with `finish=False` the raw
        (region, center, cov, iterations, d2, r) -- r the last iteration's normalised region
        histogram, None when no iteration ran; d2 None and `region` possibly not covering the
        final state when the iteration cap was reached -- for a caller that places the result
        itself."""
        H, W = frame.shape[:2]
        center = np.array([min(max(float(center[0]), 0.0), W - 1.0),
                           min(max(float(center[1]), 0.0), H - 1.0)])
        k2 = self.kernel_sigmas ** 2
        model = self.model_
        step = self._step(cov)
        region = _Region(self.fx, frame, ellipse_box(center, cov, self.kernel_sigmas,
                                                     frame.shape, margin=self._region_margin),
                         step)
        d2 = region.mahalanobis2(center, cov)
        inside = d2 < k2
        it = 0
        r = None
        n_iter = self.max_iter if max_iter is None else max_iter
        for it in range(1, n_iter + 1):
            idx = np.flatnonzero(inside)
            if idx.size < 3:
                break
            b = region.bins[idx]
            kern = np.exp(np.float32(-0.5) * d2[idx]).astype(np.float64)
            r = np.bincount(b, kern, minlength=self.fx.n_bins)
            r /= r.sum()
            wbin = np.sqrt(np.divide(model, r, out=np.zeros_like(r), where=r > 0))
            q = wbin[b] * kern
            qs = q.sum()
            if qs <= 0:
                break
            q /= qs
            xs, ys = region.coords(idx)
            new_c = np.array([q @ xs, q @ ys])
            dx, dy = xs - center[0], ys - center[1]
            qdx, qdy = q * dx, q * dy
            new_v = self.beta * np.array([[qdx @ dx, qdx @ dy], [qdx @ dy, qdy @ dy]])
            new_v = self._clamp_cov(new_v, frame_ref_cov)
            new_c = np.array([min(max(float(new_c[0]), 0.0), W - 1.0),
                              min(max(float(new_c[1]), 0.0), H - 1.0)])
            if not finish and it == n_iter:
                # the last allowed iteration of a raw run: no convergence test to make, and the
                # caller builds what it needs around the final state itself
                center, cov, d2 = new_c, new_v, None
                break
            shift = float(np.hypot(*(new_c - center)))
            area_ratio = float(np.sqrt(_det2(new_v) / _det2(cov)))
            box = ellipse_box(new_c, new_v, self.kernel_sigmas, frame.shape)
            same_region = region.contains(box, frame.shape)
            if not same_region:
                region = _Region(self.fx, frame, ellipse_box(new_c, new_v, self.kernel_sigmas,
                                                             frame.shape,
                                                             margin=self._region_margin), step)
            new_d2 = region.mahalanobis2(new_c, new_v)
            new_inside = new_d2 < k2
            center, cov, d2 = new_c, new_v, new_d2
            if same_region:
                entered = int(np.count_nonzero(new_inside > inside))
                left = int(np.count_nonzero(inside > new_inside))
                n = max(idx.size, 1)
                if entered == 0 and left <= self.pixel_tol * n:
                    inside = new_inside
                    break
            inside = new_inside
            if shift < self.shift_tol and abs(area_ratio - 1.0) < self.area_tol:
                break
        if not finish:
            return region, center, cov, it, d2, r
        return self._finish(region, center, cov, it, lost=False, frame=frame, d2=d2)

    def _region_hist(self, region: _Region, center: np.ndarray, cov: np.ndarray,
                     frame: np.ndarray, d2: np.ndarray | None = None):
        """(region, d2, idx, r): the kernel-weighted histogram r of the state's region (a new
        region when `region` does not cover the kernel's box), idx its pixels."""
        box = ellipse_box(center, cov, self.kernel_sigmas, frame.shape)
        if not region.contains(box, frame.shape):
            region = _Region(self.fx, frame, box, region.step)
            d2 = None
        if d2 is None:
            d2 = region.mahalanobis2(center, cov)
        idx = np.flatnonzero(d2 < self.kernel_sigmas ** 2)
        kern = np.exp(np.float32(-0.5) * d2[idx]).astype(np.float64)
        return region, d2, idx, histogram(region.bins[idx], kern, self.fx.n_bins)

    def _finish(self, region: _Region, center: np.ndarray, cov: np.ndarray, iterations: int,
                lost: bool, frame: np.ndarray, d2: np.ndarray | None = None) -> TrackState:
        """Score (Bhattacharyya) and the step-2 weight image of the final region."""
        region, d2, idx, r = self._region_hist(region, center, cov, frame, d2)
        box = ellipse_box(center, cov, self.kernel_sigmas, frame.shape)
        score = bhattacharyya(self.model_, r)
        wbin = np.sqrt(np.divide(self.model_, r, out=np.zeros_like(r), where=r > 0))
        em_center = np.asarray(center, np.float64).copy()
        seg_c = None
        if self.center_estimate == "segment" and idx.size \
                and self.segment_fpr_ <= self.segment_max_fpr:
            seg_c = self._segment_center(region, center, cov, frame)
            if seg_c is not None:
                center = seg_c
        if self.center_estimate in ("weights", "segment") and seg_c is None and idx.size:
            # centroid of the weight image inside the region (no kernel: the kernel-weighted
            # fixed point is the mode, biased toward the dense palm and away from fingers)
            sidx = idx
            if self.center_estimate == "weights" and self.segment_sigmas != self.kernel_sigmas:
                sidx = np.flatnonzero(d2 < self.segment_sigmas ** 2)
            # the per-pixel rule depends on the bin only: decide it per bin, look it up per pixel
            seg_bin = ((wbin >= self.segment_threshold)
                       | (self.hand_prob_ >= self.segment_prob)).astype(np.float64)
            wi = seg_bin[region.bins[sidx]]
            ws = wi.sum()
            if ws > 0:
                xs, ys = region.coords(sidx)
                center = np.array([wi @ xs / ws, wi @ ys / ws])
        weights = region.full_res(wbin.astype(np.float32), box)
        return TrackState(center=np.asarray(center, np.float64).copy(),
                          cov=np.asarray(cov, np.float64).copy(), weights=weights, region=box,
                          iterations=int(iterations), score=score, lost=lost,
                          em_center=em_center)

    def _segment_center(self, region: _Region, center: np.ndarray, cov: np.ndarray,
                        frame: np.ndarray) -> np.ndarray | None:
        """Centroid of the hand segment around the EM state (`center_estimate="segment"`).

        The truth a user wants is the centroid of the whole hand, fingers and thumb included;
        they reach past the kernel's 2.5-sigma cut (on the studio hands a perfectly
        classified segment cut there is still 1.3-2.8 px off), so the segment is looked for in
        a wider window (`segment_sigmas`, 3.5) and bounded by connectivity instead: pixels
        whose hand posterior P(hand | bin) (`hand_prob_`), averaged over their 3x3
        neighbourhood, is at least `segment_pooled`, or whose own posterior is at least
        `segment_prob`, in the 8-connected components that reach the ellipse's 1-sigma
        core. Pooling separates skin from the skin-hued wood, whose grain scatters its pixels
        over many bins (per pixel: 48-77 % of hand pixels at P >= 0.9 on the studio
        recordings; pooled >= 0.7: 83-87 %, with 1-4 % of the background); connectivity
        drops the wood's isolated skin-like streaks. None when nothing qualifies."""
        box = ellipse_box(center, cov, self.segment_sigmas, frame.shape)
        if not region.contains(box, frame.shape):
            region = _Region(self.fx, frame, box, region.step)
        bins, gx, gy = region.sub(box)
        a, b, c = _inv2(cov)
        dx = gx - np.float32(center[0])
        dy = gy - np.float32(center[1])
        d2 = (np.float32(a) * dx * dx)[None, :] + (np.float32(c) * dy * dy)[:, None] \
            + np.multiply.outer(dy * np.float32(2 * b), dx)
        seg = self._hand_segment(bins) & (d2 < self.segment_sigmas ** 2)
        n, labels = cv2.connectedComponents(seg.astype(np.uint8), connectivity=8)
        if n <= 1:
            return None
        hits = np.bincount(labels[(d2 < 1.0) & seg], minlength=n)
        hits[0] = 0
        if hits.max() <= 0:
            return None
        keep = hits > 0
        ys, xs = np.nonzero(keep[labels])
        return np.array([gx[xs].mean(), gy[ys].mean()], np.float64)

    def _refine_palm(self, frame: np.ndarray, region: _Region, center: np.ndarray,
                     cov: np.ndarray, iterations: int, frame_ref: np.ndarray
                     ) -> TrackState | None:
        """Re-centre on the hand part of the skin blob under the EM ellipse (center, cov)
        (palm = largest inscribed circle, forearm cut at the wrist; `skin.hand_in_blob`).
        None -- keep the EM state -- when skin covers most of the surroundings (a skin-hued
        table), where blobs mean nothing, or no blob qualifies. `region` (EM's bin image) is
        reused for the refined state's histogram when it covers it on the same grid."""
        from demograsp.tracking.skin import hand_pixels_in_blob, skin_mask
        box = ellipse_box(center, cov, self.kernel_sigmas, frame.shape, margin=2.0)
        x0, y0, x1, y1 = box
        # on the tracker's sampling grid (every step-th pixel for a large, near hand)
        step = self._step(cov)
        skin = skin_mask(subsample(frame, box, step))
        skin = cv2.morphologyEx(skin.astype(np.uint8), cv2.MORPH_OPEN,
                                np.ones((3, 3), np.uint8))
        if cv2.countNonZero(skin) / skin.size > self.max_skin_fraction:
            return None
        n, labels = cv2.connectedComponents(skin, connectivity=8)
        if n <= 1:
            return None
        local_c = (center - np.array([x0, y0])) / step
        local_v = cov / step ** 2
        # blob pixels inside the 2-sigma ellipse, looked for in that ellipse's box only
        b2 = ellipse_box(local_c, local_v, 2.0, labels.shape)
        sub = _Region(None, None, b2)
        in2 = (sub.mahalanobis2(local_c, local_v) < 4.0).reshape(b2[3] - b2[1], b2[2] - b2[0])
        overlap = np.bincount(labels[b2[1]:b2[3], b2[0]:b2[2]][in2], minlength=n)[1:]
        if overlap.max() <= 0:
            return None
        blob = labels == int(np.argmax(overlap)) + 1
        found = hand_pixels_in_blob(blob)
        if found is None:
            return None
        if found[0].size < 3:
            return None
        c, v = _fast_moments(found[0], found[1])
        c = c * step + np.array([x0, y0])
        v = self._clamp_cov(v * step ** 2, frame_ref)
        step = self._step(v)
        fbox = ellipse_box(c, v, self.kernel_sigmas, frame.shape)
        if region.step != step or not region.contains(fbox, frame.shape):
            region = _Region(self.fx, frame, fbox, step)
        return self._finish(region, c, v, iterations, lost=False, frame=frame)

    # ------------------------------------------------------------------ re-acquisition
    def _search(self, frame: np.ndarray, prev: TrackState) -> TrackState:
        """While lost: seed EM at the last position and at peaks of the model's weight image."""
        best = self._track(frame, prev.center, self.ref_cov_, self.ref_cov_)
        if best.score < self.reacquire_threshold and self.reacquire:
            for c in self.candidates(frame, exclude=prev.center):
                st = self._track(frame, c, self.ref_cov_, self.ref_cov_)
                if st.score > best.score:
                    best = st
        if best.score >= self.reacquire_threshold:
            best.lost = False
            self.velocity_ = np.zeros(2)
            return best
        return TrackState(center=prev.center.copy(), cov=prev.cov.copy(), weights=best.weights,
                          region=best.region, iterations=best.iterations, score=best.score,
                          lost=True, em_center=prev.em_center)

    def relocate(self, frame_bgr: np.ndarray, center: np.ndarray, commit: bool = False
                 ) -> TrackState:
        """EM from `center` with the start ellipse and the existing model (no new model): a
        candidate position for re-acquisition by a caller that knows more (the stereo tracker
        checks both views together). `commit` makes it the current state."""
        if self.model_ is None or self.ref_cov_ is None:
            raise RuntimeError("call start() before relocate()")
        frame_bgr = self._check_frame(frame_bgr)
        st = self._track(frame_bgr, np.asarray(center, float), self.ref_cov_, self.ref_cov_)
        st.lost = st.score < self.lost_threshold
        if commit:
            self.accept(st)
        return st

    def accept(self, st: TrackState) -> None:
        """Make `st` (from `relocate`) the current state, not lost, motion reset."""
        st.lost = False
        self.state_ = st
        self.velocity_ = np.zeros(2)

    def weight_image(self, frame_bgr: np.ndarray) -> np.ndarray:
        """Step-2 weights sqrt(o_b / f_b) with the whole frame as region (float32, H x W)."""
        bins = self.fx.frame_bins(frame_bgr)
        f = histogram(bins, None, self.fx.n_bins)
        wbin = np.zeros_like(f)
        pos = f > 0
        wbin[pos] = np.sqrt(self.model_[pos] / f[pos])
        return wbin.astype(np.float32)[bins]

    def candidates(self, frame_bgr: np.ndarray, exclude: np.ndarray | None = None) -> list[np.ndarray]:
        """Up to `n_candidates` centres: peaks of the skin-masked weight image smoothed with
        the target's kernel (non-maximum suppression by the target's size)."""
        from demograsp.tracking.skin import skin_mask
        w = self.weight_image(frame_bgr) * skin_mask(frame_bgr)
        sx, sy = np.sqrt(np.diag(self.ref_cov_))
        dens = cv2.GaussianBlur(w, (0, 0), sigmaX=max(sx, 1.0), sigmaY=max(sy, 1.0))
        out: list[np.ndarray] = []
        rx, ry = int(np.ceil(2 * sx)), int(np.ceil(2 * sy))
        H, W = dens.shape
        if exclude is not None:
            ex, ey = int(exclude[0]), int(exclude[1])
            dens[max(ey - ry, 0):ey + ry + 1, max(ex - rx, 0):ex + rx + 1] = 0
        for _ in range(self.n_candidates):
            iy, ix = np.unravel_index(int(np.argmax(dens)), dens.shape)
            if dens[iy, ix] <= 0:
                break
            out.append(np.array([float(ix), float(iy)]))
            dens[max(iy - ry, 0):iy + ry + 1, max(ix - rx, 0):ix + rx + 1] = 0
        return out

    def _step(self, cov: np.ndarray) -> int:
        """Pixel sampling step: the kernel's ellipse (pi k^2 sqrt(det V) pixels) sampled with
        about `pixel_budget` pixels at most (`refine_pixel_budget` while the palm refinement
        places the result and EM only follows the motion), so a near, large hand costs what
        a small one does; 1 (every pixel) for targets within budget."""
        budget = self.pixel_budget
        if self._refining and self.refine_pixel_budget:
            budget = min(budget, self.refine_pixel_budget) if budget else self.refine_pixel_budget
        if not budget:
            return 1
        n = np.pi * self.kernel_sigmas ** 2 * np.sqrt(max(_det2(cov), 1e-12))
        return max(1, int(np.ceil(np.sqrt(n / budget) - 1e-9)))

    # ------------------------------------------------------------------ guards
    def _sane_cov(self, cov: np.ndarray) -> np.ndarray:
        """Symmetrised, eigenvalues clamped to min sigma and max aspect (scalar closed form)."""
        (xx, xy), (yx, yy) = cov.tolist() if isinstance(cov, np.ndarray) else cov
        l1, l2, vx, vy = _eig2f(0.5 * (xx + xx), 0.5 * (xy + yx), 0.5 * (yy + yy))
        l2 = max(l2, self.min_sigma ** 2)
        l1 = max(l1, self.min_sigma ** 2, l2 / self.max_aspect ** 2)
        # l2 v v^T + l1 (I - v v^T), element by element
        vxx, vxy, vyy = vx * vx, vx * vy, vy * vy
        oxy = l2 * vxy + l1 * (0.0 - vxy)
        return np.array([[l2 * vxx + l1 * (1.0 - vxx), oxy], [oxy, l2 * vyy + l1 * (1.0 - vyy)]])

    def _clamp_cov(self, cov: np.ndarray, frame_ref: np.ndarray) -> np.ndarray:
        """Guard collapse and blow-up: min sigma, max aspect, area vs the initial ellipse and
        vs the previous frame's."""
        cov = self._sane_cov(cov)
        area = math.sqrt(_det2(cov))
        prev_area = math.sqrt(_det2(frame_ref))
        lo = max(self.scale_range[0] * self.ref_area_, prev_area / self.max_frame_growth)
        hi = min(self.scale_range[1] * self.ref_area_, prev_area * self.max_frame_growth)
        if lo > hi:
            lo = hi = min(max(area, lo), hi)
        target = min(max(area, lo), hi)
        if target != area:
            cov = cov * (target / area)
        return cov

    @staticmethod
    def _check_frame(frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"expected a BGR uint8 frame (H, W, 3), got {frame.shape} "
                             f"{frame.dtype}")
        return np.ascontiguousarray(frame)


def box_to_ellipse(box: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(x, y, w, h) -> centre and covariance of the uniform ellipse inscribed in the box."""
    x, y, w, h = (float(v) for v in box)
    if w <= 0 or h <= 0:
        raise ConfigError(f"init box needs positive width and height, got {box}")
    return np.array([x + w / 2, y + h / 2]), np.diag([(w / 4) ** 2, (h / 4) ** 2])


def track_sequence(frames, features: str = "color+texture",
                   init_box: tuple[float, float, float, float] | None = None,
                   init_frames: int = 5, **tracker_kw):
    """Track a stream of BGR frames; yields one `TrackState` (or None before the hand is found)
    per frame, in order. Without `init_box` the hand is found by skin detection
    (`skin.find_hand`) using motion over the next `init_frames` frames."""
    from collections import deque

    from demograsp.tracking.skin import find_hand

    tracker = EMShiftTracker(features=features, **tracker_kw)
    started = False
    window: deque = deque()

    def step(frame: np.ndarray, look: list[np.ndarray]):
        nonlocal started
        if started:
            return tracker.update(frame)
        if init_box is not None:
            c, v = box_to_ellipse(init_box)
            started = True
            return tracker.start(frame, center=c, cov=v)
        det = find_hand(look[::-1])          # detect in `frame` (the last of the reversed list)
        if det is None:
            return None
        started = True
        return tracker.start(frame, mask=det.mask)

    for f in frames:
        window.append(f)
        if len(window) >= init_frames:
            yield step(window[0], list(window))
            window.popleft()
    while window:
        yield step(window[0], list(window))
        window.popleft()
