"""The resumable stage runner keeps finished work and re-runs only what changed."""

import pytest

from demograsp.stages import StageRunner


def test_resume_skips_finished_and_reruns_changed(tmp_path):
    calls = []

    def make(path, text):
        def fn():
            calls.append(path.name)
            path.write_text(text)
        return fn

    r = StageRunner(tmp_path, log=None)
    assert r.run("a", [tmp_path / "a.txt"], make(tmp_path / "a.txt", "1"), key="k1")
    with pytest.raises(KeyboardInterrupt):
        r.run("b", [tmp_path / "b.txt"], lambda: (_ for _ in ()).throw(KeyboardInterrupt()))
    r2 = StageRunner(tmp_path, log=None)
    assert not r2.run("a", [tmp_path / "a.txt"], make(tmp_path / "a.txt", "2"), key="k1")
    assert (tmp_path / "a.txt").read_text() == "1"
    assert r2.run("b", [tmp_path / "b.txt"], make(tmp_path / "b.txt", "b"))
    assert r2.run("a", [tmp_path / "a.txt"], make(tmp_path / "a.txt", "3"), key="k2")
    assert calls == ["a.txt", "b.txt", "a.txt"]
    assert StageRunner(tmp_path, resume=False, log=None).run(
        "a", [tmp_path / "a.txt"], make(tmp_path / "a.txt", "4"), key="k2")


def test_stage_must_write_its_outputs(tmp_path):
    with pytest.raises(RuntimeError, match="did not write"):
        StageRunner(tmp_path, log=None).run("x", [tmp_path / "x"], lambda: None)
