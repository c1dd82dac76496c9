"""Stereo calibration on OpenCV's real chessboard pairs, the YAML round trip, bad pairs, the CLI,
and triangulation of projected random points."""

from __future__ import annotations

import glob
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from demograsp.cli import main
from demograsp.errors import CalibrationError
from demograsp.geometry.calibration import calibrate_stereo, parse_board
from demograsp.geometry.camera import StereoCamera

DATA = Path(__file__).parent / "data" / "opencv_stereo_calib"
LEFT = sorted(glob.glob(str(DATA / "left*.jpg")))
RIGHT = sorted(glob.glob(str(DATA / "right*.jpg")))


@pytest.fixture(scope="module")
def calibrated() -> tuple[StereoCamera, object]:
    return calibrate_stereo(LEFT, RIGHT, board=(9, 6), square=0.025)


def test_real_pairs_rms_and_report(calibrated):
    cam, rep = calibrated
    assert len(LEFT) == len(RIGHT) == 13
    assert rep.rms <= 0.6 and cam.rms == pytest.approx(rep.rms)
    assert len(rep.pairs) == 13 and rep.pair_errors.shape == (13, 2)
    assert np.all(rep.pair_errors > 0) and np.all(rep.pair_errors < 2.0)
    # per-pair errors are consistent with the overall RMS
    assert np.sqrt(np.mean(rep.pair_errors ** 2)) == pytest.approx(rep.rms, rel=0.05)
    # the sample's baseline is about 3.34 squares along -x (README), here 25 mm squares
    assert cam.T[0] == pytest.approx(-3.34 * 0.025, rel=0.03)
    assert abs(cam.T[1]) < 0.005 and abs(cam.T[2]) < 0.005
    assert cam.K1[0, 0] == pytest.approx(536, rel=0.02)
    assert np.allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-9)
    assert "stereo RMS" in rep.table()


def test_square_size_scales_translation_only(calibrated):
    cam, _ = calibrated
    cam2, rep2 = calibrate_stereo(LEFT[:6], RIGHT[:6], square=0.05)
    cam1, rep1 = calibrate_stereo(LEFT[:6], RIGHT[:6], square=0.025)
    assert cam2.T == pytest.approx(2 * cam1.T, rel=1e-4)
    assert cam2.K1 == pytest.approx(cam1.K1, rel=1e-6)
    assert rep2.rms == pytest.approx(rep1.rms, rel=1e-4)


def test_yaml_round_trip(calibrated, tmp_path):
    cam, _ = calibrated
    path = tmp_path / "calibration.yaml"
    cam.save(path)
    back = StereoCamera.load(path)
    for name in ("K1", "D1", "K2", "D2", "R", "T"):
        np.testing.assert_allclose(getattr(back, name), getattr(cam, name), rtol=1e-12,
                                   atol=1e-15)
    assert back.image_size == cam.image_size == (640, 480)
    assert back.rms == pytest.approx(cam.rms)
    # OpenCV's own reader sees the same fields
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert int(fs.getNode("image_width").real()) == 640
    np.testing.assert_allclose(fs.getNode("T").mat().ravel(), cam.T)
    fs.release()
    rng = np.random.default_rng()
    p = rng.uniform([-0.2, -0.2, 0.5], [0.2, 0.2, 1.5], (20, 3))
    np.testing.assert_allclose(back.project(p, "right"), cam.project(p, "right"), atol=1e-9)


def test_pair_without_board_is_refused_with_file_names(tmp_path):
    blank = tmp_path / "blank_left.png"
    cv2.imwrite(str(blank), np.full((480, 640, 3), 128, np.uint8))
    with pytest.raises(CalibrationError) as err:
        calibrate_stereo(LEFT[:4] + [str(blank)], RIGHT[:5])
    assert "blank_left.png" in str(err.value) and "chessboard not found" in str(err.value)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cam, rep = calibrate_stereo(LEFT[:4] + [str(blank)], RIGHT[:5], skip_bad=True)
    assert len(rep.pairs) == 4 and len(rep.skipped) == 1
    assert "blank_left.png" in rep.skipped[0]
    assert any("blank_left.png" in str(w.message) for w in caught)
    assert cam.rms < 1.0            # 4 pairs, one of them pair 02 (the sample's worst)


def test_mismatched_sizes_and_counts_are_refused(tmp_path):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(LEFT[0]), (320, 240)))
    with pytest.raises(CalibrationError, match="small.png"):
        calibrate_stereo([LEFT[0], str(small)], RIGHT[:2])
    with pytest.raises(CalibrationError, match="pairs"):
        calibrate_stereo(LEFT[:3], RIGHT[:2])
    with pytest.raises(CalibrationError, match="9x6"):
        parse_board("nine")


def test_cli_writes_yaml_and_reports(tmp_path, capsys):
    out = tmp_path / "calib.yaml"
    rc = main(["calibrate", str(DATA / "left0*.jpg"), str(DATA / "right0*.jpg"),
               "--board", "9x6", "--square", "0.025", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "stereo RMS" in text and "left01.jpg | right01.jpg" in text
    cam = StereoCamera.load(out)
    assert cam.rms is not None and cam.rms < 0.6
    rc = main(["calibrate", str(tmp_path / "none*.png"), str(DATA / "right0*.jpg"),
               "--out", str(tmp_path / "x.yaml")])
    assert rc == 2
    assert "no files match" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_triangulation_recovers_projected_random_points(calibrated, seed):
    """Fresh random 3D points in front of both cameras, projected with the real (distorted)
    calibration, are triangulated back to within a micrometre-scale error."""
    cam, _ = calibrated
    rng = np.random.default_rng(seed)
    p = rng.uniform([-0.15, -0.1, 0.4], [0.15, 0.1, 1.2], (50, 3))
    uv_l, uv_r = cam.project(p, "left"), cam.project(p, "right")
    inside = np.all((uv_l > 20) & (uv_l < [620, 460]) & (uv_r > 20) & (uv_r < [620, 460]), 1)
    back = cam.triangulate(uv_l[inside], uv_r[inside])
    np.testing.assert_allclose(back, p[inside], atol=1e-5)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_triangulation_ideal_pair(seed):
    rng = np.random.default_rng(seed)
    cam = StereoCamera.ideal((640, 480), hfov_deg=rng.uniform(40, 80),
                             baseline=rng.uniform(0.05, 0.3))
    p = rng.uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 3.0], (30, 3))
    back = cam.triangulate(cam.project(p, "left"), cam.project(p, "right"))
    np.testing.assert_allclose(back, p, atol=1e-8 * 1e3)


def test_cli_bad_pair_error_and_skip(tmp_path, capsys):
    import shutil

    for i, (a, b) in enumerate(zip(LEFT[:4], RIGHT[:4])):
        shutil.copy(a, tmp_path / f"left{i}.jpg")
        shutil.copy(b, tmp_path / f"right{i}.jpg")
    cv2.imwrite(str(tmp_path / "left9.jpg"), np.full((480, 640, 3), 90, np.uint8))
    shutil.copy(RIGHT[5], tmp_path / "right9.jpg")
    args = ["calibrate", str(tmp_path / "left*.jpg"), str(tmp_path / "right*.jpg"),
            "--out", str(tmp_path / "c.yaml")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "left9.jpg" in err and "--skip-bad" in err and err.count("\n") == 1
    assert not (tmp_path / "c.yaml").exists()
    assert main(args + ["--skip-bad", "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert "skipped:" in out and "left9.jpg" in out
    import json
    rep = json.loads((tmp_path / "r.json").read_text())
    assert len(rep["pairs"]) == 4 and len(rep["skipped"]) == 1
