"""Round trip of the recording format and its error paths."""

import json

import numpy as np
import pytest

from demograsp.errors import CalibrationError, DemograspError, RecordingError
from demograsp.geometry import StereoCamera
from demograsp.recording import Recording, RecordingWriter, Truth, open_stereo


def _camera(w=64, h=48):
    K = np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]])
    return StereoCamera(K, np.zeros(5), K, np.zeros(5), np.eye(3), [-0.1, 0, 0], (w, h))


def _truth(n):
    t = np.arange(n) / 10.0
    frames = {c: np.zeros(n) for c in ("x", "y", "z", "lx", "ly", "rx", "ry")}
    frames.update(frame=np.arange(n), t=t, visible_left=np.ones(n, int),
                  visible_right=np.ones(n, int))
    demos = {"start_s": [0.1], "stop_s": [0.5], "object": ["box"], "grasp_type": ["spherical"]}
    objects = {"object": ["box"], "x": [0.5], "y": [0.0], "z": [0.0], "yaw": [0.3]}
    return Truth(frames, demos, objects)


@pytest.mark.parametrize("video", ["png", "mp4"])
def test_round_trip(tmp_path, video):
    rng = np.random.default_rng()
    cam = _camera()
    n = 6
    imgs = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(2 * n)]
    audio = rng.uniform(-0.5, 0.5, 16000).astype(np.float32)
    with RecordingWriter(tmp_path / "rec", cam, 10.0, np.eye(4), video=video) as w:
        for i in range(n):
            w.add(imgs[2 * i], imgs[2 * i + 1])
        w.set_audio(audio, 16000)
        w.set_truth(_truth(n))
    rec = Recording.open(tmp_path / "rec")
    assert rec.n_frames == n and rec.fps == 10.0
    np.testing.assert_allclose(rec.camera.K1, cam.K1)
    got = list(rec.frames())
    assert [g[0] for g in got] == list(range(n))
    np.testing.assert_allclose([g[1] for g in got], np.arange(n) / 10.0)
    if video == "png":   # lossless
        for i, (_, _, a, b) in enumerate(got):
            assert np.array_equal(a, imgs[2 * i]) and np.array_equal(b, imgs[2 * i + 1])
    x, sr = rec.audio()
    assert sr == 16000 and np.max(np.abs(x - audio)) < 1e-3
    tr = rec.truth()
    assert tr.demos["object"][0] == "box" and tr.object_pose("box")[3] == pytest.approx(0.3)
    assert list(tr.frames["frame"]) == list(range(n))


def test_errors_name_the_file(tmp_path):
    cam = _camera()
    with RecordingWriter(tmp_path / "rec", cam, 10.0, np.eye(4), video="png") as w:
        for _ in range(3):
            w.add(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64, 3), np.uint8))
    rec = tmp_path / "rec"
    # mismatched frame counts
    (rec / "right" / "000002.png").unlink()
    with pytest.raises(RecordingError, match="different frame counts"):
        Recording.open(rec).stereo()
    # calibration of another image size
    _camera(80, 60).save(rec / "calibration.yaml")
    with pytest.raises(CalibrationError, match="calibration.yaml"):
        Recording.open(rec)
    (rec / "calibration.yaml").unlink()
    with pytest.raises(CalibrationError, match="calibration.yaml"):
        Recording.open(rec)
    (rec / "recording.json").write_text("{not json")
    with pytest.raises(DemograspError, match="recording.json"):
        Recording.open(rec)


def test_crash_keeps_old_recording(tmp_path):
    cam = _camera()
    with RecordingWriter(tmp_path / "rec", cam, 10.0, np.eye(4), video="png") as w:
        w.add(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(RuntimeError):
        with RecordingWriter(tmp_path / "rec", cam, 5.0, np.eye(4), video="png") as w:
            w.add(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64, 3), np.uint8))
            raise RuntimeError("crash halfway")
    assert json.loads((tmp_path / "rec" / "recording.json").read_text())["fps"] == 10.0
    assert [p.name for p in tmp_path.iterdir()] == ["rec"]


def test_open_stereo_from_image_folders(tmp_path):
    import cv2
    for view in ("l", "r"):
        (tmp_path / view).mkdir()
        for i in range(4):
            cv2.imwrite(str(tmp_path / view / f"{i:03d}.png"), np.full((8, 8, 3), i, np.uint8))
    src = open_stereo(tmp_path / "l", tmp_path / "r", fps=20)
    got = list(src)
    assert len(got) == 4 and got[3][1] == pytest.approx(0.15) and got[3][2][0, 0, 0] == 3


def test_calibration_yaml_round_trip(tmp_path):
    rng = np.random.default_rng()
    K = np.array([[rng.uniform(300, 900), 0, 320], [0, rng.uniform(300, 900), 240], [0, 0, 1]])
    cam = StereoCamera(K, rng.normal(0, 0.01, 5), K * 1.01, rng.normal(0, 0.01, 5),
                       np.eye(3), rng.normal(0, 0.1, 3), (640, 480), rms=0.42)
    cam.save(tmp_path / "c.yaml")
    back = StereoCamera.load(tmp_path / "c.yaml")
    for a in ("K1", "D1", "K2", "D2", "R", "T"):
        np.testing.assert_allclose(getattr(back, a), getattr(cam, a))
    assert back.image_size == (640, 480) and back.rms == pytest.approx(0.42)


def test_written_files_are_not_private(tmp_path):
    """Atomic writes go through mkstemp (mode 0600); the result must get the usual mode."""
    import os
    import stat

    cam = _camera()
    with RecordingWriter(tmp_path / "rec", cam, 10.0, np.eye(4), video="png") as w:
        w.add(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64, 3), np.uint8))
    mask = os.umask(0)
    os.umask(mask)
    for p in (tmp_path / "rec", tmp_path / "rec" / "recording.json",
              tmp_path / "rec" / "calibration.yaml"):
        mode = stat.S_IMODE(p.stat().st_mode)
        want = (0o777 if p.is_dir() else 0o666) & ~mask
        assert mode == want, (p, oct(mode))
