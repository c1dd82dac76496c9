"""`demograsp track` on an image folder: one CSV row per frame with the fixed columns."""

import cv2
import numpy as np

from demograsp.cli import main
from demograsp.io import read_csv
from demograsp.tracking.procedural import make_sequence

COLUMNS = ("frame", "x", "y", "cov_xx", "cov_xy", "cov_yy", "score", "lost", "iterations")


def _folder(tmp_path, n=12):
    seq = make_sequence(n, size=(320, 240), seed=11, background="grey")
    d = tmp_path / "frames"
    d.mkdir()
    for i, f in enumerate(seq.frames):
        cv2.imwrite(str(d / f"{i:06d}.png"), f)
    return d, seq


def test_track_folder_skin_init(tmp_path):
    d, seq = _folder(tmp_path)
    out = tmp_path / "track.csv"
    assert main(["track", str(d), "--out", str(out)]) == 0
    cols = read_csv(out, required=COLUMNS)
    assert len(cols["frame"]) == len(seq.frames)
    assert np.array_equal(cols["frame"], np.arange(len(seq.frames)))
    err = np.hypot(cols["x"] - seq.center[:, 0], cols["y"] - seq.center[:, 1])
    assert np.all(err < 3.0) and not cols["lost"].any()


def test_track_folder_box_init_colour(tmp_path):
    d, seq = _folder(tmp_path, 6)
    ys, xs = np.nonzero(seq.masks[0])
    box = f"{xs.min() - 5},{ys.min() - 5},{xs.max() - xs.min() + 10},{ys.max() - ys.min() + 10}"
    out = tmp_path / "t.csv"
    assert main(["track", str(d), "--out", str(out), "--init", box, "--features", "color"]) == 0
    cols = read_csv(out)
    assert np.hypot(cols["x"][-1] - seq.center[-1, 0], cols["y"][-1] - seq.center[-1, 1]) < 3


def test_track_errors_exit_2(tmp_path, capsys):
    d, _ = _folder(tmp_path, 3)
    assert main(["track", str(d), "--out", str(tmp_path / "x.csv"), "--init", "1,2,3"]) == 2
    assert main(["track", str(tmp_path / "missing.mp4"), "--out", str(tmp_path / "y.csv")]) == 2
    err = capsys.readouterr().err
    assert "--init" in err and "missing.mp4" in err


def test_show_tracking_writes_both_figures(tmp_path):
    out = tmp_path / "figs"
    assert main(["show-tracking", "--out", str(out), "--frames", "8"]) == 0
    for name in ("fig4_color_vs_texture.png", "fig5_weights.png"):
        img = cv2.imread(str(out / name))
        assert img is not None and img.shape[0] > 100 and img.std() > 5
