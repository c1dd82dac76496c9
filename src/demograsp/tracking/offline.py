"""Whole recordings (`demograsp track`): both views tracked with `StereoHandTracker`, then the
3D particle filter run over the recorded centres, RTS-smoothed since the future is known offline
(`filter_centres`) -> `HandTrack`, whose CSV is
`frame,t,x,y,z,confidence,lost_left,lost_right,lx,ly,rx,ry` (robot frame, metres); the
recording's own tracking hints (`tracking_hints`: workspace, pairing, palm offset and its
learned corrections). Paper §IV-A, last paragraph; SPEC §3.
"""

from __future__ import annotations

import sys
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from demograsp.errors import RecordingError
from demograsp.geometry.camera import StereoCamera
from demograsp.geometry.transforms import apply_transform
from demograsp.tracking.filter import (ParticleFilter3D, estimate_pixel_noise,
                                        estimate_point_noise, rts_smooth)
from demograsp.tracking.offset_model import (PACKAGE_MODEL_PREFIX, knn_offset_model,
                                              linear_offset_clip, linear_offset_model)
from demograsp.tracking.stereo import StereoHandTracker, StereoState, static_sigma
from demograsp.tracking.stereo_match import is_rectified


CSV_COLUMNS = ("frame", "t", "x", "y", "z", "confidence", "lost_left", "lost_right",
               "lx", "ly", "rx", "ry")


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
    dense_points: np.ndarray | None = None    # (N,) dense points behind the hand point
    #                                           (0: no dense pair; None: not measured)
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
# how far back (frames) the occlusion reference reaches (`occlusion_depth_scale`)
OCCLUSION_SPAN = 150
# counts at least this fraction of the reference enter it (`occlusion_depth_scale`)
OCCLUSION_ADMIT = 0.5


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
                          power: float = OCCLUSION_POWER, window: int = 50,
                          span: int = OCCLUSION_SPAN, admit: float = OCCLUSION_ADMIT,
                          reference: str = "admitted", min_count: int = 5) -> np.ndarray:
    """Per-frame factor (>= 1) on the measurement's depth variance from the dense point count.

    `points` (T,): how many dense points each frame's hand point came from (0 = none);
    `valid` (T,) the frames where both views track. A frame whose count q falls below `ratio`
    times its reference count gets (ratio / q)^`power` (q as that fraction), else 1. Why
    (studio bottle recordings, per frame): while the hand reaches behind the bottle its
    segment shrinks (840 -> 124 points on bottle3 640) and the visible part's 3D centre is off
    by 4-8 cm, mostly along the viewing ray, while the 2D centres are only a few px off; so
    the filter keeps the views' rays there and takes the depth from its motion model. A
    measurement weight by point count for all three axes had not helped (pixel noise model:
    bottle3 640 1.97 -> 1.94, book13 320 1.22 -> 1.30).

    The reference (`reference="admitted"`, shipped) is the median count of the last `window`
    valid frames, among the `span` frames before, whose own q was at least `admit` (fewer
    than `min_count` such frames: no reference, factor 1). The median of the last `window`
    valid frames whatever their count (`reference="trailing"`, before: admit 0, span =
    `window`) took a long occlusion's shrunk counts in and stopped flagging it half-way:
    studio bottle52 640, hand behind the bottle in frames 257-305 (1000 -> 75-600 points),
    frames 274-305 (raw 4-8 cm off) got factor 1. Frames between `admit` and `ratio` still
    enter, so a slow real change of the segment (the hand turning, moving away) is followed:
    with `admit` = `ratio` bottle32 320 frames 80-105 (counts 600-670 after 1200, raw 0.2-2
    cm) were flagged and its RMSE rose. Development recordings (46: seeds 30-35 box / bottle
    / book at both sizes, bottles 50-59 at 640), frames > 5 cm, filter seeds 0-2 / 3-5:
    trailing 15.0 / 13.7, admit 0.5 (shipped) 11.7 / 13.0, admit 0.6 12.3 / 11.7, 0.4 16.7 /
    -; median RMSE seeds 30-35 at 640 0.666 -> 0.666 cm, at 320 0.930 -> 0.916 cm, bottles
    50-59 mean 1.033 -> 1.033 cm; recordings better / worse by > 0.02 cm 1 / 0 and 3 / 1
    (admit 0.6: 0 / 2, 1 / 2; `span` 75 / 300 with admit 0.6: 15.0 / 12.3). Held out once
    (`bench_stereo.py --more-seeds 20-25`, 36 recordings): at 320 frames > 5 cm 6.3 -> 4.3
    (bottle3 1.40 -> 1.25 cm), at 640 unchanged (0.7; median 0.732 cm; box25 0.456 -> 0.484
    the one worse). A long real change (the level itself dropping by half) is followed after
    `span` frames."""
    if reference == "trailing":            # every frame admitted, reaching `window` back
        admit, span = 0.0, window
    elif reference != "admitted":
        raise ValueError(f"occlusion_depth_scale: reference must be 'admitted' or 'trailing', "
                         f"got {reference!r}")
    if not (int(window) >= 1 and int(span) >= 1):
        raise ValueError(f"occlusion_depth_scale: window and span must be >= 1 frame, got "
                         f"{window!r} and {span!r}")
    n = np.asarray(points, float)
    ok = np.asarray(valid, bool) & (n > 0)
    out = np.ones(len(n))
    kept: deque = deque()                  # admitted valid frames, oldest first
    for i in np.flatnonzero(ok):           # per frame (the reference depends on the flags)
        while kept and kept[0] < i - span:
            kept.popleft()
        if len(kept) >= min_count:
            q = n[i] / np.median(n[list(kept)])
            if q < ratio:
                out[i] = (ratio / q) ** power
                if q < admit:
                    continue
        kept.append(i)
        if len(kept) > window:
            kept.popleft()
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
                     depth_scale=dscale, dense_points=dense_n,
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
    f = rec.truth().frames
    need = [f"{v}_{k}" for v in "lr" for k in ("mx", "my", "cov_xx", "cov_xy", "cov_yy")]
    missing = [k for k in need if k not in f]
    if missing:
        raise RecordingError(f"truth/frames.csv lacks {', '.join(missing)} (needed by "
                             "init='truth')", rec.path)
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
