"""A calibrated stereo pair in OpenCV's conventions.

Calibration file: OpenCV FileStorage YAML with `image_width`, `image_height`, `K1`, `D1`, `K2`,
`D2`, `R`, `T` (p_right = R p_left + T, metres, as `cv2.stereoCalibrate` returns) and optional
`rms`. Points are (N, 2) pixels (x = column, y = row) and (N, 3) metres in the left camera frame.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from demograsp.errors import CalibrationError

_REQUIRED = ("image_width", "image_height", "K1", "D1", "K2", "D2", "R", "T")


@dataclass
class StereoCamera:
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    image_size: tuple[int, int]       # (width, height)
    rms: float | None = None

    def __post_init__(self) -> None:
        self.K1 = np.asarray(self.K1, float).reshape(3, 3)
        self.K2 = np.asarray(self.K2, float).reshape(3, 3)
        self.D1 = np.asarray(self.D1, float).reshape(-1)
        self.D2 = np.asarray(self.D2, float).reshape(-1)
        self.R = np.asarray(self.R, float).reshape(3, 3)
        self.T = np.asarray(self.T, float).reshape(3)
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))

    # ----------------------------------------------------------------- file format
    @classmethod
    def load(cls, path: str | Path) -> "StereoCamera":
        path = Path(path)
        if not path.is_file():
            raise CalibrationError("calibration file not found", path)
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        if not fs.isOpened():
            raise CalibrationError("not a readable OpenCV FileStorage file", path)
        try:
            values = {}
            for key in _REQUIRED:
                node = fs.getNode(key)
                if node.empty():
                    raise CalibrationError(f"field {key!r} is missing", path)
                values[key] = node.real() if key.startswith("image_") else node.mat()
                if values[key] is None:
                    raise CalibrationError(f"field {key!r} is not a matrix", path)
            rms_node = fs.getNode("rms")
            rms = None if rms_node.empty() else float(rms_node.real())
        finally:
            fs.release()
        try:
            return cls(values["K1"], values["D1"], values["K2"], values["D2"], values["R"],
                       values["T"], (values["image_width"], values["image_height"]), rms)
        except ValueError as exc:
            raise CalibrationError(f"malformed matrix: {exc}", path) from None

    def save(self, path: str | Path) -> None:
        """Write atomically (temporary file in the same folder, then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".yaml", dir=path.parent)
        os.close(fd)
        try:
            fs = cv2.FileStorage(tmp, cv2.FILE_STORAGE_WRITE)
            fs.write("image_width", int(self.image_size[0]))
            fs.write("image_height", int(self.image_size[1]))
            fs.write("K1", self.K1)
            fs.write("D1", self.D1.reshape(1, -1))
            fs.write("K2", self.K2)
            fs.write("D2", self.D2.reshape(1, -1))
            fs.write("R", self.R)
            fs.write("T", self.T.reshape(3, 1))
            if self.rms is not None:
                fs.write("rms", float(self.rms))
            fs.release()
            from demograsp.io import default_mode

            os.chmod(tmp, default_mode())
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)

    @classmethod
    def ideal(cls, image_size: tuple[int, int] = (640, 480), hfov_deg: float = 60.0,
              baseline: float = 0.10) -> "StereoCamera":
        """A distortion-free parallel pair (right camera `baseline` metres along the left's +x):
        the virtual stereo head used for synthetic data and tests."""
        w, h = int(image_size[0]), int(image_size[1])
        f = 0.5 * w / np.tan(np.radians(hfov_deg) / 2.0)
        K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
        return cls(K, np.zeros(5), K.copy(), np.zeros(5), np.eye(3),
                   np.array([-float(baseline), 0.0, 0.0]), (w, h))

    # ----------------------------------------------------------------- geometry
    @property
    def P1(self) -> np.ndarray:
        """3x4 projection matrix of the left camera (left frame = world)."""
        return self.K1 @ np.hstack([np.eye(3), np.zeros((3, 1))])

    @property
    def P2(self) -> np.ndarray:
        return self.K2 @ np.hstack([self.R, self.T.reshape(3, 1)])

    @property
    def baseline(self) -> float:
        return float(np.linalg.norm(self.T))

    def left_to_right(self, p_left: np.ndarray) -> np.ndarray:
        return np.asarray(p_left, float).reshape(-1, 3) @ self.R.T + self.T

    def project(self, p_left: np.ndarray, view: str = "left") -> np.ndarray:
        """Project (N, 3) points in the left camera frame into `view` ('left'|'right'), with
        distortion. Returns (N, 2) pixels."""
        p = np.asarray(p_left, float).reshape(-1, 3)
        if view == "left":
            rvec, tvec, K, D = np.zeros(3), np.zeros(3), self.K1, self.D1
        elif view == "right":
            rvec, tvec, K, D = cv2.Rodrigues(self.R)[0].ravel(), self.T, self.K2, self.D2
        else:
            raise ValueError(f"view must be 'left' or 'right', not {view!r}")
        if not p.size:
            return np.zeros((0, 2))
        uv, _ = cv2.projectPoints(p, rvec, tvec, K, D)
        return uv.reshape(-1, 2)

    def undistort(self, uv: np.ndarray, view: str = "left") -> np.ndarray:
        """Remove lens distortion from pixel points (N, 2), keeping pixel units."""
        K, D = (self.K1, self.D1) if view == "left" else (self.K2, self.D2)
        uv = np.asarray(uv, float).reshape(-1, 1, 2)
        if not np.any(D):
            return uv.reshape(-1, 2).copy()
        # more iterations than cv2.undistortPoints' default 5: strong lenses (the OpenCV
        # sample's k1 = -0.27) otherwise leave ~0.05 px near the image corners
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
        return cv2.undistortPoints(uv, K, D, R=None, P=K, criteria=crit).reshape(-1, 2)

    def triangulate(self, uv_left: np.ndarray, uv_right: np.ndarray) -> np.ndarray:
        """Linear triangulation (cv2.triangulatePoints) of corresponding pixels -> (N, 3) left
        camera frame, metres."""
        a = self.undistort(uv_left, "left")
        b = self.undistort(uv_right, "right")
        if not len(a):
            return np.zeros((0, 3))
        X = cv2.triangulatePoints(self.P1, self.P2, a.T.astype(float), b.T.astype(float))
        return (X[:3] / X[3]).T

    def check_image_size(self, width: int, height: int, source: str | Path) -> None:
        if (int(width), int(height)) != self.image_size:
            raise CalibrationError(
                f"calibration is for {self.image_size[0]}x{self.image_size[1]} images but "
                f"{source} has {width}x{height}")
