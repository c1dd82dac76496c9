"""GraspSkill JSON, the skill library (atomic, locked) and the learn / show-skill commands."""

from __future__ import annotations

import json
import multiprocessing as mp
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from demograsp.cli import main
from demograsp.errors import DemograspError
from demograsp.io import write_csv, write_json
from demograsp.learning.reaches import minimum_jerk_reaches
from demograsp.learning.skill import (GraspSkill, SkillLibrary, approach_direction,
                                      barrett_for_grasp, learn_skill)

SPEC_KEYS = {"object", "grasp_type", "barrett", "trajectory", "trajectory_object",
             "object_pose", "stats", "version"}


def make_skill(name: str, rng: np.random.Generator, n: int = 20) -> GraspSkill:
    traj = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0) + [0.8, 0.0, 0.2]
    pose = {"x": float(rng.uniform(0.4, 0.7)), "y": float(rng.uniform(-0.2, 0.2)), "z": 0.0,
            "yaw": float(rng.uniform(-3, 3))}
    return GraspSkill(object=name, grasp_type="cylindrical",
                      barrett={"spread_rad": 0.0, "fingers_rad": [1.0, 1.0, 1.0]},
                      trajectory=traj, object_pose=pose, stats={"demonstrations": 1})


# ------------------------------------------------------------------ GraspSkill
def test_skill_roundtrip_and_object_frame(tmp_path):
    rng = np.random.default_rng()
    sk = make_skill("bottle", rng)
    p = tmp_path / "s.json"
    sk.save(p)
    d = json.loads(p.read_text())
    assert SPEC_KEYS <= set(d) and d["version"] == 1
    assert set(d["barrett"]) >= {"spread_rad", "fingers_rad"}
    assert len(d["barrett"]["fingers_rad"]) == 3
    assert set(d["object_pose"]) == {"x", "y", "z", "yaw"}
    back = GraspSkill.load(p)
    np.testing.assert_allclose(back.trajectory, sk.trajectory, atol=1e-6)
    np.testing.assert_allclose(back.trajectory_object, sk.trajectory_object, atol=1e-6)
    # moving the object moves the trajectory rigidly with it
    T = back.robot_T_object
    np.testing.assert_allclose(back.trajectory_for_pose(back.object_pose), back.trajectory,
                               atol=1e-5)
    moved = back.trajectory_for_pose({**back.object_pose, "x": back.object_pose["x"] + 0.1})
    np.testing.assert_allclose(moved - back.trajectory, np.tile([0.1, 0, 0], (len(moved), 1)),
                               atol=1e-5)
    # the object-frame trajectory really is in the object frame
    p_obj = (sk.trajectory - T[:3, 3]) @ T[:3, :3]
    np.testing.assert_allclose(sk.trajectory_object, p_obj, atol=1e-9)


def test_skill_errors_name_the_file_and_field(tmp_path):
    p = tmp_path / "bad.json"
    write_json(p, {"object": "box", "grasp_type": "pinch"})
    with pytest.raises(DemograspError, match="bad.json.*missing"):
        GraspSkill.load(p)
    good = make_skill("box", np.random.default_rng(0)).to_dict()
    good["trajectory"] = [[0, 0]]
    write_json(p, good)
    with pytest.raises(DemograspError, match="trajectory"):
        GraspSkill.load(p)
    newer = make_skill("box", np.random.default_rng(0)).to_dict()
    newer["version"] = 99
    write_json(p, newer)
    with pytest.raises(DemograspError, match="version"):
        GraspSkill.load(p)


def test_approach_direction_is_the_final_heading():
    t = np.linspace(0, 1, 50)[:, None]
    traj = np.concatenate([np.hstack([t, 0 * t, 0 * t]), np.hstack([0 * t + 1, 0 * t, -t])])
    np.testing.assert_allclose(approach_direction(traj), [0, 0, -1], atol=1e-9)


def test_learn_skill_defaults(tmp_path):
    demos = minimum_jerk_reaches("descending", 5, 60, seed=2)
    sk = learn_skill(demos, "box", grid=8)
    assert sk.grasp_type == "spherical"                     # scene default for the box
    assert sk.barrett == barrett_for_grasp("spherical")
    ends = np.mean([d[-1] for d in demos], axis=0)
    assert sk.object_pose["z"] == 0.0
    assert sk.object_pose["x"] == pytest.approx(ends[0])
    assert sk.object_pose["y"] == pytest.approx(ends[1])
    assert sk.approach[2] < -0.5                           # descending onto the box
    assert {"dtw_mean_m", "max_nearest_m", "demo_spread_m"} <= set(sk.fit)
    assert {"demonstrations", "points", "states", "iterations", "seconds"} <= set(sk.stats)
    with pytest.raises(DemograspError, match="grasp type"):
        learn_skill(demos, "box", grasp_type="fist", grid=6)


# ------------------------------------------------------------------ library
def _writer(root: str, prefix: str, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    lib = SkillLibrary(root)
    for i in range(n):
        lib.put(make_skill(f"{prefix}{i}", rng))
        lib.put(make_skill("shared", rng))         # both processes update the same skill


def test_two_processes_writing_at_once_lose_no_skill(tmp_path):
    root = tmp_path / "lib"
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(str(root), p, 15, k))
             for k, p in enumerate(("a", "b"))]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    lib = SkillLibrary(root)
    names = set(lib.objects())
    assert names == {f"a{i}" for i in range(15)} | {f"b{i}" for i in range(15)} | {"shared"}
    # every read-modify-write of the shared skill's revision counted: none was lost
    assert json.loads((root / "shared.json").read_text())["revision"] == 30
    index = json.loads((root / "library.json").read_text())
    assert set(index["skills"]) == names and index["version"] == 1
    for name in names:
        assert lib.get(name).object == name
    assert not list(root.glob(".*.json*"))                 # no temporary files left


