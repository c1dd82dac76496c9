"""Stereo calibration from chessboard image pairs (SPEC §1 `calibration.yaml`; issue 4).

OpenCV's chessboard detector (`findChessboardCorners` + `cornerSubPix`) finds the inner corners
in every pair; each camera is calibrated alone (`calibrateCamera`), then `stereoCalibrate` with
the intrinsics fixed gives R, T (p_right = R p_left + T). The report carries the stereo RMS and
per-pair, per-view reprojection errors so that a bad pair can be spotted and removed.
A pair whose board is not found in both images is refused with a `CalibrationError` naming the
files, or skipped (with a warning in the report) when `skip_bad=True`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from demograsp.errors import CalibrationError
from demograsp.geometry.camera import StereoCamera

ImageLike = str | Path | np.ndarray

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
_STEREO_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)


@dataclass
class CalibrationReport:
    """What a calibration measured: overall RMS (px) and per-pair errors for the pairs used."""

    rms: float                                   # stereoCalibrate RMS, px, both views
    rms_left: float                              # calibrateCamera RMS of each camera alone
    rms_right: float
    pairs: list[str]                             # "left_name | right_name" per pair used
    pair_errors: np.ndarray                      # (n_pairs, 2) RMS px per pair: left, right
    skipped: list[str] = field(default_factory=list)   # pairs left out and why
    board: tuple[int, int] = (9, 6)
    square: float = 0.025

    def to_dict(self) -> dict:
        return {"rms": self.rms, "rms_left": self.rms_left, "rms_right": self.rms_right,
                "board": list(self.board), "square": self.square,
                "pairs": [{"pair": p, "err_left": float(e[0]), "err_right": float(e[1])}
                          for p, e in zip(self.pairs, self.pair_errors)],
                "skipped": list(self.skipped)}

    def table(self) -> str:
        """A human-readable table: one line per pair, then the totals."""
        lines = [f"{'pair':<48} {'left px':>8} {'right px':>8}"]
        for p, e in zip(self.pairs, self.pair_errors):
            lines.append(f"{p[-48:]:<48} {e[0]:8.3f} {e[1]:8.3f}")
        lines.append(f"stereo RMS {self.rms:.4f} px  (left alone {self.rms_left:.4f}, "
                     f"right alone {self.rms_right:.4f}); {len(self.pairs)} pairs used")
        for s in self.skipped:
            lines.append(f"skipped: {s}")
        return "\n".join(lines)


def board_points(board: tuple[int, int], square: float) -> np.ndarray:
    """(cols*rows, 3) float32 chessboard inner-corner positions on the z = 0 plane, metres,
    in the order `findChessboardCorners` reports them (row by row)."""
    cols, rows = int(board[0]), int(board[1])
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2)
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = grid * float(square)
    return obj


def _load_gray(img: ImageLike) -> tuple[np.ndarray, str]:
    if isinstance(img, np.ndarray):
        a = img
        name = f"<array {a.shape[1]}x{a.shape[0]}>"
    else:
        name = str(img)
        a = cv2.imread(name, cv2.IMREAD_COLOR)
        if a is None:
            raise CalibrationError("cannot read image", name)
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(a.astype(np.uint8)), name


def find_corners(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel chessboard inner corners (N, 1, 2) float32, or None when not found."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, tuple(int(b) for b in board), flags=flags)
    if not ok or corners is None:
        return None
    return cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), _SUBPIX_CRITERIA)


def calibrate_stereo(left_images: Sequence[ImageLike], right_images: Sequence[ImageLike],
                     board: tuple[int, int] = (9, 6), square: float = 0.025,
                     skip_bad: bool = False, min_pairs: int = 3
                     ) -> tuple[StereoCamera, CalibrationReport]:
    """Calibrate a stereo pair from chessboard views.

    `left_images[i]` and `right_images[i]` are the same moment seen by both cameras (paths or
    BGR/gray arrays). `board` = inner corners (columns, rows); `square` = edge length in metres,
    so T comes out in metres. Returns the camera (with `rms`) and a `CalibrationReport`.
    """
    if len(left_images) != len(right_images):
        raise CalibrationError(f"{len(left_images)} left images but {len(right_images)} right "
                               "images; calibration needs pairs")
    if not len(left_images):
        raise CalibrationError("no calibration images given")
    if square <= 0:
        raise CalibrationError(f"square size must be positive metres, got {square}")
    obj = board_points(board, square)
    pts_l, pts_r, names, skipped, bad = [], [], [], [], []
    size: tuple[int, int] | None = None
    for li, ri in zip(left_images, right_images):
        gl, nl = _load_gray(li)
        gr, nr = _load_gray(ri)
        for g, n in ((gl, nl), (gr, nr)):
            s = (g.shape[1], g.shape[0])
            if size is None:
                size = s
            elif s != size:
                raise CalibrationError(f"image is {s[0]}x{s[1]} but the first image is "
                                       f"{size[0]}x{size[1]}", n)
        cl, cr = find_corners(gl, board), find_corners(gr, board)
        if cl is None or cr is None:
            where = " and ".join(n for n, c in ((nl, cl), (nr, cr)) if c is None)
            msg = f"{board[0]}x{board[1]} chessboard not found in {where}"
            bad.append(msg)
            continue
        pts_l.append(cl)
        pts_r.append(cr)
        names.append(f"{Path(nl).name} | {Path(nr).name}")
    if bad:
        if not skip_bad:
            raise CalibrationError("; ".join(bad) + " (remove these pairs, or pass --skip-bad)")
        for msg in bad:
            warnings.warn(f"skipping pair: {msg}", stacklevel=2)
        skipped.extend(bad)
    if len(pts_l) < min_pairs:
        raise CalibrationError(f"only {len(pts_l)} usable pairs; need at least {min_pairs}")
    assert size is not None
    objs = [obj] * len(pts_l)
    rms_l, K1, D1, _, _ = cv2.calibrateCamera(objs, pts_l, size, None, None)
    rms_r, K2, D2, _, _ = cv2.calibrateCamera(objs, pts_r, size, None, None)
    out = cv2.stereoCalibrateExtended(
        objs, pts_l, pts_r, K1, D1, K2, D2, size, None, None,
        flags=cv2.CALIB_FIX_INTRINSIC, criteria=_STEREO_CRITERIA)
    rms, K1, D1, K2, D2, R, T = out[:7]
    per_view = np.asarray(out[-1], float).reshape(-1, 2)
    cam = StereoCamera(K1, D1, K2, D2, R, np.asarray(T).reshape(3), size, float(rms))
    report = CalibrationReport(float(rms), float(rms_l), float(rms_r), names, per_view,
                               skipped, (int(board[0]), int(board[1])), float(square))
    return cam, report


def parse_board(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6) inner corners (columns, rows)."""
    try:
        a, b = text.lower().split("x")
        cols, rows = int(a), int(b)
    except ValueError:
        raise CalibrationError(f"board must look like 9x6 (inner corners), got {text!r}") \
            from None
    if cols < 2 or rows < 2:
        raise CalibrationError(f"board needs at least 2x2 inner corners, got {text!r}")
    return cols, rows
