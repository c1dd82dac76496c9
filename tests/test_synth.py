"""The demonstration studio: recordings, truth, calibration, determinism, speech timing."""

from __future__ import annotations

import numpy as np
import pytest

from demograsp.cli import main
from demograsp.errors import DemograspError
from demograsp.geometry.transforms import apply_transform, invert_transform
from demograsp.io import read_csv, read_json
from demograsp.recording import TRUTH_FRAME_COLUMNS, Recording

EXTRA_FRAME_COLUMNS = ("demo", "grasp_type", "xl", "yl", "zl", "xr", "yr", "zr", "l_mx", "l_my",
                       "l_cov_xx", "l_cov_xy", "l_cov_yy", "l_area", "r_mx", "r_my", "r_cov_xx",
                       "r_cov_xy", "r_cov_yy", "r_area")


@pytest.fixture(scope="module")
def rec_path(tmp_path_factory):
    """A tiny recording through the CLI (160x120, 10 fps, 2 demos)."""
    out = tmp_path_factory.mktemp("studio") / "rec"
    rc = main(["synth", str(out), "--object", "box", "--demos", "2", "--seed", "7",
               "--size", "160x120", "--fps", "10", "--quiet"])
    assert rc == 0
    return out


def _truth_projection_errors(rec: Recording):
    tr = rec.truth().frames
    p_robot = np.stack([tr["x"], tr["y"], tr["z"]], 1)
    p_left = apply_transform(invert_transform(rec.robot_T_left), p_robot)
    errs = {}
    for view, key in (("left", "l"), ("right", "r")):
        uv = rec.camera.project(p_left, view)
        vis = tr[f"visible_{view}"].astype(bool)
        d = np.hypot(uv[:, 0] - tr[f"{key}x"], uv[:, 1] - tr[f"{key}y"])
        errs[view] = (d[vis], vis)
    return errs


def test_recording_is_complete(rec_path):
    rec = Recording.open(rec_path)
    for name in ("left.mp4", "right.mp4", "audio.wav", "calibration.yaml", "recording.json",
                 "truth/frames.csv", "truth/demos.csv", "truth/objects.csv", "truth/words.csv"):
        assert (rec_path / name).is_file(), name
    assert rec.camera.image_size == (160, 120)
    assert rec.fps == 10.0
    assert 0.09 <= rec.camera.baseline <= 0.12
    tr = rec.truth()
    assert len(tr.frames["frame"]) == rec.n_frames
    for c in TRUTH_FRAME_COLUMNS + EXTRA_FRAME_COLUMNS:
        assert c in tr.frames, c
    assert len(tr.demos["start_s"]) == 2
    assert set(tr.objects["object"]) == {"bottle", "box", "book"}
    n = sum(1 for _ in rec.frames())
    assert n == rec.n_frames
    audio, sr = rec.audio()
    assert sr == 16000 and abs(len(audio) / sr - rec.n_frames / rec.fps) < 0.2
    meta = read_json(rec_path / "recording.json")
    assert np.asarray(meta["robot_T_left"]).shape == (4, 4)


def test_truth_projects_within_one_pixel(rec_path):
    """The 3D palm centre, projected with the *written* calibration and robot_T_left, lands
    within 1 px of the truth's 2D centre on every visible frame, in both views."""
    rec = Recording.open(rec_path)
    errs = _truth_projection_errors(rec)
    for view, (d, vis) in errs.items():
        assert vis.mean() > 0.8, f"hand visible in too few {view} frames"
        assert d.max() < 1.0, (view, d.max())


def test_palm_centre_lies_on_the_hand_mask(rec_path):
    """The rendered hand (segmentation moments) is where the truth says the palm is: the
    projected palm centre lies inside the 2.5-sigma ellipse of the hand mask."""
    tr = Recording.open(rec_path).truth().frames
    for k in ("l", "r"):
        vis = tr[f"visible_{'left' if k == 'l' else 'right'}"].astype(bool) \
            & (tr[f"{k}_area"] > 30)
        d = np.stack([tr[f"{k}x"] - tr[f"{k}_mx"], tr[f"{k}y"] - tr[f"{k}_my"]], 1)[vis]
        cov = np.stack([np.stack([tr[f"{k}_cov_xx"], tr[f"{k}_cov_xy"]], -1),
                        np.stack([tr[f"{k}_cov_xy"], tr[f"{k}_cov_yy"]], -1)], -2)[vis]
        m2 = np.einsum("ni,nij,nj->n", d, np.linalg.inv(cov), d)
        assert np.mean(m2 < 2.5 ** 2) > 0.95, np.sort(m2)[-5:]


