"""The 3D hand track over a whole rendered studio recording, against its ground truth.

Regression for the failure seen on the studio recordings (3D RMSE 10-58 cm, nothing flagged
lost): skin initialisation over the skin-coloured wooden table started on the table, and
during the reach both 2D trackers jumped onto the demonstrator's face (same skin colour, an
epipolar-consistent 3D point) and stayed there. The recording is rendered fresh here (one
demonstration, 320x240); truth is used only to measure.
"""

from __future__ import annotations

import numpy as np
import pytest

from demograsp.recording import Recording
from demograsp.synth.studio import render_recording
from demograsp.scene import hand_workspace
from demograsp.tracking.stereo import track_recording


def demo_errors(path, track) -> tuple[np.ndarray, np.ndarray]:
    """3D error (m) on the frames between each demonstration's start and stop, and at stop."""
    truth = Recording.open(path).truth()
    f, d = truth.frames, truth.demos
    n = len(track.p_robot)
    xyz = np.c_[f["x"], f["y"], f["z"]][:n].astype(float)
    t = np.asarray(f["t"][:n], float)
    err = np.linalg.norm(track.p_robot - xyz, axis=1)
    err = np.where(np.isfinite(err), err, np.inf)        # unknown counts as wrong
    inside = np.zeros(n, bool)
    ends = []
    for a, b in zip(np.asarray(d["start_s"], float), np.asarray(d["stop_s"], float)):
        inside |= (t >= a) & (t <= b)
        ends.append(err[int(np.argmin(np.abs(t - b)))])
    return err[inside], np.array(ends)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "box"
    render_recording(out, object="box", demos=1, seed=99, size=(320, 240), progress=False)
    return out


def test_whole_recording_track_follows_the_hand(recording):
    track = track_recording(recording, progress=False, keep_states=False)
    err, ends = demo_errors(recording, track)
    assert err.size > 20
    assert np.median(err) <= 0.03, f"median 3D error {np.median(err):.3f} m"
    assert np.percentile(err, 95) <= 0.07, f"95th percentile {np.percentile(err, 95):.3f} m"
    assert np.all(ends <= 0.04), f"error at stop {ends}"
    # the output stays where a hand can be: over the table, below the face
    ws = np.asarray(hand_workspace())
    p = track.p_robot[np.all(np.isfinite(track.p_robot), axis=1)]
    assert np.all((p >= ws[:, 0] - 0.05) & (p <= ws[:, 1] + 0.05))


def test_the_stereo_stage_options_matter(recording):
    """The same recording with the workspace check, the matched pairing and the palm offset
    off (the old pipeline apart from initialisation) is worse: they are what bring the
    track to the palm centre."""
    good = track_recording(recording, progress=False, keep_states=False)
    old = track_recording(recording, progress=False, keep_states=False, workspace=None,
                          correspondence="centroid", palm_offset=None)
    e_good, _ = demo_errors(recording, good)
    e_old, _ = demo_errors(recording, old)
    assert np.median(e_good) < np.median(e_old)


def test_palm_fit_through_the_cli_follows_the_hand(recording, tmp_path, capsys):
    """`demograsp track REC --palm-fit 0.5`: the hand-model fit averaged into the track (the
    rendered recording carries the studio's dense segment hints); a bad weight or a recording
    without a segment cloud is refused with the file named."""
    import json
    import shutil

    from demograsp.cli import main
    from demograsp.tracking.stereo import HandTrack

    out = tmp_path / "fit.csv"
    assert main(["track", str(recording), "--out", str(out), "--palm-fit", "0.5"]) == 0
    fitted = HandTrack.read_csv(out)
    err, ends = demo_errors(recording, fitted)
    assert err.size > 20
    assert np.median(err) <= 0.03, f"median 3D error {np.median(err):.3f} m"
    assert np.all(ends <= 0.04), f"error at stop {ends}"
    plain = track_recording(recording, progress=False, keep_states=False)
    both = ~plain.lost_left & ~plain.lost_right & ~fitted.lost_left & ~fitted.lost_right
    moved = np.linalg.norm(fitted.p_robot[both] - plain.p_robot[both], axis=1)
    assert np.nanmedian(moved) > 1e-4           # the fit did change the track

    # fitted every 3rd frame (the default: every frame): a track of its own, as close
    assert main(["track", str(recording), "--out", str(tmp_path / "every3.csv"),
                 "--palm-fit", "0.5", "--palm-fit-every", "3"]) == 0
    every3 = HandTrack.read_csv(tmp_path / "every3.csv")
    err3, _ends = demo_errors(recording, every3)
    assert np.median(err3) <= 0.03, f"median 3D error {np.median(err3):.3f} m"
    assert np.nanmedian(np.linalg.norm(every3.p_robot[both] - fitted.p_robot[both],
                                       axis=1)) > 1e-4

    assert main(["track", str(recording), "--out", str(tmp_path / "x.csv"),
                 "--palm-fit", "1.5"]) == 2
    assert main(["track", str(recording), "--out", str(tmp_path / "x.csv"),
                 "--palm-fit", "0.5", "--palm-fit-every", "0"]) == 2
    assert "--palm-fit-every" in capsys.readouterr().err
    other = tmp_path / "visible"
    shutil.copytree(recording, other)
    meta = json.loads((other / "recording.json").read_text())
    meta["tracking"]["hand_point"] = "visible"
    (other / "recording.json").write_text(json.dumps(meta))
    assert main(["track", str(other), "--out", str(tmp_path / "y.csv"),
                 "--palm-fit", "0.5"]) == 2
    msg = capsys.readouterr().err
    assert "--palm-fit" in msg and "recording.json" in msg
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "y.csv").exists()


def test_a_hinted_fit_gives_way_to_an_explicit_pairing(recording, tmp_path):
    """A recording whose hints ask for the hand-model fit (the studio's at 640x480) tracked
    with a pairing that builds no segment cloud: the hinted fit is dropped, not an error; the
    fit asked for explicitly with that pairing is still refused."""
    import json
    import shutil

    from demograsp.synth.studio import PALM_FIT_HINTS

    asks = tmp_path / "asks"
    shutil.copytree(recording, asks)
    meta = json.loads((asks / "recording.json").read_text())
    meta["tracking"].update(PALM_FIT_HINTS)
    (asks / "recording.json").write_text(json.dumps(meta))
    hinted = track_recording(asks, progress=False, keep_states=False)
    plain = track_recording(recording, progress=False, keep_states=False)
    both = ~hinted.lost_left & ~hinted.lost_right & ~plain.lost_left & ~plain.lost_right
    assert both.sum() > 10
    # the hint is taken where it can be: the fit moves the track
    assert np.nanmedian(np.linalg.norm(hinted.p_robot[both] - plain.p_robot[both],
                                       axis=1)) > 1e-4
    frames = 60
    a = track_recording(asks, progress=False, keep_states=False, max_frames=frames,
                        correspondence="centroid")
    b = track_recording(recording, progress=False, keep_states=False, max_frames=frames,
                        correspondence="centroid")
    assert np.allclose(a.p_robot, b.p_robot, equal_nan=True)     # the hinted fit dropped
    with pytest.raises(ValueError, match="palm_fit"):
        track_recording(asks, progress=False, keep_states=False, max_frames=frames,
                        correspondence="centroid", palm_fit=0.5)
