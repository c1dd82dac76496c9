"""Executing skills on the simulated robot: skill reading, grasp planning, one coarse trial per
object on a moved pose, the judge saying no, and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from demograsp import scene
from demograsp.errors import DemograspError
from demograsp.geometry.transforms import apply_transform, invert_transform, yaw_transform
from demograsp.robot.execute import execute, finger_layout, plan_grasp, plan_hand, read_skill

KIND = {"bottle": "ascending", "box": "descending", "book": "curved"}
BARRETT = {  # the posture stage's packaged table (posture/barrett.toml)
    "cylindrical": {"spread_rad": 0.0, "fingers_rad": [1.45] * 3, "preshape_rad": [0.35] * 3},
    "spherical": {"spread_rad": 1.047, "fingers_rad": [1.3] * 3, "preshape_rad": [0.45] * 3},
    "lateral": {"spread_rad": 0.0, "fingers_rad": [1.05, 1.05, 1.2], "preshape_rad": [0.6] * 3},
}


def min_jerk_skill(obj: str, rng: np.random.Generator) -> dict:
    """A skill whose palm path is a minimum-jerk reach from the demonstrator's side to the
    object's grasp point (scene.ObjectSpec.grasp_height), curved per its approach style."""
    spec = scene.OBJECTS[obj]
    goal = np.array([*spec.default_xy, spec.grasp_height])
    start = np.array([0.95, goal[1] + rng.uniform(-0.05, 0.05), 0.05])
    via = {"ascending": [0.0, 0.03, -0.02], "descending": [0.0, 0.0, 0.25],
           "curved": [0.0, -0.12, 0.14]}[spec.approach]
    via = 0.5 * (start + goal) + np.array(via)
    tau = np.linspace(0, 1, 120)
    u = (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)[:, None]
    path = (1 - u) ** 2 * start + 2 * u * (1 - u) * via + u ** 2 * goal
    pose = {"x": spec.default_xy[0], "y": spec.default_xy[1], "z": 0.0, "yaw": 0.0}
    T = yaw_transform(pose["x"], pose["y"], 0.0, 0.0)
    return {"object": obj, "grasp_type": spec.grasp_type, "barrett": BARRETT[spec.grasp_type],
            "trajectory": path.tolist(),
            "trajectory_object": apply_transform(invert_transform(T), path).tolist(),
            "object_pose": pose, "stats": {}, "version": 1}


def test_read_skill_fills_and_checks_fields(tmp_path):
    rng = np.random.default_rng()
    d = min_jerk_skill("box", rng)
    d.pop("trajectory_object")
    d["object_pose"] = {"x": 0.5, "y": 0.1, "z": 0.0, "yaw": 0.3}
    sk = read_skill(d)
    back = apply_transform(yaw_transform(0.5, 0.1, 0.0, 0.3), sk.trajectory_object)
    assert back == pytest.approx(np.asarray(d["trajectory"]), abs=1e-12)
    p = tmp_path / "s.json"
    bad = dict(d)
    bad.pop("object")
    p.write_text(json.dumps(bad))
    with pytest.raises(DemograspError, match="object"):
        read_skill(p)
    with pytest.raises(DemograspError, match="not found"):
        read_skill(tmp_path / "missing.json")
    bad = dict(d, trajectory=[[0.0, 1.0]])
    with pytest.raises(DemograspError, match="trajectory"):
        read_skill(bad)


def test_finger_layout_matches_urdf_knuckles():
    k, d = finger_layout(0.0)
    assert k == pytest.approx(np.array([[0.025, 0.05], [-0.025, 0.05], [0.0, -0.05]]))
    k, d = finger_layout(np.pi / 2)                     # fingers 1 and 2 face each other
    assert k[:2] == pytest.approx(np.array([[0.075, 0.0], [-0.075, 0.0]]))
    assert d[0] @ d[1] == pytest.approx(-1.0)


def test_hand_plan_falls_back_when_the_book_does_not_fit():
    rng = np.random.default_rng()
    sk = read_skill(min_jerk_skill("book", rng))
    down = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    # palm y along the book's x (long) axis: spread 0 cannot straddle 0.11 m
    hp = plan_hand(scene.OBJECTS["book"], sk, down, False, 0.0)
    assert hp is not None and hp.fallback and hp.spread == pytest.approx(np.pi / 2)
    assert list(hp.used) == [True, True, False]
    bottle = read_skill(min_jerk_skill("bottle", rng))
    side = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]).T
    hp = plan_hand(scene.OBJECTS["bottle"], bottle, side, True, 0.0)
    assert hp is not None and not hp.fallback and hp.spread == 0.0
    assert np.all(hp.preshape < 0.35)                 # limited so the open fingers clear


