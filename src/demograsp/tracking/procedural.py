"""Procedural test imagery for the tracker: a shaded skin-coloured hand blob over skin-hued wood.

The paper's hard case (Fig. 4): a wooden table whose colour resembles skin. The wood here has
oriented grain lines (real wood does; camera-scale skin is smooth), so colour alone cannot
separate hand from table but colour + LBP texture can. Used by tests, the benchmark and the
figures when no studio recording is at hand; every random choice comes from `seed`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SKIN_BGR = (140, 170, 220)          # light skin, hue ~ 7 (OpenCV), saturation ~ 93
TAN_SKIN_BGR = (122, 159, 215)      # hue 12, saturation 110: the wood's own colour bins


def wood_texture(height: int, width: int, rng: np.random.Generator, ring_period: float = 23.0,
                 angle_deg: float = 8.0) -> np.ndarray:
    """Skin-hued wood (uint8 BGR): hue ~13, saturation ~115 (skin's bins), warped dark growth
    rings and fine streaks along the grain -- the oriented texture LBP sees and skin lacks."""
    import cv2

    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    a = np.radians(angle_deg)
    u = -xx * np.sin(a) + yy * np.cos(a)
    ph = rng.uniform(0, 2 * np.pi, 2)
    v = xx * np.cos(a) + yy * np.sin(a)
    warp = 14.0 * np.sin(2 * np.pi * v / 260.0 + ph[0]) + 4.0 * np.sin(2 * np.pi * v / 71.0 + ph[1])
    lines = (0.5 + 0.5 * np.sin(2 * np.pi * (u + warp) / ring_period)) ** 6
    g = rng.standard_normal((height + 64, width + 64)).astype(np.float32)
    streak = cv2.GaussianBlur(g, (0, 0), sigmaX=6.0, sigmaY=0.7)
    rot = cv2.getRotationMatrix2D(((width + 64) / 2, (height + 64) / 2), -angle_deg, 1.0)
    streak = cv2.warpAffine(streak, rot, (width + 64, height + 64))[32:32 + height, 32:32 + width]
    streak /= np.abs(streak).max() + 1e-6
    blotch = np.sin(2 * np.pi * (xx / 230.0 + yy / 310.0) + ph[0])
    hue = 13.0 + 2.0 * blotch + 2.0 * lines
    sat = 112.0 + 25.0 * lines + 10.0 * blotch + 10.0 * streak
    val = 200.0 - 70.0 * lines - 25.0 * streak + 10.0 * blotch
    hsv = np.stack([np.clip(hue, 0, 179), np.clip(sat, 0, 255), np.clip(val, 0, 255)], -1)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2BGR)


def grey_background(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """A plain grey wall with a gentle gradient (the easy case)."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    g = 120 + 20 * (xx / width) + 10 * (yy / height)
    return np.repeat(np.clip(g, 0, 255)[..., None], 3, 2).astype(np.uint8)


def render_hand(background: np.ndarray, center: tuple[float, float], axes: tuple[float, float],
                angle_deg: float, skin_bgr=SKIN_BGR) -> tuple[np.ndarray, np.ndarray]:
    """Paint a smoothly shaded skin ellipse (anti-aliased) onto a copy of `background`.

    Returns (frame uint8, mask bool of pixels at least half covered).
    """
    H, W = background.shape[:2]
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    a = np.radians(angle_deg)
    dx, dy = xx - center[0], yy - center[1]
    u = (dx * np.cos(a) + dy * np.sin(a)) / axes[0]
    v = (-dx * np.sin(a) + dy * np.cos(a)) / axes[1]
    rho = np.sqrt(u * u + v * v)
    edge = np.clip((1.0 - rho) * min(axes) + 0.5, 0.0, 1.0)       # ~1 px anti-aliased rim
    shade = 1.05 - 0.22 * np.clip(rho, 0, 1) ** 2 + 0.06 * np.clip(u, -1, 1)
    skin = np.asarray(skin_bgr, np.float32) * shade[..., None]
    out = background.astype(np.float32) * (1 - edge[..., None]) + skin * edge[..., None]
    return np.clip(out, 0, 255).astype(np.uint8), edge >= 0.5


@dataclass
class Sequence:
    """Frames and their truth: mask centroid `center` (n, 2), mask covariance `cov` (n, 2, 2),
    `visible` (n,) whether the hand is in the frame."""

    frames: list[np.ndarray]
    center: np.ndarray
    cov: np.ndarray
    visible: np.ndarray
    masks: list[np.ndarray]


def make_sequence(n_frames: int = 60, size: tuple[int, int] = (640, 480), seed: int = 0,
                  background: str = "wood", axes: tuple[float, float] | None = None,
                  speed: float = 4.0, noise: float = 2.0,
                  absent: tuple[int, int] | None = None, skin_bgr=SKIN_BGR) -> Sequence:
    """A moving, slowly turning hand blob. `absent=(a, b)`: frames a..b-1 have no hand."""
    rng = np.random.default_rng(seed)
    W, H = size
    bg = wood_texture(H, W, rng) if background == "wood" else grey_background(H, W, rng)
    if axes is None:
        axes = (float(rng.uniform(22, 34)), float(rng.uniform(30, 44)))
    c0 = np.array([rng.uniform(0.35, 0.65) * W, rng.uniform(0.35, 0.65) * H])
    amp = np.array([0.22 * W, 0.18 * H])
    per = rng.uniform(90, 150, 2)
    ph = rng.uniform(0, 2 * np.pi, 2)
    # scale the path so the peak speed is about `speed` px/frame
    peak = np.hypot(*(2 * np.pi * amp / per))
    amp = amp * speed / peak
    ang0 = rng.uniform(-30, 30)
    frames, centers, covs, vis, masks = [], [], [], [], []
    for t in range(n_frames):
        c = c0 + amp * np.sin(2 * np.pi * t / per + ph)
        ang = ang0 + 10 * np.sin(2 * np.pi * t / 200.0)
        if absent is not None and absent[0] <= t < absent[1]:
            img, m = bg.copy(), np.zeros((H, W), bool)
        else:
            img, m = render_hand(bg, (float(c[0]), float(c[1])), axes, ang, skin_bgr)
        if noise > 0:
            img = np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
        frames.append(img)
        masks.append(m)
        vis.append(bool(m.any()))
        if m.any():
            ys, xs = np.nonzero(m)
            p = np.stack([xs, ys], 1).astype(np.float64)
            centers.append(p.mean(0))
            d = p - p.mean(0)
            covs.append(d.T @ d / len(p))
        else:
            centers.append(np.full(2, np.nan))
            covs.append(np.full((2, 2), np.nan))
    return Sequence(frames, np.array(centers), np.array(covs), np.array(vis), masks)
