"""Live capture through the same interfaces, with a fake device replaying a recording."""

import numpy as np

from demograsp.cli import main
from demograsp.geometry import StereoCamera
from demograsp.recording import Recording, RecordingWriter, open_stereo
from demograsp.live import ReplayMicrophone, record


def _make(tmp_path, n=8, fps=10.0):
    rng = np.random.default_rng()
    K = np.array([[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]])
    cam = StereoCamera(K, np.zeros(5), K, np.zeros(5), np.eye(3), [-0.1, 0, 0], (32, 24))
    imgs = rng.integers(0, 255, (n, 2, 24, 32, 3), dtype=np.uint8)
    audio = rng.uniform(-0.3, 0.3, int(n / fps * 16000)).astype(np.float32)
    with RecordingWriter(tmp_path / "src", cam, fps, np.eye(4), video="png") as w:
        for a, b in imgs:
            w.add(a, b)
        w.set_audio(audio)
    return cam, imgs, audio


def test_record_replayed_device(tmp_path):
    cam, imgs, audio = _make(tmp_path)
    src = tmp_path / "src"
    stereo = open_stereo(src / "left", src / "right", fps=10.0)
    out = record(tmp_path / "out", stereo, cam, mic=ReplayMicrophone(audio), max_frames=5,
                 video="png", progress=False)
    rec = Recording.open(out)
    assert rec.n_frames == 5
    frames = list(rec.frames())
    assert all(np.array_equal(f[2], imgs[i, 0]) for i, f in enumerate(frames))
    x, sr = rec.audio()
    assert len(x) == 8000          # 5 frames at 10 fps = 0.5 s
    assert np.max(np.abs(x - audio[:8000])) < 1e-3


def test_record_cli_and_calibration_mismatch(tmp_path, capsys):
    cam, imgs, audio = _make(tmp_path)
    src = tmp_path / "src"
    rc = main(["record", str(tmp_path / "o"), "--left", str(src / "left"), "--right",
               str(src / "right"), "--calibration", str(src / "calibration.yaml"),
               "--mic-replay", str(src / "audio.wav"), "--fps", "10", "--png"])
    assert rc == 0 and Recording.open(tmp_path / "o").n_frames == 8
    K = np.eye(3)
    StereoCamera(K, np.zeros(5), K, np.zeros(5), np.eye(3), [-0.1, 0, 0], (64, 48)).save(
        tmp_path / "bad.yaml")
    rc = main(["record", str(tmp_path / "o2"), "--left", str(src / "left"), "--right",
               str(src / "right"), "--calibration", str(tmp_path / "bad.yaml"), "--png"])
    assert rc == 2 and "64x48" in capsys.readouterr().err
    assert not (tmp_path / "o2").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".o2")]


def test_live_tracking_of_a_replayed_studio_recording(tmp_path):
    """A studio recording replayed as two cameras: the online tracker follows the hand."""
    from demograsp.live import track_stream
    from demograsp.synth.studio import render_recording

    rec_path = render_recording(tmp_path / "rec", object="box", demos=1, seed=5,
                                size=(320, 240), progress=False)
    rec = Recording.open(rec_path)
    stereo = open_stereo(rec_path / "left.mp4", rec_path / "right.mp4", fps=rec.fps)
    from demograsp.tracking.stereo import tracking_hints

    cols = track_stream(stereo, rec.camera, rec.robot_T_left, progress=False,
                        hints=tracking_hints(rec.meta))
    truth = rec.truth().frames
    n = len(cols["frame"])
    assert n == rec.n_frames
    est = np.c_[cols["x"], cols["y"], cols["z"]]
    gt = np.c_[truth["x"], truth["y"], truth["z"]][:n]
    vis = (truth["visible_left"][:n] > 0) & (truth["visible_right"][:n] > 0)
    ok = vis & np.all(np.isfinite(est), axis=1)
    assert ok.sum() > 0.8 * vis.sum()
    err = np.linalg.norm(est[ok] - gt[ok], axis=1)
    assert np.median(err) < 0.05, np.median(err)
