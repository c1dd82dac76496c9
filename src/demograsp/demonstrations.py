"""A recording -> one record per demonstration (paper §III-§IV; SPEC §4-6).

Combines four stages that each see part of the story:
- *when*: the spoken "start" / "stop" intervals (`speech.segment_file`);
- *where the hand went*: the 3D hand track (`tracking.offline.track_recording`), cut at the
  interval's frames -> trajectory (robot frame) and its times;
- *how it grasped*: eigen-hands on the tracker's weight images of the frames just before
  "stop" (`posture.EigenHands.decide`), mapped to a Barrett configuration (`posture.barrett`);
- *what*: the known objects located in the first frame (`objects.locate_in_recording`); the
  demonstration belongs to the object nearest the hand at "stop".
What cannot be decided is reported in `warnings` (never silently dropped or invented).

Files (docs/formats/demonstrations.md): `demos.json` with the records and warnings, and one
`demo_XX.csv` (`t,x,y,z`) per record beside it — what `demograsp learn` reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from demograsp.errors import DemograspError, RecordingError
from demograsp.io import read_json, write_csv, write_json

FORMAT_VERSION = 1
GRASP_WINDOW_S = 0.6          # posture frames: this long before "stop"
MAX_OBJECT_DISTANCE_M = 0.25  # farther than this from every object: warn
# The tracker settings of the posture stage's re-seeded weight image, pinned so that the
# patches (and a trained posture model) do not change when the hand tracker's defaults are
# tuned for 3D accuracy: the weight-image centroid as the centre and its region margin.
POSTURE_RESEED = {"center_estimate": "weights"}


@dataclass
class Demonstration:
    """One demonstration. Field names are read by learning and the pipeline: keep them."""

    index: int
    start_s: float
    stop_s: float
    start_frame: int
    stop_frame: int
    object: str | None
    object_pose: dict | None            # {"x", "y", "z", "yaw"} robot frame, m / rad
    grasp_type: str | None
    grasp_confidence: float
    barrett: dict | None                # {"spread_rad", "fingers_rad" [3], "preshape_rad"}
    trajectory: np.ndarray              # (N, 3) robot frame, m
    t: np.ndarray                       # (N,) s from the recording's start
    object_distance_m: float = float("nan")
    posture_frames: int = 0
    start_score: float = float("nan")
    stop_score: float = float("nan")

    def to_json(self, csv_name: str | None = None) -> dict:
        d = {"index": self.index, "start_s": self.start_s, "stop_s": self.stop_s,
             "start_frame": self.start_frame, "stop_frame": self.stop_frame,
             "object": self.object, "object_pose": self.object_pose,
             "grasp_type": self.grasp_type, "grasp_confidence": self.grasp_confidence,
             "barrett": self.barrett, "trajectory": np.asarray(self.trajectory).tolist(),
             "t": np.asarray(self.t).tolist(), "object_distance_m": _num(self.object_distance_m),
             "posture_frames": self.posture_frames, "start_score": _num(self.start_score),
             "stop_score": _num(self.stop_score)}
        if csv_name:
            d["csv"] = csv_name
        return d

    @classmethod
    def from_json(cls, d: dict, path: str | Path | None = None) -> "Demonstration":
        try:
            traj = np.asarray(d["trajectory"], float).reshape(-1, 3)
            return cls(int(d["index"]), float(d["start_s"]), float(d["stop_s"]),
                       int(d["start_frame"]), int(d["stop_frame"]), d.get("object"),
                       d.get("object_pose"), d.get("grasp_type"),
                       float(d.get("grasp_confidence") or 0.0), d.get("barrett"), traj,
                       np.asarray(d["t"], float).reshape(-1),
                       _nan(d.get("object_distance_m")), int(d.get("posture_frames", 0)),
                       _nan(d.get("start_score")), _nan(d.get("stop_score")))
        except (KeyError, TypeError, ValueError) as exc:
            raise DemograspError(f"malformed demonstration record ({exc!r})", path) from None


def _num(v: float) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def _nan(v) -> float:
    return float("nan") if v is None else float(v)


class Demonstrations(list):
    """A list of `Demonstration` with the `warnings` raised while extracting them."""

    def __init__(self, items=(), warnings: Sequence[str] = ()) -> None:
        super().__init__(items)
        self.warnings: list[str] = list(warnings)


# --------------------------------------------------------------------------- extraction
def _as_recording(recording):
    from demograsp.recording import Recording

    return recording if isinstance(recording, Recording) else Recording.open(recording)


def _as_db(objects_db):
    from demograsp.objects import ObjectDatabase

    if objects_db is None or isinstance(objects_db, (ObjectDatabase, list, tuple)):
        return objects_db
    return ObjectDatabase.open(objects_db)


def posture_frames(stop_frame: int, start_frame: int, fps: float,
                   window_s: float = GRASP_WINDOW_S) -> np.ndarray:
    """Frame indices whose posture decides the grasp: the `window_s` before "stop" (never
    before "start")."""
    lo = max(int(start_frame), int(round(stop_frame - window_s * fps)))
    return np.arange(lo, int(stop_frame) + 1)


def track_patches(model, track, frames: np.ndarray, views: Sequence[str] = ("left", "right"),
                  images: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normalised patches of the tracked hand at `frames` for `model` (weights or pixels)
    from the track's per-view TrackStates; skips frames where a view is lost or missing.
    `images`: {(view, frame): BGR} needed when `needs_images(model)`: for pixels, and for
    weights with `model.reseed` (the tracker's model is rebuilt from the skin pixels inside the
    tracked ellipse of that frame, grown by `model.grow`, and its step-2 weights taken there).
    With `model.norm == "moments"` the patch is normalised by the weight image's own moments.
    input="weights+pixels": each sample is the weight patch and the grey patch of the same
    normalised region, (2, h, w).
    Returns (patches (n, h, w) or (n, 2, h, w), frame of each patch)."""
    from demograsp.posture.eigenhands import weight_moments
    from demograsp.tracking.emshift import EMShiftTracker

    uses_weights = model.input in ("weights", "weights+pixels")
    both = model.input == "weights+pixels"
    reseed = uses_weights and bool(getattr(model, "reseed", False))
    out, where = [], []
    for view in views:
        states = track.states_left if view == "left" else track.states_right
        lost = track.lost_left if view == "left" else track.lost_right
        if not states:
            continue
        for f in frames:
            f = int(f)
            if f < 0 or f >= len(states) or states[f] is None or bool(lost[f]):
                continue
            st = states[f]
            if reseed:
                if images is None or (view, f) not in images:
                    continue
                grow = float(getattr(model, "grow", 1.0))
                try:
                    st = EMShiftTracker(**POSTURE_RESEED).start(
                        images[(view, f)], st.center, st.cov * grow * grow)
                except ValueError:
                    continue
            if uses_weights:
                c, cov = st.center, st.cov
                if getattr(model, "norm", "ellipse") == "moments":
                    c, cov = weight_moments(st.weights, st.region[:2])
                    if not np.linalg.det(cov) > 1.0:
                        continue
                wp = model.patch(st.weights, c, cov, st.region[:2])
                if both:
                    if images is None or (view, f) not in images:
                        continue
                    wp = np.stack([wp, model.patch(images[(view, f)], c, cov)])
                out.append(wp)
            else:
                if images is None or (view, f) not in images:
                    continue
                out.append(model.patch(images[(view, f)], st.center, st.cov))
            where.append(f)
    if not out:
        shape = (0, 2) if both else (0,)
        return np.zeros(shape + (model.size[1], model.size[0]), np.float32), np.zeros(0, int)
    return np.stack(out), np.array(where, int)


