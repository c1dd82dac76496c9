"""The recording format and the frame sources behind one iterator.

A recording is a folder (docs/formats.md):
    left.mp4 | left/000000.png..., right.mp4 | right/..., audio.wav (mono, aligned to frame 0),
    calibration.yaml (OpenCV FileStorage), recording.json (fps, frames, robot_T_left),
    truth/frames.csv, truth/demos.csv, truth/objects.csv (studio recordings only).

`StereoSource` yields `(index, t, left, right)` (BGR uint8 images) the same way for a recording
folder, a pair of video files, a pair of image folders, or two live cameras.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Protocol

import cv2
import numpy as np

from demograsp.errors import CalibrationError, RecordingError
from demograsp.geometry.camera import StereoCamera
from demograsp.io import default_mode, read_csv, read_json, read_wav, write_csv, write_json, write_wav

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")
VIDEO_EXTS = (".mp4", ".avi", ".mkv", ".mov")
AUDIO_RATE = 16000

TRUTH_FRAME_COLUMNS = ("frame", "t", "x", "y", "z", "lx", "ly", "rx", "ry",
                       "visible_left", "visible_right")
TRUTH_DEMO_COLUMNS = ("start_s", "stop_s", "object", "grasp_type")
TRUTH_OBJECT_COLUMNS = ("object", "x", "y", "z", "yaw")


# --------------------------------------------------------------------------- frame sources
class FrameSource(Protocol):
    """Something that yields BGR uint8 frames; `count` is None for a live camera."""

    name: str
    count: int | None

    def __iter__(self) -> Iterator[np.ndarray]: ...


class ImageFolderSource:
    """Frames from a folder of images, in file-name order."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise RecordingError("image folder not found", self.folder)
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_EXTS)
        if not self.files:
            raise RecordingError("image folder holds no images (.png/.jpg)", self.folder)
        self.name = str(self.folder)
        self.count: int | None = len(self.files)

    def read(self, index: int) -> np.ndarray:
        img = cv2.imread(str(self.files[index]), cv2.IMREAD_COLOR)
        if img is None:
            raise RecordingError("unreadable image", self.files[index])
        return img

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self.files)):
            yield self.read(i)


