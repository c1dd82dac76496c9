"""The whole pipeline: bad input fails cleanly; the demo and `run` work end to end (slow)."""

import json
import shutil

import numpy as np
import pytest

from demograsp.cli import main


@pytest.fixture(scope="module")
def tiny_recording(tmp_path_factory):
    from demograsp.synth.studio import render_recording

    out = tmp_path_factory.mktemp("rec") / "box"
    render_recording(out, object="box", demos=2, seed=11, size=(320, 240), progress=False)
    return out


def _studio_db(tmp_path):
    from demograsp.objects import ObjectDatabase
    from demograsp.synth.objects_views import write_object_views

    views = tmp_path / "views"
    write_object_views(views, n_views=4, seed=0, cylinder_views=12, elevation_deg=(35.0, 55.0), distance_scale=(1.6, 1.9), resample=2.0)
    db = ObjectDatabase(tmp_path / "db")
    for obj in ("bottle", "box", "book"):
        db.add(obj, sorted((views / obj).glob("*.png")))
    return tmp_path / "db"


def test_run_missing_calibration_is_named_and_nothing_is_written(tiny_recording, tmp_path,
                                                                 capsys):
    rec = tmp_path / "rec"
    shutil.copytree(tiny_recording, rec)
    (rec / "calibration.yaml").unlink()
    db = _studio_db(tmp_path)
    rc = main(["run", str(rec), "--objects", str(db), "--library", str(tmp_path / "lib"),
               "--out", str(tmp_path / "work")])
    err = capsys.readouterr().err
    assert rc == 2 and "calibration.yaml" in err and err.count("\n") == 1
    assert not (tmp_path / "lib").exists() and not (tmp_path / "work").exists()


@pytest.mark.slow
def test_run_on_a_recording_that_was_not_bundled(tiny_recording, tmp_path):
    """`demograsp run` on a fresh studio recording: intervals, object, a skill that lifts."""
    from demograsp.recording import Recording

    db = _studio_db(tmp_path)
    assert main(["run", str(tiny_recording), "--objects", str(db), "--library",
                 str(tmp_path / "lib"), "--out", str(tmp_path / "work")]) == 0
    ev = json.loads((tmp_path / "work" / "evaluation.json").read_text())["evaluation"]
    (e,) = ev.values()
    truth = Recording.open(tiny_recording).truth().demos
    assert e["demos_found"] == len(truth["start_s"]) == e["demos_matched"]
    assert e["interval_err_max_s"] <= 0.2
    assert e["objects_right"] == e["demos_truth"]
    trials = json.loads((tmp_path / "work" / "executions" / "box.json").read_text())["trials"]
    assert trials and all(t["success"] for t in trials)


@pytest.mark.slow
def test_demo_end_to_end(tmp_path):
    from test_report import _chromium, screenshot_console

    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    assert (out / "report.html").is_file()
    skills = {p.stem for p in (out / "skills").glob("*.json") if p.stem != "library"}
    assert skills == {"bottle", "box", "book"}
    ev = json.loads((out / "evaluation.json").read_text())
    for obj in ("bottle", "box", "book"):
        trials = ev["executions"][obj]
        assert trials and all(t["success"] for t in trials), (obj, trials)
    for name, e in ev["evaluation"].items():
        assert e["demos_matched"] == e["demos_truth"] == 10, (name, e)
        assert e["objects_right"] == 10, (name, e)
        assert e["track_rmse_m"] < 0.05, (name, e)
    html = (out / "report.html").read_text()
    for fig in ("Fig. 4", "Fig. 5", "Figs. 6", "Execution"):
        assert fig in html
    if _chromium() is not None:
        shot, console = screenshot_console(out / "report.html", tmp_path)
        assert shot.stat().st_size > 20000 and not console, console
