"""The demonstration studio: render a complete studio recording (stereo video, speech, truth).

Why: every later stage is scored against exact ground truth, and no public recording has
stereo video of a person grasping with 3D truth (issue 2). `render_recording` plans the
demonstrations (`motion.plan_timeline`), composes the speech track (`synth.audio`), poses the
demonstrator in the MuJoCo world (`world`, `body`), renders both views and the hand's
segmentation mask per frame, and writes everything with `RecordingWriter` (atomic).

Truth per frame: palm centre in the robot frame and both camera frames, its projection into
each image, the hand mask's area, centroid and covariance per view, visibility, demo index,
phase, grasp type and aperture. See docs/formats/studio.md.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from demograsp import scene
from demograsp.errors import DemograspError
from demograsp.geometry.transforms import apply_transform, invert_transform
from demograsp.io import write_csv
from demograsp.recording import AUDIO_RATE, RecordingWriter, Truth
from demograsp.synth import world as world_mod
from demograsp.synth.motion import Timeline, plan_timeline

os.environ.setdefault("MUJOCO_GL", "egl")


# ----------------------------------------------------------------------------- randomness
def sample_appearance(rng: np.random.Generator, skin_tone=None, sleeve=None
                      ) -> world_mod.Appearance:
    """Skin, sleeve and lighting for one recording (named or 'r,g,b' colours override)."""
    skin = world_mod.parse_color(skin_tone, world_mod.SKIN_TONES, "skin tone")
    if skin is None:
        names = list(world_mod.SKIN_TONES)
        skin = world_mod.SKIN_TONES[names[int(rng.integers(len(names)))]]
        skin = tuple(np.clip(np.asarray(skin) * rng.uniform(0.95, 1.05, 3), 0, 1))
    sl = world_mod.parse_color(sleeve, world_mod.SLEEVES, "sleeve colour")
    if sl is None:
        names = list(world_mod.SLEEVES)
        sl = world_mod.SLEEVES[names[int(rng.integers(len(names)))]]
    warm = rng.uniform(-0.06, 0.06)
    light_rgb = tuple(np.clip([1.0 + warm, 1.0, 1.0 - warm], 0, 1.1))
    return world_mod.Appearance(
        skin_rgb=tuple(float(v) for v in skin), sleeve_rgb=tuple(float(v) for v in sl),
        light_diffuse=float(rng.uniform(0.5, 0.8)), light_rgb=light_rgb,
        ambient=float(rng.uniform(0.22, 0.36)),
        light_dir=(float(rng.uniform(-0.3, 0.5)), float(rng.uniform(-0.4, 0.4)), -1.0))


_BOUND_R = {"bottle": 0.04, "box": 0.055, "book": 0.095}


def sample_placement(rng: np.random.Generator, jitter: float = 1.0
                     ) -> dict[str, tuple[float, float, float, float]]:
    """Poses (x, y, z, yaw) of all three objects near their defaults, not overlapping
    (bounding circles), rejection-sampled from `rng`."""
    names = list(scene.OBJECTS)
    for _ in range(500):
        poses = {}
        for n in names:
            x0, y0 = scene.OBJECTS[n].default_xy
            poses[n] = (x0 + jitter * rng.uniform(-0.05, 0.05),
                        y0 + jitter * rng.uniform(-0.025, 0.025), scene.TABLE_TOP_Z,
                        float(rng.uniform(-0.35, 0.35) if n != "bottle"
                              else rng.uniform(-np.pi, np.pi)))
        ok = all(np.hypot(poses[a][0] - poses[b][0], poses[a][1] - poses[b][1])
                 > _BOUND_R[a] + _BOUND_R[b] - 0.01
                 for i, a in enumerate(names) for b in names[i + 1:])
        if ok:
            return poses
    return {n: (*scene.OBJECTS[n].default_xy, scene.TABLE_TOP_Z, 0.0) for n in names}


# ----------------------------------------------------------------------------- renderer
class StudioRenderer:
    """The MuJoCo model + offscreen renderer of one recording: `render(palm, R, posture)`
    returns both RGB views (BGR uint8) and both hand masks (bool)."""

    def __init__(self, poses, cameras: world_mod.StudioCameras, look: world_mod.Appearance):
        import mujoco

        from demograsp.synth.body import DemonstratorPoser

        self.mujoco = mujoco
        xml, files = world_mod.world_mjcf(poses, cameras, look)
        self.model = mujoco.MjModel.from_xml_string(xml, files)
        self.data = mujoco.MjData(self.model)
        w, h = cameras.size
        self.renderer = mujoco.Renderer(self.model, h, w)
        self.poser = DemonstratorPoser(self.model)
        lut = np.zeros(self.model.ngeom + 1, bool)
        lut[self.poser.hand_geoms + 1] = True
        self.hand_lut = lut
        self.cam_ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, c)
                        for c in ("left", "right")]

    def _views(self, segmentation: bool) -> list[np.ndarray]:
        """RGB (H, W, 3) uint8 per camera, or with `segmentation` the (H, W) int32 geom id
        per pixel (-1 = background or a non-geom)."""
        r = self.renderer
        r.disable_segmentation_rendering()
        out = []
        for cid in self.cam_ids:
            r.update_scene(self.data, camera=cid)
            out.append(self._segment() if segmentation else r.render().copy())
        return out

    def _segment(self) -> np.ndarray:
        """Segmentation render decoded straight to geom ids (MuJoCo's own Renderer decodes
        all three colour channels and remaps through Python objects: ~2x slower here)."""
        mj, r = self.mujoco, self.renderer
        sc = r.scene
        flags = sc.flags.copy()
        try:
            sc.flags[mj.mjtRndFlag.mjRND_SEGMENT] = True
            sc.flags[mj.mjtRndFlag.mjRND_IDCOLOR] = True
            if r._gl_context:
                r._gl_context.make_current()
            mj.mjr_render(r._rect, sc, r._mjr_context)
            buf = np.empty((r.height, r.width, 3), np.uint8)
            mj.mjr_readPixels(buf, None, r._rect, r._mjr_context)
        finally:
            sc.flags[:] = flags
        n = sc.ngeom
        segid = buf[::-1, :, 0].astype(np.int32)
        if n >= 255:
            segid += buf[::-1, :, 1].astype(np.int32) << 8
        lut = np.full(max(n, 256) + 1, -1, np.int32)
        geoms = sc.geoms
        for k in range(n):
            g = geoms[k]
            if g.segid != -1 and g.objtype == int(mj.mjtObj.mjOBJ_GEOM):
                lut[g.segid + 1] = g.objid
        return lut[segid]

    def render(self, palm: np.ndarray, R: np.ndarray, posture: np.ndarray
               ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        self.poser.pose(self.data, palm, R, posture)
        rgb = [im[:, :, ::-1].copy() for im in self._views(False)]
        self.last_seg = self._views(True)
        masks = [self.hand_lut[s + 1] for s in self.last_seg]
        return rgb, masks

    def marker_centroids(self, p_robot: np.ndarray) -> list[tuple[float, float, int]]:
        """Render only a small marker sphere at `p_robot`: its mask centroid in each view
        (the calibration check)."""
        self.poser.place_marker(self.data, p_robot)
        out = []
        for seg in self._views(True):
            m = seg == self.poser.marker_geom
            ys, xs = np.nonzero(m)
            out.append((float(xs.mean()) if len(xs) else np.nan,
                        float(ys.mean()) if len(ys) else np.nan, int(m.sum())))
        self.poser.place_marker(self.data, np.array([0.0, 0.0, -5.0]))
        return out

    def close(self) -> None:
        self.renderer.close()


def mask_moments(mask: np.ndarray) -> tuple[float, float, float, float, float, int]:
    """Centroid (x, y), covariance (xx, xy, yy) in pixels^2 and area of a boolean mask; NaN
    moments for an empty mask."""
    ys, xs = np.nonzero(mask)
    n = len(xs)
    if n == 0:
        return (np.nan,) * 5 + (0,)  # type: ignore[return-value]
    mx, my = xs.mean(), ys.mean()
    dx, dy = xs - mx, ys - my
    return (float(mx), float(my), float((dx * dx).mean()), float((dx * dy).mean()),
            float((dy * dy).mean()), int(n))


class SensorNoise:
    """Gaussian read noise of `sigma` grey levels per pixel and channel, drawn once into a
    small bank of noise images (positive and negative parts, uint8) and picked per frame by
    the generator: saturating adds cost ~0.3 ms a frame instead of ~10 ms of fresh normals."""

    def __init__(self, shape: tuple[int, ...], sigma: float, rng: np.random.Generator,
                 bank: int = 12) -> None:
        self.sigma, self.rng = float(sigma), rng
        noise = rng.standard_normal((bank, *shape), dtype=np.float32) * self.sigma
        q = np.round(noise)
        self.pos = np.clip(q, 0, 255).astype(np.uint8)
        self.neg = np.clip(-q, 0, 255).astype(np.uint8)

    def __call__(self, img: np.ndarray) -> np.ndarray:
        if self.sigma <= 0:
            return img
        k = int(self.rng.integers(len(self.pos)))
        return cv2.subtract(cv2.add(img, self.pos[k]), self.neg[k])


# ----------------------------------------------------------------------------- recording
@dataclass
class StudioPlan:
    """Everything drawn from the seed before rendering."""

    object: str
    poses: dict
    look: world_mod.Appearance
    timeline: Timeline
    audio: np.ndarray
    words: list[dict]
    noise_sigma: float


@functools.lru_cache(maxsize=1)
def _max_word_lengths() -> tuple[tuple[str, float], ...]:
    from demograsp.synth import audio as speech_audio

    out: dict[str, float] = {}
    for (_, word), clip in speech_audio.bundled_clips().items():
        a0, a1 = speech_audio.active_bounds(np.asarray(clip, float), speech_audio.CLIP_SR)
        out[word] = max(out.get(word, 0.0), (a1 - a0) / speech_audio.CLIP_SR)
    return tuple(sorted(out.items()))


def max_word_lengths() -> dict[str, float]:
    """The longest audible duration of each bundled word (s), with the speech track's
    speaking-rate jitter (up to 8 % slower) and a margin: the planner keeps words apart and
    starts the reach only after "start" has ended."""
    return {w: 1.1 * d + 0.02 for w, d in _max_word_lengths()}


def plan_recording(object: str = "box", demos: int = 3, seed: int = 0, snr_db: float = 20.0,
                   grasp_type: str | None = None, skin_tone=None, sleeve=None) -> StudioPlan:
    """Draw placement, appearance, motion and the speech track from `seed` (no rendering)."""
    from demograsp.synth import audio as speech_audio

    scene.object_spec(object)                      # validates the name
    if grasp_type is not None and grasp_type not in scene.GRASP_TYPES:
        raise DemograspError(f"unknown grasp type {grasp_type!r}; known: "
                             f"{', '.join(scene.GRASP_TYPES)}")
    if demos < 1:
        raise DemograspError(f"--demos must be at least 1, not {demos}")
    root = np.random.default_rng(seed)
    g_place, g_look, g_motion, g_speech, g_noise = root.spawn(5)
    poses = sample_placement(g_place)
    look = sample_appearance(g_look, skin_tone, sleeve)
    tl = plan_timeline(object, poses[object], demos, g_motion, grasp_type,
                       distractors=speech_audio.distractor_words(),
                       word_len_s=max_word_lengths())
    audio, words = speech_audio.compose_speech_track(tl.duration_s, tl.words, snr_db=snr_db,
                                                     rng=g_speech, sr=AUDIO_RATE)
    sigma = float(g_noise.uniform(1.0, 3.5))
    return StudioPlan(object, poses, look, tl, audio, words, sigma)


def _demo_table(plan: StudioPlan, fps: float) -> dict[str, np.ndarray]:
    tl = plan.timeline
    starts = [w for w in plan.words if w["word"] == "start"]
    stops = [w for w in plan.words if w["word"] == "stop"]
    # words come back sorted like the events; pair the i-th start/stop with reach i
    cols: dict[str, list] = {k: [] for k in (
        "start_s", "stop_s", "object", "grasp_type", "start_frame", "stop_frame",
        "start_offset_s", "stop_offset_s", "reach_start_s", "grasp_s", "retreat_s", "end_s",
        "approach", "grasp_x", "grasp_y", "grasp_z", "start_voice", "stop_voice")}
    for r, a, b in zip(tl.reaches, starts, stops):
        cols["start_s"].append(a["onset_s"])
        cols["stop_s"].append(b["onset_s"])
        cols["object"].append(plan.object)
        cols["grasp_type"].append(r.grasp_type)
        cols["start_frame"].append(int(np.ceil(a["onset_s"] * fps - 1e-9)))
        cols["stop_frame"].append(int(np.ceil(b["onset_s"] * fps - 1e-9)))
        cols["start_offset_s"].append(a["offset_s"])
        cols["stop_offset_s"].append(b["offset_s"])
        cols["reach_start_s"].append(r.reach_start_s)
        cols["grasp_s"].append(r.grasp_s)
        cols["retreat_s"].append(r.retreat_s)
        cols["end_s"].append(r.end_s)
        cols["approach"].append(r.approach)
        for k, v in zip("xyz", r.grasp_point):
            cols[f"grasp_{k}"].append(float(v))
        cols["start_voice"].append(a["voice"])
        cols["stop_voice"].append(b["voice"])
    return {k: np.asarray(v) for k, v in cols.items()}


# The studio hand's segment centre (the dense-stereo hand point with `hand_point="segment"`:
# the 3D centre of the whole hand segment, `tracking.segment.segment_hand_point`) -> palm
# centre. Measured on three studio recordings rendered only to measure it (box seed 11,
# bottle seed 12, book seed 13, two demonstrations each, 320x240 and 640x480, skin
# initialisation; never the recordings it is evaluated on; benchmarks/bench_stereo.py):
# - HAND_PALM_OFFSET_SEGMENT: in the segment cloud's principal frame (`principal_frame`: x the
#   major axis, toward the cameras; z the minor axis, the palm normal, away from them), the
#   median over the frames of the per-frame segment centre -> truth; applied per frame before
#   the filter, it turns with the hand (the palm lies behind the knuckles the cameras see);
# - HAND_PALM_OFFSET_LEFT: what remains after it, left-camera frame (x right, y down,
#   z forward), the median of truth - filtered track where both views track.
# A hand-model calibration like this must be re-measured when the tracker, the pairing or
# the studio's hand changes (a constant offset alone: HAND_PALM_OFFSET_SEGMENT_LEFT for the
# segment centre, used where the per-frame one turns more than 45 degrees from it; it was
# (-0.026, -0.022, 0.039) for the step-2-weighted visible-hand centre,
# `hand_point="visible"`, and (-0.027, -0.021, 0.056) for the NCC "match" pairing).
HAND_PALM_OFFSET_SEGMENT = (-0.0376, 0.0011, 0.0123)
HAND_PALM_OFFSET_SEGMENT_LEFT = (-0.0209, -0.0120, 0.0352)   # the constant one, the fallback
# (with the linear correction below; (-0.0015, -0.0006, 0.0030) before it)
HAND_PALM_OFFSET_LEFT = (-0.0003, 0.0004, -0.0011)
# A hand curled round an object (the bottle's cylindrical grasp) shows a short segment cloud
# of finger backs whose centre sits above the palm centre: where the cloud's major-axis sigma
# is below HAND_CURL_EXTENT (the shortest resting, open hand of the same three recordings,
# 4.4 cm) the per-frame offset gains HAND_CURL_UP x the shortfall along the robot's up axis
# (a robust fit over their frames of both sizes, after HAND_PALM_OFFSET_SEGMENT).
HAND_CURL_UP = -2.18
HAND_CURL_EXTENT = 0.045
# What the hand-built offset above still misses, learned: a linear correction (robot frame, m)
# of the per-frame offset from the segment cloud's shape (`tracking.offset_model.cloud_descriptors`:
# its principal axes in the robot frame, 9; its three sigmas; the 5/95 % heights of its
# points about its centre; their median about the centre, 3), added where the cloud's axes
# are defined. Ridge (alpha 3 on standardised descriptors, Huber reweighting:
# `tracking.offset_model.fit_linear_offset`) on the truth-minus-offset-centre residuals of
# calibration-only recordings: the three above and box, bottle and book at seeds 40-47 (both
# sizes, 54 recordings, 17429 frames; benchmarks/calibrate_hand_offset.py re-measures it and
# HAND_PALM_OFFSET_LEFT after it). Fitted on the three alone (2147 frames, as before) the
# correction followed their skin and light: with today's tracker, development seeds 30-35 at
# 640 went 1.19 -> 1.17 cm median but bottle34 1.73 -> 3.78; on the 54 they went 1.19 ->
# 0.98 cm (13 of 18 better, box31 0.65 -> 1.05 the worst), at 320 1.50 -> 1.33; with the
# descriptors clipped (HAND_OFFSET_LINEAR_CLIP) 0.94 cm. Held out (bench_stereo --product-only
# --more-seeds 20-25): 640 1.03 -> 0.88 cm median (0.91 without the clip), 320 1.38 -> 1.14;
# but more frames > 5 cm on bottles, where the hand is mostly hidden (bottle24 3.7, bottle23
# 2.3 at 640). HAND_PALM_OFFSET_LEFT is the unclipped fit's remainder. Re-measured with the
# clip (and the filter's occlusion term across the ray) on the same 54 recordings it is
# (-0.0007, -0.0009, -0.0011) m (640: -0.0015, -0.0014, -0.0007; 320: 0.0000, -0.0005,
# -0.0014), but applied to the development seeds 30-35 it was worse (640 0.949 -> 1.004 cm
# median, 12 of 18 worse; 320 1.345 -> 1.356): the seeds' own biases are larger than that
# change, so the value stays.
HAND_OFFSET_LINEAR_FEATURES = ("axes", "sigmas", "height_quantiles", "median")
HAND_OFFSET_LINEAR_WEIGHTS = (
    (-0.0220048, -0.0498815, 0.00845143),
    (0.0391918, 0.0128015, -0.0191552),
    (0.0265348, 0.0115432, 0.0175749),
    (-0.0351931, 0.00475165, 0.0167574),
    (-0.0066864, -0.0323319, 0.0113435),
    (-0.0391828, -0.00126433, -0.0103111),
    (0.00474799, 0.0192557, 0.0201917),
    (0.0316164, 0.00442633, 0.0212817),
    (0.000749676, -0.0470499, -0.00559475),
    (-0.372133, -0.410924, 0.660985),
    (0.351543, 0.616936, 0.185975),
    (-1.01576, -0.151075, -0.0948607),
    (-0.0604677, -0.0530369, -0.0269046),
    (-0.219224, -0.0268019, -0.266403),
    (-0.42383, -0.179603, -0.0920614),
    (-2.06101, -1.04445, -0.181992),
    (-0.448881, -0.636509, -0.406209),
)
HAND_OFFSET_LINEAR_BIAS = (0.050472, -0.0590927, -0.0148857)
# each descriptor clipped into the calibration frames' 2 / 98 % quantiles before the correction
# (fit_linear_offset clip=0.02; chosen on the development seeds against 0.005 and none)
HAND_OFFSET_LINEAR_CLIP = (
    (-0.983227, -0.628787),
    (-0.671034, 0.0521354),
    (-0.403983, 0.28409),
    (-0.668718, 0.123832),
    (0.275738, 0.980548),
    (-0.813392, 0.309776),
    (-0.244819, 0.510848),
    (-0.799423, 0.335859),
    (-0.998934, -0.440979),
    (0.00675252, 0.0238362),
    (0.0207072, 0.0433762),
    (0.0333276, 0.0690803),
    (-0.0644944, -0.0175101),
    (0.0123483, 0.0530533),
    (-0.0203103, 0.00323524),
    (-0.00556237, 0.00493068),
    (-0.00125354, 0.0102874),
)
# The kNN correction (`tracking.offset_model.KnnOffset`, hints palm_offset_knn), taken in place
# of the linear one where the cloud is within its gate: the linear correction's calibration
# recordings and 48 more (seeds 60-67, both sizes; all tracked with the linear correction
# alone), every descriptor group, k = 15; the file is `benchmarks/calibrate_hand_offset.py
# --seeds 11-13,40-47,60-67 --clip 0.02 --k 15 --knn`'s. Chosen on the development recordings
# (`StereoHandTracker` hand_offset_knn has the numbers).
HAND_OFFSET_KNN = "package:hand_offset_knn.npz"
# The hand-model fit (`tracking.handfit`; hints palm_fit_weight, palm_fit_every) on recordings
# at least this wide. Chosen on the development seeds 30-35 at 640x480 (18 recordings): 1.59 ->
# 1.45 cm median, every 2nd frame as well as every frame (1.448 / 1.447 cm), at ~60 against
# ~45 pairs/s. Held out (benchmarks/bench_stereo.py --product-only --more-seeds 20-25
# --palm-fit 0, 27 recordings at 640x480, once): 1.28 -> 1.12 cm, 17 better and 6 worse. At
# 320x240 it did not help (1.56 -> 1.57 cm, every frame), so it is left off there. Every 3rd
# frame since the segment's connectivity step (`tracking.segment.largest_component`) made the
# fit search more often: every 2nd frame ran at 52-58 pairs/s, every 3rd at 62-64; held out
# (27 at 640x480) both 1.03 cm median, every 3rd 5 better and 9 worse than every 2nd.
PALM_FIT_MIN_WIDTH = 480
PALM_FIT_HINTS = {"palm_fit_weight": 0.5, "palm_fit_every": 3}


def studio_tracking_hints(size: tuple[int, int] | None = None) -> dict:
    """What the studio tells the tracker about its scene (recording.json `tracking`); with the
    image `size` (w, h) of a recording at least `PALM_FIT_MIN_WIDTH` wide, also the hand-model
    fit (`PALM_FIT_HINTS`)."""
    from demograsp.scene import hand_workspace

    fit = PALM_FIT_HINTS if size is not None and size[0] >= PALM_FIT_MIN_WIDTH else {}
    return {**fit, "workspace_robot": [list(r) for r in hand_workspace()],
            "palm_offset_left": list(HAND_PALM_OFFSET_LEFT),
            "correspondence": "dense", "match_search": 6, "init_wait_frames": 5,
            "hand_point": "segment", "table_z_robot": scene.TABLE_TOP_Z,
            "palm_offset_hand": list(HAND_PALM_OFFSET_SEGMENT),
            "palm_offset_hand_ref_left": list(HAND_PALM_OFFSET_SEGMENT_LEFT),
            "palm_offset_curl_up": HAND_CURL_UP, "hand_curl_extent_m": HAND_CURL_EXTENT,
            "palm_offset_linear": {"features": list(HAND_OFFSET_LINEAR_FEATURES),
                                   "weights": [list(r) for r in HAND_OFFSET_LINEAR_WEIGHTS],
                                   "bias": list(HAND_OFFSET_LINEAR_BIAS),
                                   "clip": [list(r) for r in HAND_OFFSET_LINEAR_CLIP]},
            "palm_offset_knn": HAND_OFFSET_KNN}


def render_recording(out: str | Path, *, object: str = "box", demos: int = 3, seed: int = 0,
                     size: tuple[int, int] = (640, 480), fps: float = 25.0,
                     snr_db: float = 20.0, grasp_type: str | None = None, skin_tone=None,
                     sleeve=None, video: str = "mp4", progress: bool = True) -> Path:
    """Render a studio recording of `demos` demonstrations on `object` into folder `out`.

    grasp_type None = the object's default (scene.OBJECTS); skin_tone / sleeve: a name from
    world.SKIN_TONES / world.SLEEVES, 'r,g,b', or None (drawn from the seed). Everything
    random comes from `seed`, so the same arguments give the same recording."""
    from tqdm import tqdm

    if fps <= 0 or min(size) < 16:
        raise DemograspError(f"fps must be > 0 and the size at least 16x16 (got {fps}, "
                             f"{size[0]}x{size[1]})")
    plan = plan_recording(object, demos, seed, snr_db, grasp_type, skin_tone, sleeve)
    cams = world_mod.StudioCameras(size=(int(size[0]), int(size[1])))
    stereo = cams.stereo_camera()
    left_T_robot = invert_transform(cams.robot_T_left)
    n = int(np.floor(plan.timeline.duration_s * fps))
    t = np.arange(n) / fps
    state = plan.timeline.evaluate(t)
    pos = state["pos"]
    p_left = apply_transform(left_T_robot, pos)
    p_right = stereo.left_to_right(p_left)
    uv_l = stereo.project(p_left, "left")
    uv_r = stereo.project(p_left, "right")
    mom = np.full((2, n, 6), np.nan)
    noise = SensorNoise((cams.size[1], cams.size[0], 3), plan.noise_sigma,
                        np.random.default_rng([seed, 7]))
    meta = {"studio": {"seed": seed, "object": object, "demos": demos, "snr_db": snr_db,
                       "skin_rgb": plan.look.skin_rgb, "sleeve_rgb": plan.look.sleeve_rgb,
                       "noise_sigma": plan.noise_sigma, "hfov_deg": cams.hfov_deg,
                       "generator": "demograsp.synth.studio"},
            "tracking": studio_tracking_hints(cams.size)}
    rend = StudioRenderer(plan.poses, cams, plan.look)
    try:
        with RecordingWriter(out, stereo, fps, cams.robot_T_left, video=video, meta=meta) as w:
            for i in tqdm(range(n), desc=f"synth {Path(out).name}", unit="frame",
                          disable=not progress, leave=False):
                rgb, masks = rend.render(pos[i], state["rot"][i], state["posture"][i])
                for v in range(2):
                    mom[v, i] = mask_moments(masks[v])
                w.add(noise(rgb[0]), noise(rgb[1]))
            w.set_audio(plan.audio, AUDIO_RATE)
            W, H = cams.size

            def inside(uv, pc):
                return (pc[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) \
                    & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)

            vis_l = inside(uv_l, p_left) & (mom[0, :, 5] > 0)
            vis_r = inside(uv_r, p_right) & (mom[1, :, 5] > 0)
            frames = {"frame": np.arange(n), "t": t, "x": pos[:, 0], "y": pos[:, 1],
                      "z": pos[:, 2], "lx": uv_l[:, 0], "ly": uv_l[:, 1], "rx": uv_r[:, 0],
                      "ry": uv_r[:, 1], "visible_left": vis_l.astype(int),
                      "visible_right": vis_r.astype(int), "demo": state["demo"],
                      "grasp_type": state["grasp_type"], "phase": state["phase"],
                      "aperture": state["aperture"],
                      "xl": p_left[:, 0], "yl": p_left[:, 1], "zl": p_left[:, 2],
                      "xr": p_right[:, 0], "yr": p_right[:, 1], "zr": p_right[:, 2]}
            for v, pre in enumerate(("l", "r")):
                for k, name in enumerate(("mx", "my", "cov_xx", "cov_xy", "cov_yy", "area")):
                    col = mom[v, :, k]
                    frames[f"{pre}_{name}"] = col.astype(int) if name == "area" else col
            objects = {"object": np.array(list(plan.poses)),
                       **{k: np.array([p[j] for p in plan.poses.values()])
                          for j, k in enumerate(("x", "y", "z", "yaw"))}}
            words = {"word": np.array([x["word"] for x in plan.words]),
                     "onset_s": np.array([x["onset_s"] for x in plan.words]),
                     "offset_s": np.array([x["offset_s"] for x in plan.words]),
                     "voice": np.array([x["voice"] for x in plan.words])}
            w.set_truth(Truth(frames, _demo_table(plan, fps), objects))
            write_csv(w.tmp / "truth" / "words.csv", words)    # inside the atomic folder
    finally:
        rend.close()
    return Path(out)