class VideoFileSource:
    """Frames from a video file OpenCV can decode."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError("video file not found", self.path)
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise RecordingError("OpenCV cannot open this video", self.path)
        ok, first = cap.read()
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
        cap.release()
        if not ok:
            raise RecordingError("video has no decodable frame", self.path)
        self.size = (first.shape[1], first.shape[0])
        self.name = str(self.path)
        self.count: int | None = n if n > 0 else None

    def __iter__(self) -> Iterator[np.ndarray]:
        cap = cv2.VideoCapture(str(self.path))
        try:
            while True:
                ok, frame = cap.read()
                if not ok:
                    return
                yield frame
        finally:
            cap.release()


class CameraSource:
    """A live camera (`cv2.VideoCapture(index)`); yields frames until `max_frames` or failure."""

    def __init__(self, index: int, size: tuple[int, int] | None = None,
                 max_frames: int | None = None) -> None:
        self.index = int(index)
        self.size = size
        self.max_frames = max_frames
        self.name = f"camera {index}"
        self.count: int | None = None

    def __iter__(self) -> Iterator[np.ndarray]:
        cap = cv2.VideoCapture(self.index)
        if not cap.isOpened():
            raise RecordingError(f"cannot open camera {self.index}")
        if self.size:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.size[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.size[1])
        try:
            k = 0
            while self.max_frames is None or k < self.max_frames:
                ok, frame = cap.read()
                if not ok:
                    return
                k += 1
                yield frame
        finally:
            cap.release()


def open_source(spec: str | Path | int) -> FrameSource:
    """A frame source from a camera index (int or digit string), a video file or an image
    folder."""
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
        return CameraSource(int(spec))
    p = Path(spec)
    if p.is_dir():
        return ImageFolderSource(p)
    if p.suffix.lower() in VIDEO_EXTS or p.is_file():
        return VideoFileSource(p)
    raise RecordingError("no such video file, image folder or camera index", p)


def _find_view(folder: Path, view: str) -> Path:
    d = folder / view
    if d.is_dir():
        return d
    for ext in VIDEO_EXTS:
        f = folder / f"{view}{ext}"
        if f.is_file():
            return f
    raise RecordingError(f"no {view} video ({view}.mp4) or image folder ({view}/)", folder)


class StereoSource:
    """Pairs of frames `(index, t, left, right)` from two sources at `fps`."""

    def __init__(self, left: FrameSource, right: FrameSource, fps: float,
                 expected_frames: int | None = None, name: str = "") -> None:
        self.left, self.right, self.fps = left, right, float(fps)
        self.name = name or f"{left.name} + {right.name}"
        if left.count is not None and right.count is not None and left.count != right.count:
            raise RecordingError(
                f"left and right have different frame counts ({left.count} in {left.name}, "
                f"{right.count} in {right.name})")
        self.count = left.count if left.count is not None else right.count
        if expected_frames is not None and self.count is not None \
                and self.count != expected_frames:
            raise RecordingError(
                f"recording.json says {expected_frames} frames but the videos have {self.count}",
                name or None)

    def __len__(self) -> int:
        if self.count is None:
            raise TypeError("a live source has no length")
        return self.count

    def __iter__(self) -> Iterator[tuple[int, float, np.ndarray, np.ndarray]]:
        il, ir = iter(self.left), iter(self.right)
        i = 0
        while self.count is None or i < self.count:
            a = next(il, None)
            b = next(ir, None)
            if a is None or b is None:
                if self.count is not None and (a is None) != (b is None):
                    short = self.left.name if a is None else self.right.name
                    raise RecordingError(f"ended early at frame {i} of {self.count}", short)
                if self.count is not None and i < self.count:
                    raise RecordingError(f"videos end at frame {i}, expected {self.count}",
                                         self.name)
                return
            if a.shape != b.shape:
                raise RecordingError(f"frame {i}: left is {a.shape[1]}x{a.shape[0]} but right "
                                     f"is {b.shape[1]}x{b.shape[0]}", self.name)
            yield i, i / self.fps, a, b
            i += 1


# --------------------------------------------------------------------------- truth
@dataclass
class Truth:
    """Studio ground truth: per-frame table, per-demonstration table, object poses."""

    frames: dict[str, np.ndarray]
    demos: dict[str, np.ndarray]
    objects: dict[str, np.ndarray]

    @classmethod
    def load(cls, folder: str | Path) -> "Truth":
        folder = Path(folder)
        return cls(read_csv(folder / "frames.csv", TRUTH_FRAME_COLUMNS),
                   read_csv(folder / "demos.csv", TRUTH_DEMO_COLUMNS),
                   read_csv(folder / "objects.csv", TRUTH_OBJECT_COLUMNS))

    def save(self, folder: str | Path) -> None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        for name, table, cols in (("frames", self.frames, TRUTH_FRAME_COLUMNS),
                                  ("demos", self.demos, TRUTH_DEMO_COLUMNS),
                                  ("objects", self.objects, TRUTH_OBJECT_COLUMNS)):
            missing = [c for c in cols if c not in table]
            if missing:
                raise ValueError(f"truth {name} table lacks {missing}")
            ordered = {c: table[c] for c in cols}
            ordered.update({k: v for k, v in table.items() if k not in ordered})
            write_csv(folder / f"{name}.csv", ordered)

    def object_pose(self, name: str) -> tuple[float, float, float, float]:
        idx = list(self.objects["object"]).index(name)
        return tuple(float(self.objects[k][idx]) for k in ("x", "y", "z", "yaw"))


# --------------------------------------------------------------------------- recording
@dataclass
class Recording:
    """An opened recording folder. Nothing heavy is loaded until asked for."""

    path: Path
    fps: float
    n_frames: int
    camera: StereoCamera
    robot_T_left: np.ndarray
    meta: dict = field(default_factory=dict)

    @classmethod
    def open(cls, path: str | Path) -> "Recording":
        path = Path(path)
        if not path.is_dir():
            raise RecordingError("recording folder not found", path)
        meta_path = path / "recording.json"
        meta = read_json(meta_path)
        for key in ("fps", "frames"):
            if key not in meta:
                raise RecordingError(f"field {key!r} is missing", meta_path)
        robot_T_left = np.asarray(meta.get("robot_T_left", np.eye(4).tolist()), float)
        if robot_T_left.shape != (4, 4):
            raise RecordingError("robot_T_left must be a 4x4 nested list", meta_path)
        calib = path / "calibration.yaml"
        if not calib.is_file():
            raise CalibrationError("calibration.yaml is missing from the recording", calib)
        camera = StereoCamera.load(calib)
        rec = cls(path, float(meta["fps"]), int(meta["frames"]), camera, robot_T_left, meta)
        # check the image size against the calibration once, on the first left frame
        left = open_source(_find_view(path, "left"))
        first = next(iter(left), None)
        if first is None:
            raise RecordingError("left view has no frames", left.name)
        try:
            camera.check_image_size(first.shape[1], first.shape[0], left.name)
        except CalibrationError as exc:
            raise CalibrationError(str(exc), calib) from None
        return rec

    def stereo(self) -> StereoSource:
        left = open_source(_find_view(self.path, "left"))
        right = open_source(_find_view(self.path, "right"))
        return StereoSource(left, right, self.fps, self.n_frames, str(self.path))

    def frames(self) -> Iterator[tuple[int, float, np.ndarray, np.ndarray]]:
        """Iterate `(index, t, left, right)` over the whole recording."""
        return iter(self.stereo())

    def read_frames(self, indices: list[int] | None = None
                    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Load the frames at `indices` (all when None) into memory."""
        want = None if indices is None else set(int(i) for i in indices)
        L, R = [], []
        for i, _, a, b in self.frames():
            if want is None or i in want:
                L.append(a)
                R.append(b)
            if want is not None and i >= max(want):
                break
        return L, R

    @property
    def audio_path(self) -> Path:
        return self.path / "audio.wav"

    def audio(self, sr: int = AUDIO_RATE) -> tuple[np.ndarray, int]:
        return read_wav(self.audio_path, target_sr=sr)

    @property
    def has_truth(self) -> bool:
        return (self.path / "truth" / "frames.csv").is_file()

    def truth(self) -> Truth:
        if not self.has_truth:
            raise RecordingError("this recording has no truth/ folder (not a studio recording)",
                                 self.path)
        return Truth.load(self.path / "truth")

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_frames) / self.fps


