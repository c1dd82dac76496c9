"""Live capture: two cameras and a microphone feed the same recording format and pipeline.

`record()` reads a `StereoSource` (two `cv2.VideoCapture` cameras, or any source with the same
interface — a replayed recording in the tests) and a `Microphone`, and writes a recording folder
whose audio is aligned to frame 0. `ReplayMicrophone` replays a WAV file in step with the frames,
so the whole path is exercised without hardware.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Protocol

import numpy as np

from demograsp.errors import DemograspError
from demograsp.geometry.camera import StereoCamera
from demograsp.recording import AUDIO_RATE, RecordingWriter, StereoSource


class Microphone(Protocol):
    """Audio input: `start()` begins capturing, `mark()` notes the time of frame 0,
    `stop()` returns mono float32 samples from the mark onwards at `sr`."""

    sr: int

    def start(self) -> None: ...
    def mark(self) -> None: ...
    def on_frame(self, index: int, fps: float) -> None: ...
    def stop(self) -> np.ndarray: ...


class SoundDeviceMicrophone:
    """A real microphone through `sounddevice` (PortAudio); `device` as sounddevice names it."""

    def __init__(self, device: str | int | None = None, sr: int = AUDIO_RATE) -> None:
        try:
            import sounddevice  # noqa: F401
        except (ImportError, OSError) as exc:
            raise DemograspError(f"microphone capture needs the 'sounddevice' package and "
                                 f"PortAudio ({exc}); pip install 'demograsp[live]'") from None
        self.device, self.sr = device, int(sr)
        self._blocks: list[np.ndarray] = []
        self._lock = threading.Lock()
        self._stream = None
        self._mark_sample = 0

    def _callback(self, indata, frames, time_info, status) -> None:
        with self._lock:
            self._blocks.append(indata[:, 0].copy())

    def start(self) -> None:
        import sounddevice as sd

        try:
            self._stream = sd.InputStream(device=self.device, channels=1, samplerate=self.sr,
                                          dtype="float32", callback=self._callback)
            self._stream.start()
        except Exception as exc:  # PortAudio raises its own error types
            raise DemograspError(f"cannot open microphone {self.device!r}: {exc}") from None

    def mark(self) -> None:
        with self._lock:
            self._mark_sample = sum(len(b) for b in self._blocks)

    def on_frame(self, index: int, fps: float) -> None:
        pass

    def stop(self) -> np.ndarray:
        if self._stream is not None:
            self._stream.stop()
            self._stream.close()
        with self._lock:
            x = np.concatenate(self._blocks) if self._blocks else np.zeros(0, np.float32)
        return x[self._mark_sample:].astype(np.float32)


class ReplayMicrophone:
    """Replays samples (e.g. a recording's audio.wav) in step with the frames: after frame k it
    has delivered (k + 1) / fps seconds. Stands in for a microphone in tests and demos."""

    def __init__(self, samples: np.ndarray, sr: int = AUDIO_RATE) -> None:
        self.samples, self.sr = np.asarray(samples, np.float32), int(sr)
        self._delivered = 0
        self._started = False

    def start(self) -> None:
        self._started = True

    def mark(self) -> None:
        self._delivered = 0

    def on_frame(self, index: int, fps: float) -> None:
        self._delivered = min(len(self.samples), int(round((index + 1) / fps * self.sr)))

    def stop(self) -> np.ndarray:
        return self.samples[: self._delivered].copy()


def record(out: str | Path, stereo: StereoSource, camera: StereoCamera,
           robot_T_left: np.ndarray | None = None, mic: Microphone | None = None,
           max_frames: int | None = None, seconds: float | None = None,
           video: str = "mp4", progress: bool = True) -> Path:
    """Capture frames (and audio) into a recording folder; stops after `max_frames`,
    `seconds`, at the end of the source, or on Ctrl-C (what was captured is kept)."""
    from tqdm import tqdm

    robot_T_left = np.eye(4) if robot_T_left is None else np.asarray(robot_T_left, float)
    writer = RecordingWriter(out, camera, stereo.fps, robot_T_left, video=video,
                             meta={"source": stereo.name, "live": True})
    limit = max_frames
    if seconds is not None:
        limit = min(limit or 10**12, int(round(seconds * stereo.fps)))
    bar = tqdm(total=limit, desc="recording", unit="pair", disable=not progress)
    t0 = None
    try:
        if mic is not None:
            mic.start()
        for i, _, left, right in stereo:
            if i == 0:
                camera.check_image_size(left.shape[1], left.shape[0], stereo.left.name)
                if mic is not None:
                    mic.mark()
                t0 = time.monotonic()
            writer.add(left, right)
            if mic is not None:
                mic.on_frame(i, stereo.fps)
            bar.update(1)
            if limit is not None and i + 1 >= limit:
                break
    except KeyboardInterrupt:
        pass
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
    n = writer.n
    audio = mic.stop() if mic is not None else np.zeros(0, np.float32)
    if mic is not None:
        want = int(round(n / stereo.fps * mic.sr))
        audio = np.pad(audio[:want], (0, max(0, want - len(audio))))
        # a -60 dBFS floor instead of digital zeros (speech decoders dislike exact zeros)
        writer.set_audio(audio + np.float32(1e-3) * np.random.default_rng(0).standard_normal(
            len(audio)).astype(np.float32) * (audio == 0), mic.sr)
    writer.meta["capture_seconds"] = None if t0 is None else round(time.monotonic() - t0, 3)
    return writer.close()


def track_stream(stereo: StereoSource, camera: StereoCamera,
                 robot_T_left: np.ndarray | None = None, features: str = "color+texture",
                 init_frames: int = 5, max_frames: int | None = None,
                 on_state=None, progress: bool = True, hints: dict | None = None
                 ) -> dict[str, np.ndarray]:
    """Track the hand online (causal particle filter) from any stereo source — live cameras or
    a replayed recording — with the same `StereoHandTracker` the offline path uses.

    `on_state(index, t, StereoState)` is called per frame (e.g. to print or drive a robot).
    `hints`: the scene's tracking hints (as `tracking.offline.tracking_hints` reads them from a
    recording.json: workspace, pairing, blob-to-palm offset, frames to wait before
    initialising). Returns the columns of the track CSV (`frame,t,x,y,z,confidence,lost_left,
    lost_right,lx,ly,rx,ry`)."""
    from collections import deque

    from tqdm import tqdm

    from demograsp.tracking.offline import hint_tracker_kwargs
    from demograsp.tracking.stereo import StereoHandTracker

    hints = dict(hints or {})
    kw = hint_tracker_kwargs(hints)
    tracker = StereoHandTracker(camera, robot_T_left, features=features, filter=True,
                                fps=stereo.fps, workspace=hints.get("workspace_robot"), **kw)
    R_robot = (np.eye(4) if robot_T_left is None else np.asarray(robot_T_left, float))[:3, :3]
    offset = R_robot @ np.asarray(hints.get("palm_offset_left", np.zeros(3)), float)
    wait = int(hints.get("init_wait_frames", 0))
    rows: dict[str, list] = {k: [] for k in ("frame", "t", "x", "y", "z", "confidence",
                                             "lost_left", "lost_right", "lx", "ly", "rx", "ry")}
    recent_l: deque = deque(maxlen=max(1, init_frames))
    recent_r: deque = deque(maxlen=max(1, init_frames))
    bar = tqdm(total=max_frames or stereo.count, desc="live tracking", unit="pair",
               disable=not progress)
    try:
        for i, t, left, right in stereo:
            if max_frames is not None and i >= max_frames:
                break
            if i == 0:
                camera.check_image_size(left.shape[1], left.shape[0], stereo.left.name)
            recent_l.append(left)
            recent_r.append(right)
            if tracker.started:
                st = tracker.update(left, right)
            elif i + 1 >= wait:          # collect `wait` frames first: the hand moves
                st = tracker.start(list(recent_l), list(recent_r))
            else:
                st = None
            ok = st is not None and st.started
            p = st.p_robot + offset if ok else np.full(3, np.nan)
            cl = st.left.center if ok and st.left is not None else (np.nan, np.nan)
            cr = st.right.center if ok and st.right is not None else (np.nan, np.nan)
            for k, v in zip(rows, (i, t, p[0], p[1], p[2], st.confidence if ok else 0.0,
                                   not ok or st.lost_left, not ok or st.lost_right,
                                   cl[0], cl[1], cr[0], cr[1])):
                rows[k].append(v)
            if on_state is not None and st is not None:
                on_state(i, t, st)
            bar.update(1)
    except KeyboardInterrupt:
        pass
    finally:
        bar.close()
    out = {k: np.asarray(v) for k, v in rows.items()}
    for k in ("lost_left", "lost_right"):
        out[k] = out[k].astype(int)
    return out