def test_crash_before_rename_leaves_the_old_library(tmp_path):
    root = tmp_path / "lib"
    old = make_skill("book", np.random.default_rng(1))
    SkillLibrary(root).put(old)
    before = (root / "book.json").read_text()
    script = textwrap.dedent(f"""
        import os, numpy as np
        sys_path = {str(Path(__file__).parent)!r}
        import sys; sys.path.insert(0, sys_path)
        from test_learning_skill import make_skill
        from demograsp.learning.skill import SkillLibrary
        def crash(*a, **k):
            os._exit(9)                 # the process dies after writing the temp file
        os.replace = crash
        SkillLibrary({str(root)!r}).put(make_skill("book", np.random.default_rng(2)))
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 9, r.stderr
    assert (root / "book.json").read_text() == before
    lib = SkillLibrary(root)
    np.testing.assert_allclose(lib.get("book").trajectory, old.trajectory, atol=1e-6)
    assert lib.objects() == ["book"]
    # the next write succeeds and bumps the revision
    lib.put(make_skill("book", np.random.default_rng(3)))
    assert json.loads((root / "book.json").read_text())["revision"] == 2


def test_library_errors(tmp_path):
    lib = SkillLibrary(tmp_path / "lib")
    with pytest.raises(DemograspError, match="no skill"):
        lib.get("bottle")
    (tmp_path / "file").write_text("x")
    with pytest.raises(DemograspError, match="folder"):
        SkillLibrary(tmp_path / "file")


# ------------------------------------------------------------------ CLI
def _write_demo_csvs(folder: Path, demos, with_t: bool = True) -> list[str]:
    paths = []
    for k, d in enumerate(demos):
        cols = {"x": d[:, 0], "y": d[:, 1], "z": d[:, 2]}
        if with_t:
            cols = {"t": np.arange(len(d)) / 25.0, **cols}
        p = folder / f"demo{k}.csv"
        write_csv(p, cols)
        paths.append(str(p))
    return paths


def test_cli_learn_from_csv_and_show_skill(tmp_path, capsys):
    demos = minimum_jerk_reaches("ascending", 6, 70, seed=5)
    paths = _write_demo_csvs(tmp_path, demos[:3]) + _write_demo_csvs(
        tmp_path / "n", demos[3:], with_t=False)
    out = tmp_path / "bottle.json"
    rc = main(["learn", *paths, "--object", "bottle", "--out", str(out), "--grid", "10",
               "--object-pose", "0.55,0.12,0,0.3"])
    assert rc == 0
    sk = GraspSkill.load(out)
    assert sk.object == "bottle" and sk.grasp_type == "cylindrical"
    assert sk.object_pose == {"x": 0.55, "y": 0.12, "z": 0.0, "yaw": 0.3}
    assert len(sk.demonstrations) == 6 and sk.stats["demonstrations"] == 6
    png = tmp_path / "fig.png"
    assert main(["show-skill", str(out), "--out", str(png)]) == 0
    assert png.stat().st_size > 20_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_cli_learn_from_demos_json_into_library(tmp_path):
    recs = []
    for obj, kind, pose in (("book", "curved", (0.55, -0.14, 0.0, 0.0)),
                            ("box", "descending", (0.55, 0.0, 0.0, 0.5))):
        for k, d in enumerate(minimum_jerk_reaches(kind, 4, 60, seed=7)):
            recs.append({"object": obj, "object_pose": dict(zip("x y z yaw".split(), pose)),
                         "grasp_type": "pinch" if obj == "box" else "lateral",
                         "barrett": {"spread_rad": 0.5, "fingers_rad": [1, 1, 1]},
                         "trajectory": d.tolist(), "t": (np.arange(len(d)) / 25).tolist()})
    recs.append({**recs[0], "object": None})          # unassigned: skipped, not an error
    demos_json = tmp_path / "demos.json"
    write_json(demos_json, {"demonstrations": recs})
    lib_dir = tmp_path / "lib"
    assert main(["learn", "--demos", str(demos_json), "--library", str(lib_dir),
                 "--grid", "8"]) == 0
    lib = SkillLibrary(lib_dir)
    assert sorted(lib.objects()) == ["book", "box"]
    box = lib.get("box")
    assert box.grasp_type == "pinch" and box.barrett["spread_rad"] == 0.5
    assert box.object_pose["yaw"] == pytest.approx(0.5)
    assert box.stats["demonstrations"] == 4


def test_cli_learn_errors_exit_2(tmp_path, capsys):
    assert main(["learn", "--object", "bottle", "--out", str(tmp_path / "x.json")]) == 2
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["learn", str(bad), "--object", "bottle", "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "missing column" in err
    good = _write_demo_csvs(tmp_path, minimum_jerk_reaches("ascending", 2, 30))
    assert main(["learn", *good, "--object", "bottle", "--out", str(tmp_path / "x.json"),
                 "--object-pose", "1,2"]) == 2
    assert "X,Y,Z,YAW" in capsys.readouterr().err