def needs_images(model) -> bool:
    """Whether `track_patches` needs the frames for this model."""
    return model.input in ("pixels", "weights+pixels") or bool(getattr(model, "reseed", False))


def view_images(recording, frames: Sequence[int]) -> dict:
    if not len(frames):
        return {}
    L, R = recording.read_frames(sorted(set(int(f) for f in frames)))
    keys = sorted(set(int(f) for f in frames))
    out = {}
    for k, a, b in zip(keys, L, R):
        out[("left", k)], out[("right", k)] = a, b
    return out


def extract_demonstrations(recording, objects_db=None, posture_model=None, track=None, *,
                           intervals=None, barrett_path: str | Path | None = None,
                           grasp_window_s: float = GRASP_WINDOW_S,
                           object_frames: Sequence[int] | None = None, objects=None,
                           words: tuple[str, str] = ("start", "stop"),
                           views: Sequence[str] = ("left", "right"),
                           speech_method: str | None = None,
                           progress: bool = False) -> Demonstrations:
    """All demonstrations of a recording (module docstring).

    recording: a `Recording` or its folder. objects_db: an `ObjectDatabase`, its folder, or
    None (no objects). posture_model: an `EigenHands`, a model path, or None for the bundled
    model. track: a `HandTrack` with per-view states (tracked here when None). intervals:
    [`speech.Interval`] (recognised from the audio when None, with `speech_method` if given).
    objects: already located objects (`objects.ObjectLocation` list), to skip locating them
    again."""
    from demograsp.objects import locate_in_recording, nearest_object
    from demograsp.posture import EigenHands, load_bundled_model
    from demograsp.posture.barrett import load_barrett_map

    rec = _as_recording(recording)
    warnings: list[str] = []
    if intervals is None:
        from demograsp.speech import segment_file

        if not rec.audio_path.is_file():
            raise RecordingError("audio.wav is missing: no spoken start/stop to cut the "
                                 "demonstrations", rec.audio_path)
        kw = {"method": speech_method} if speech_method else {}
        intervals, w = segment_file(rec.audio_path, words=tuple(words), **kw)
        warnings.extend(w)
    if not intervals:
        warnings.append(f"{rec.path}: no start/stop interval recognised: no demonstrations")
        return Demonstrations([], warnings)
    if isinstance(posture_model, (str, Path)):
        posture_model = EigenHands.load(posture_model)
    elif posture_model is None:
        posture_model = load_bundled_model()
    bmap = load_barrett_map(barrett_path)
    if track is None:
        from demograsp.tracking.offline import track_recording

        track = track_recording(rec.path, progress=progress)
    db = _as_db(objects_db)
    if objects is None:
        objects = locate_in_recording(rec, db, object_frames) if db is not None else []
        if db is not None and not objects:
            warnings.append(f"{rec.path}: no known object found in frame(s) "
                            f"{'the rest frames' if object_frames is None else list(object_frames)}")
    n = len(track)
    P = np.asarray(track.p_robot, float)
    T = np.asarray(track.t, float)
    spans = []
    for k, iv in enumerate(intervals):
        f0 = int(np.clip(round(iv.start_s * rec.fps), 0, n - 1))
        f1 = int(np.clip(round(iv.stop_s * rec.fps), 0, n - 1))
        spans.append((k, iv, f0, f1, posture_frames(f1, f0, rec.fps, grasp_window_s)))
    images = {}
    if needs_images(posture_model):
        images = view_images(rec, np.concatenate([s[4] for s in spans]))
    out = []
    for k, iv, f0, f1, pf in spans:
        seg = np.arange(f0, f1 + 1)
        ok = np.all(np.isfinite(P[seg]), axis=1)
        if not ok.any():
            warnings.append(f"demonstration {k} ({iv.start_s:.2f}-{iv.stop_s:.2f} s): the hand "
                            f"was not tracked in frames {f0}-{f1}; skipped")
            continue
        traj, t = P[seg][ok], T[seg][ok]
        # the hand at "stop": the last tracked point at or before the stop frame
        p_stop = traj[-1]
        obj = pose = None
        dist = float("nan")
        near, dist = nearest_object(objects, p_stop)
        if near is not None:
            obj, pose = near.name, near.pose()
            if dist > MAX_OBJECT_DISTANCE_M:
                warnings.append(f"demonstration {k}: the hand stops {dist:.2f} m from the "
                                f"nearest object ({obj})")
        elif db is not None:
            warnings.append(f"demonstration {k}: no object to assign")
        X, _ = track_patches(posture_model, track, pf, views, images)
        grasp, conf = None, 0.0
        if len(X):
            grasp, conf = posture_model.decide(X)
        else:
            warnings.append(f"demonstration {k}: no tracked hand image in the "
                            f"{grasp_window_s:.1f} s before stop; grasp type unknown")
        cfg = bmap.get(grasp) if grasp is not None else None
        if grasp is not None and cfg is None:
            warnings.append(f"demonstration {k}: grasp type {grasp!r} has no Barrett "
                            f"configuration")
        out.append(Demonstration(len(out), float(iv.start_s), float(iv.stop_s), f0, f1, obj,
                                 pose, grasp, float(conf),
                                 cfg.to_json() if cfg is not None else None, traj, t,
                                 float(dist), int(len(X)), float(iv.start_score),
                                 float(iv.stop_score)))
    return Demonstrations(out, warnings)