def test_plan_retargets_with_the_object():
    rng = np.random.default_rng()
    sk = read_skill(min_jerk_skill("box", rng))
    pose = np.array([0.6, 0.05, 0.0, 0.4])
    traj = apply_transform(yaw_transform(*pose), sk.trajectory_object)
    plan = plan_grasp(sk, pose, traj)
    assert plan.style == "top"
    assert plan.grasp[:2] == pytest.approx(pose[:2])
    assert plan.pregrasp == pytest.approx(plan.grasp + [0, 0, 0.15])
    # palm yaw lines up with the box faces
    yaw_palm = np.arctan2(plan.R[1, 1], plan.R[0, 1])
    assert np.cos(4 * (yaw_palm - pose[3])) == pytest.approx(1.0, abs=1e-6)
    assert np.all(plan.path[:, 2] >= plan.grasp[2] - 1e-9)


@pytest.mark.parametrize("obj", ["bottle", "box", "book"])
def test_one_trial_on_a_moved_pose_lifts_and_holds(obj):
    rng = np.random.default_rng()
    sk = min_jerk_skill(obj, rng)
    p = sk["object_pose"]
    pose = [p["x"] + rng.uniform(-0.05, 0.05), p["y"] + rng.uniform(-0.05, 0.05), 0.0,
            rng.uniform(-0.3, 0.3)]
    r = execute(sk, pose, seed=int(rng.integers(1 << 30)))
    assert r.success, (r.reason, pose)
    assert 0.08 < r.lift_m < 0.12
    assert len(r.contacts) >= 2
    assert r.q_arm.shape[1] == 6 and len(r.t) == len(r.q_arm) == len(r.object_xyz)
    # the measured arm followed its command
    err = np.abs(r.q_arm - r.q_arm_cmd)
    assert np.median(err) < 0.01 and err.max() < 0.2


def test_absolute_replay_misses_a_moved_object():
    rng = np.random.default_rng()
    sk = min_jerk_skill("box", rng)
    p = sk["object_pose"]
    r = execute(sk, [p["x"] - 0.12, p["y"] + 0.12, 0.0, 0.0], retarget=False)
    assert not r.success and r.lift_m < 0.05


def test_cli_execute_writes_trials(tmp_path, capsys):
    from demograsp.cli import main

    rng = np.random.default_rng()
    skill = tmp_path / "book.json"
    skill.write_text(json.dumps(min_jerk_skill("book", rng)))
    out = tmp_path / "res.json"
    rc = main(["execute", str(skill), "--object-pose", "0.58,-0.12,0,0.2", "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["success_rate"] == 1.0 and res["trials"][0]["success"] is True
    assert res["trials"][0]["lift_m"] > 0.08
    assert "success rate 1.00" in capsys.readouterr().out
    assert main(["execute", str(tmp_path / "nope.json")]) == 2
    assert main(["execute", str(skill), "--object-pose", "1,2"]) == 2


@pytest.mark.slow
def test_video_and_frame(tmp_path):
    import cv2

    rng = np.random.default_rng()
    r = execute(min_jerk_skill("bottle", rng), video=tmp_path / "run.mp4",
                frame_png=tmp_path / "f.png", video_size=(320, 240))
    cap = cv2.VideoCapture(str(tmp_path / "run.mp4"))
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) > 100
    img = cv2.imread(str(tmp_path / "f.png"))
    assert img.shape == (240, 320, 3) and img.std() > 10
    assert r.success


def test_tactile_centring_follows_a_lateral_perception_error():
    rng = np.random.default_rng()
    sk = min_jerk_skill("bottle", rng)
    p = sk["object_pose"]
    seen = [p["x"], p["y"], 0.0, 0.0]
    dy = rng.choice([-1.0, 1.0]) * rng.uniform(0.010, 0.013)   # beyond the 7 mm finger room
    r = execute(sk, seen, actual_pose=[p["x"], p["y"] + dy, 0.0, 0.0])
    assert r.success, r.reason
    assert r.plan["centering_ticks"] > 0
    assert np.sign(r.plan["centering_offset"][1]) == np.sign(dy)