def open_stereo(left: str | Path | int, right: str | Path | int, fps: float | None = None
                ) -> StereoSource:
    """A stereo source from two videos, two image folders or two camera indices."""
    a, b = open_source(left), open_source(right)
    fps = fps or getattr(a, "fps", None) or 25.0
    return StereoSource(a, b, fps)


# --------------------------------------------------------------------------- writing
class RecordingWriter:
    """Write a recording folder atomically: everything goes into a hidden temporary folder
    beside `out`, renamed to `out` by `close()`; an exception leaves any old `out` untouched.

        with RecordingWriter(out, camera, fps, robot_T_left) as w:
            for left, right in frames: w.add(left, right)
            w.set_audio(samples, 16000); w.set_truth(truth)
    """

    def __init__(self, out: str | Path, camera: StereoCamera, fps: float,
                 robot_T_left: np.ndarray, video: str = "mp4", meta: dict | None = None) -> None:
        self.out = Path(out)
        self.camera, self.fps, self.robot_T_left = camera, float(fps), np.asarray(robot_T_left)
        if video not in ("mp4", "png"):
            raise ValueError("video must be 'mp4' or 'png'")
        self.video = video
        self.meta = dict(meta or {})
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", dir=self.out.parent))
        os.chmod(self.tmp, default_mode(directory=True))
        self.n = 0
        self._writers: dict[str, cv2.VideoWriter] = {}
        self._audio: tuple[np.ndarray, int] | None = None
        self._truth: Truth | None = None

    def add(self, left: np.ndarray, right: np.ndarray) -> None:
        w, h = self.camera.image_size
        for view, img in (("left", left), ("right", right)):
            if img.shape[:2] != (h, w):
                raise ValueError(f"{view} frame is {img.shape[1]}x{img.shape[0]}, calibration "
                                 f"says {w}x{h}")
            if self.video == "png":
                d = self.tmp / view
                d.mkdir(exist_ok=True)
                cv2.imwrite(str(d / f"{self.n:06d}.png"), img)
            else:
                vw = self._writers.get(view)
                if vw is None:
                    vw = cv2.VideoWriter(str(self.tmp / f"{view}.mp4"),
                                         cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
                    if not vw.isOpened():
                        raise RecordingError("OpenCV cannot write MP4 here; use video='png'",
                                             self.tmp / f"{view}.mp4")
                    self._writers[view] = vw
                vw.write(np.ascontiguousarray(img))
        self.n += 1

    def set_audio(self, samples: np.ndarray, sr: int = AUDIO_RATE) -> None:
        self._audio = (np.asarray(samples, np.float32), int(sr))

    def set_truth(self, truth: Truth) -> None:
        self._truth = truth

    def close(self) -> Path:
        for vw in self._writers.values():
            vw.release()
        self._writers.clear()
        if self.n == 0:
            raise RecordingError("no frames were added", self.out)
        self.camera.save(self.tmp / "calibration.yaml")
        meta = {"fps": self.fps, "frames": self.n, "units": "metres",
                "robot_T_left": self.robot_T_left.tolist(), **self.meta}
        write_json(self.tmp / "recording.json", meta)
        if self._audio is not None:
            write_wav(self.tmp / "audio.wav", *self._audio)
        if self._truth is not None:
            self._truth.save(self.tmp / "truth")
        if self.out.exists():
            old = self.out.with_name(f".{self.out.name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(self.out, old)
            os.replace(self.tmp, self.out)
            shutil.rmtree(old)
        else:
            os.replace(self.tmp, self.out)
        return self.out

    def abort(self) -> None:
        for vw in self._writers.values():
            vw.release()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