# --------------------------------------------------------------------------- files
def write_demonstrations(path: str | Path, demos: Sequence[Demonstration],
                         warnings: Sequence[str] = (), source: str | Path | None = None) -> list[Path]:
    """demos.json + demo_XX.csv (t,x,y,z) beside it, each written atomically. Returns the
    paths written."""
    path = Path(path)
    written = []
    records = []
    for d in demos:
        name = f"{path.stem}_{d.index:02d}.csv" if path.stem != "demos" else \
            f"demo_{d.index:02d}.csv"
        traj = np.asarray(d.trajectory, float).reshape(-1, 3)
        write_csv(path.parent / name, {"t": np.asarray(d.t, float), "x": traj[:, 0],
                                       "y": traj[:, 1], "z": traj[:, 2]})
        written.append(path.parent / name)
        records.append(d.to_json(csv_name=name))
    write_json(path, {"version": FORMAT_VERSION, "recording": None if source is None
                      else str(source), "demonstrations": records,
                      "warnings": list(warnings)})
    written.insert(0, path)
    return written


def read_demonstrations(path: str | Path) -> Demonstrations:
    """Read a demos.json written by `write_demonstrations`."""
    data = read_json(path)
    if not isinstance(data, dict) or "demonstrations" not in data:
        raise DemograspError("not a demonstrations file (no 'demonstrations' list)", path)
    return Demonstrations([Demonstration.from_json(d, path) for d in data["demonstrations"]],
                          data.get("warnings", []))
