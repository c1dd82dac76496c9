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
- `track_recording(path)` (`tracking.offline`): the whole recording -> `HandTrack`. Both
  views are tracked first, then the filter runs over the recorded centres (`filter_centres`:
  pixel noise measured from the data, RTS backward smoothing since the future is known
  offline); `HandTrack.write_csv` gives `frame,t,x,y,z,confidence,lost_left,lost_right,lx,ly,
  rx,ry` (robot frame, metres).

The parts live in their own modules and stay importable from here: `tracking.stereo_match`
(epipolar geometry, NCC matching, semi-global matching of a region), `tracking.segment` (the
dense hand points, the hand segment and its principal frame), `tracking.offset_model` (the
segment cloud's descriptors and the learned palm-offset corrections) and `tracking.offline`
(whole recordings, `HandTrack`, the recording's tracking hints).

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
fitted on calibration recordings (`synth.studio`: a kNN one, from 102 recordings, where the
cloud is like the calibration clouds, else a linear one) and the offset allowed to turn at
`HAND_OFFSET_RATE` (0.30 m/s), the held-out 640 median is 0.73 cm (0.77 at 0.075 m/s, 0.87 with
the linear correction alone).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demograsp.geometry.camera import StereoCamera
from demograsp.geometry.transforms import apply_transform
from demograsp.tracking.emshift import EMShiftTracker, TrackState
from demograsp.tracking.filter import ParticleFilter3D, estimate_pixel_noise
from demograsp.tracking.offset_model import (CLOUD_DESCRIPTORS, HAND_AXES_RATIO,  # noqa: F401
                                              PACKAGE_MODEL_PREFIX, KnnOffset, cloud_descriptors,
                                              curl_shortening, knn_offset_model,
                                              linear_offset_clip, linear_offset_model)
from demograsp.tracking.segment import (SEGMENT_ABOVE_TABLE, SEGMENT_CONNECT,  # noqa: F401
                                         SEGMENT_POSTERIOR, SEGMENT_RADIUS, SEGMENT_SIGMAS,
                                         _dense_step, _near_hand_3d, background_gain,
                                         dense_hand_points, frame_offset, hand_centroid_3d,
                                         hand_posterior_image, largest_component,
                                         principal_frame, segment_hand_point)
from demograsp.tracking.skin import find_hand
from demograsp.tracking.stereo_match import (SGBM_MODE, epipolar_box,  # noqa: F401
                                              epipolar_distance, fundamental_matrix,
                                              is_rectified, match_region, match_right,
                                              region_disparity)

# the whole-recording part lives in `tracking.offline`; these names stay importable from here
_OFFLINE = ("CSV_COLUMNS", "HandTrack", "OCCLUSION_ADMIT", "OCCLUSION_LATERAL",
            "OCCLUSION_POWER", "OCCLUSION_RATIO", "OCCLUSION_SPAN", "OFFLINE_PARTICLES",
            "carry_pair_offset", "estimate_offset", "filter_centres", "has_segment_cloud",
            "hint_tracker_kwargs", "occlusion_depth_scale", "relative_scores", "stuck_since",
            "track_recording", "tracking_hints", "_track_back", "_truth_ellipses")


def __getattr__(name: str):
    """`track_recording`, `HandTrack` and the rest of `tracking.offline`, imported on first use
    (that module imports this one)."""
    if name in _OFFLINE:
        from demograsp.tracking import offline

        return getattr(offline, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# how fast (m/s) the per-frame `hand_offset` vector may turn (`StereoHandTracker`): the cloud's
# axes can swap from one frame to the next, but the learned correction must follow the hand
# opening and closing (development bottle50 640, frames 289-294: 5 cm more depth within 6
# frames). Chosen on the 46 development recordings (3 filter seeds; 0.075 / 0.15 / 0.30 m/s):
# frames > 5 cm 21.7 / 18.3 / 15.0, mean filtered RMSE 0.920 / 0.891 / 0.878 cm (bottles 50-59
# 1.151 / 1.068 / 1.033), filtered above raw on 3 / 2 / 0 recordings. 0.075 dated from before
# the learned corrections.
HAND_OFFSET_RATE = 0.30
# farther than this (degrees) from `hand_offset_ref` the per-frame offset is not believed
HAND_OFFSET_MAX_DEG = 45.0
# the hand-model fit (`palm_fit`) runs every this many frames, the shift it found kept between
# (the studio asks for 3 at 640x480: `synth.studio.PALM_FIT_HINTS`)
PALM_FIT_EVERY = 1


def static_sigma(shape: tuple[int, ...]) -> float:
    """The static-track detector's scale in px for an image of `shape` (H, W, ...): its motion
    blur sigma (2.5 % of the shorter side), which also sets how far is "far" from the track."""
    return max(2.0, 0.025 * min(int(shape[0]), int(shape[1])))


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
    dense segment has shrunk (`occlusion_depth_scale`: below 0.6 of the median of recent
    frames not much shrunk themselves; a running median when this was measured), variance
    along the ray x (0.6 / q)^4; ratio / power 0.6/4, 0.7/4, 0.6/8 -> calibration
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
                 hand_offset_knn: KnnOffset | str | Path | None = None, rescue: bool = True,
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