def test_demo_timeline_is_consistent(rec_path):
    tr = Recording.open(rec_path).truth()
    d, f = tr.demos, tr.frames
    for i in range(len(d["start_s"])):
        assert d["start_s"][i] < d["start_offset_s"][i] <= d["reach_start_s"][i]
        assert 0.8 <= d["grasp_s"][i] - d["reach_start_s"][i] <= 2.0
        assert d["grasp_s"][i] < d["stop_s"][i] < d["retreat_s"][i] + 0.3
        assert d["retreat_s"][i] < d["end_s"][i]
        if i:
            assert d["start_s"][i] > d["stop_offset_s"][i - 1]
        # the hand is at the grasp point during the pause (tremor only)
        m = (f["t"] > d["grasp_s"][i] + 0.05) & (f["t"] < d["retreat_s"][i] - 0.05)
        p = np.stack([f["x"][m], f["y"][m], f["z"][m]], 1)
        g = np.array([d["grasp_x"][i], d["grasp_y"][i], d["grasp_z"][i]])
        assert m.any() and np.abs(p - g).max() < 0.01
        assert set(f["phase"][m]) == {"grasp"}
        assert set(f["demo"][m]) == {i}
    assert (f["demo"][f["t"] < d["start_s"][0]] == -1).all()


def test_start_stop_times_match_audio_energy(rec_path):
    """Truth start_s/stop_s are where the words are in audio.wav, found independently from
    the signal energy: the word's energy rises 9 dB above the noise floor shortly after the
    truth onset (soft consonants stay under 20 dB-SNR noise for up to ~0.25 s), never before
    it, and the word span is loud."""
    rec = Recording.open(rec_path)
    audio, sr = rec.audio()
    hop = sr // 100
    p = np.mean(audio[:len(audio) // hop * hop].reshape(-1, hop) ** 2, 1)
    e = 10 * np.log10(np.convolve(p, np.ones(3) / 3, "same") + 1e-12)
    floor = np.median(e)
    d = rec.truth().demos
    lags = []
    for on, off in zip(np.concatenate([d["start_s"], d["stop_s"]]),
                       np.concatenate([d["start_offset_s"], d["stop_offset_s"]])):
        k0 = int(on * 100)
        loud = np.nonzero(e[k0 - 30:k0 + 40] > floor + 9)[0]
        assert len(loud), "no word energy near the truth onset"
        lag = (k0 - 30 + loud[0]) / 100 - on
        assert -0.05 <= lag <= 0.25, (on, lag)
        assert e[int(on * 100):int(off * 100)].max() > floor + 15
        lags.append(lag)
    assert np.median(lags) < 0.1


def test_determinism_for_a_seed(tmp_path):
    from demograsp.synth.studio import render_recording

    kw = dict(object="bottle", demos=1, size=(96, 72), fps=5.0, video="png", progress=False)
    a = render_recording(tmp_path / "a", seed=3, **kw)
    b = render_recording(tmp_path / "b", seed=3, **kw)
    c = render_recording(tmp_path / "c", seed=4, **kw)
    for name in ("truth/frames.csv", "truth/demos.csv", "truth/objects.csv", "audio.wav",
                 "calibration.yaml", "left/000010.png", "right/000010.png"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert (a / "truth/frames.csv").read_bytes() != (c / "truth/frames.csv").read_bytes()
    assert (a / "audio.wav").read_bytes() != (c / "audio.wav").read_bytes()


def test_grasp_type_override_and_errors(tmp_path):
    from demograsp.synth.studio import plan_recording

    plan = plan_recording("book", demos=2, seed=1, grasp_type="pinch")
    assert all(r.grasp_type == "pinch" for r in plan.timeline.reaches)
    assert plan_recording("book", demos=1, seed=1).timeline.reaches[0].grasp_type == "lateral"
    with pytest.raises(DemograspError):
        plan_recording("teapot")
    with pytest.raises(DemograspError):
        plan_recording("box", grasp_type="hook")
    assert main(["synth", str(tmp_path / "x"), "--object", "box", "--demos", "0",
                 "--quiet"]) == 2


def test_show_contact_sheet(rec_path, tmp_path):
    import cv2

    out = tmp_path / "sheet.png"
    assert main(["show", str(rec_path), "--out", str(out)]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] == 2 * 160 * 2      # two views at 2x
    assert img.shape[0] > 3 * 120 * 2


def test_synth_objects(tmp_path):
    import cv2

    assert main(["synth-objects", str(tmp_path / "obj"), "--views", "2", "--size",
                 "120x90"]) == 0
    for name in ("bottle", "box", "book"):
        a = cv2.imread(str(tmp_path / "obj" / name / "view_00.png"))
        b = cv2.imread(str(tmp_path / "obj" / name / "view_01.png"))
        assert a.shape == (90, 120, 3)
        assert np.abs(a.astype(int) - b).mean() > 2          # different viewpoints
        assert a.std() > 10                                   # the object is in view
    views = read_csv(tmp_path / "obj" / "box" / "views.csv", ("azimuth_deg",))
    assert len(views["azimuth_deg"]) == 2


@pytest.mark.slow
def test_done_when_command(tmp_path):
    """Issue 2's literal command: 3 demos at 320x240, truth within 1 px in both views."""
    out = tmp_path / "rec"
    assert main(["synth", str(out), "--object", "box", "--demos", "3", "--seed", "7",
                 "--size", "320x240", "--quiet"]) == 0
    rec = Recording.open(out)
    assert len(rec.truth().demos["start_s"]) == 3
    for view, (d, vis) in _truth_projection_errors(rec).items():
        assert vis.mean() > 0.8 and d.max() < 1.0
