"""PA10-6C + BH8 model and kinematics: FK against published lengths, IK on fresh random
configurations, limits, reachability, and the MJCF's units and objects."""

from __future__ import annotations

import numpy as np
import pytest

from demograsp import scene
from demograsp.robot.arm import (ARM_JOINTS, FLANGE_TO_PALM, HOME_Q, LINK_LENGTHS, Arm,
                                 load_model, reachable, rotation_angle, rotation_log)


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm()


def test_fk_straight_up_matches_published_lengths(arm):
    T = arm.fk(np.zeros(6))
    total = (LINK_LENGTHS["base_to_shoulder"] + LINK_LENGTHS["upper_arm"]
             + LINK_LENGTHS["forearm"] + LINK_LENGTHS["wrist_to_flange"])
    assert T[:3, 3] == pytest.approx([0.0, 0.0, total + FLANGE_TO_PALM], abs=1e-9)
    assert arm.fk(np.zeros(6), site="flange")[:3, 3] == pytest.approx([0, 0, total], abs=1e-9)
    assert T[:3, 3][2] == pytest.approx(0.317 + 0.45 + 0.48 + 0.07 + 0.0754, abs=1e-9)


def test_fk_link_lengths_hold_in_any_posture(arm):
    rng = np.random.default_rng()
    for _ in range(10):
        p = arm.fk_points(arm.random_q(rng))
        assert np.linalg.norm(p["S2"]) == pytest.approx(0.317, abs=1e-9)
        assert np.linalg.norm(p["E1"] - p["S2"]) == pytest.approx(0.45, abs=1e-9)
        assert np.linalg.norm(p["W1"] - p["E1"]) == pytest.approx(0.48, abs=1e-9)
        assert np.linalg.norm(p["flange"] - p["W1"]) == pytest.approx(0.07, abs=1e-9)
        assert np.linalg.norm(p["palm"] - p["flange"]) == pytest.approx(0.0754, abs=1e-9)


def test_ik_reaches_fresh_random_poses_within_1mm_1deg(arm):
    seed = int(np.random.SeedSequence().entropy % 2 ** 32)
    rng = np.random.default_rng(seed)
    for _ in range(25):
        q_true = arm.random_q(rng)
        target = arm.fk(q_true)
        res = arm.ik(target, rng=rng)                    # cold start
        got = arm.fk(res.q)
        assert np.linalg.norm(got[:3, 3] - target[:3, 3]) < 1e-3, f"seed {seed}"
        assert rotation_angle(got[:3, :3], target[:3, :3]) < np.deg2rad(1.0), f"seed {seed}"
        assert np.all(res.q >= arm.lower - 1e-12) and np.all(res.q <= arm.upper + 1e-12)


def test_ik_warm_start_along_a_path_and_position_only(arm):
    rng = np.random.default_rng()
    q = HOME_Q.copy()
    p0 = arm.fk(q)[:3, 3]
    for p in p0 + np.linspace(0, 1, 10)[:, None] * rng.uniform(-0.1, 0.1, 3):
        T = arm.fk(q)
        T[:3, 3] = p
        res = arm.ik(T, q0=q, restarts=0)
        assert res.success
        q = res.q
    target = np.array([0.5, -0.2, 0.15])
    res = arm.ik(target, approach=np.array([0.0, 0.0, -1.0]))
    T = arm.fk(res.q)
    assert np.linalg.norm(T[:3, 3] - target) < 1e-3
    assert T[:3, 2] @ np.array([0.0, 0.0, -1.0]) > np.cos(np.deg2rad(1.0))


def test_ik_reports_failure_out_of_reach(arm):
    res = arm.ik(np.array([1.6, 0.0, 0.3]), restarts=2)
    assert not res.success and res.pos_err > 0.3


def test_reachable_mask(arm):
    rng = np.random.default_rng()
    # postures 0.2 rad inside the joint limits: a point reached only at a limit lies on the
    # workspace's edge, where the IK's random restarts can miss it (Arm.reachable)
    inside = np.array([arm.fk(arm.random_q(rng, margin=0.2))[:3, 3] for _ in range(8)])
    far = rng.uniform(-1, 1, (4, 3))
    far = far / np.linalg.norm(far, axis=1, keepdims=True) * 1.5 + [0, 0, 0.317]
    mask = reachable(np.vstack([inside, far]))
    assert mask.shape == (12,) and mask.dtype == bool
    assert mask[:8].all() and not mask[8:].any()
    # over the table, palm pointing down: the table's middle is reachable
    down = reachable(np.array([[0.55, 0.0, 0.15], [0.55, 0.2, 0.2]]), approach=[0, 0, -1])
    assert down.all()


def test_rotation_log_roundtrip():
    rng = np.random.default_rng()
    for _ in range(20):
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, np.pi - 1e-3) / np.linalg.norm(w)
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        th = np.linalg.norm(w)
        R = np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K
        assert rotation_log(R) == pytest.approx(w, abs=1e-6)


def test_mjcf_limits_in_radians_and_objects_from_scene():
    m = load_model(tuple(scene.OBJECTS))
    deg = {"S1": 177, "S2": 94, "E1": 137, "E2": 255, "W1": 165, "W2": 255}
    for j in ARM_JOINTS:
        assert m.joint(j).range == pytest.approx([-np.deg2rad(deg[j]), np.deg2rad(deg[j])],
                                                 abs=2e-3)
    for f in ("F1", "F2", "F3"):
        assert m.joint(f"{f}_prox").range == pytest.approx([0.0, 2.44])
        assert m.joint(f"{f}_dist").range == pytest.approx([0.0, 0.84])
    assert m.joint("F1_spread").range == pytest.approx([0.0, np.pi], abs=1e-4)
    for name, spec in scene.OBJECTS.items():
        g = m.geom(f"obj_{name}")
        assert m.body_mass[g.bodyid[0]] == pytest.approx(spec.mass)
        assert g.friction[0] == pytest.approx(spec.friction)
        if spec.shape == "cylinder":
            assert g.size[:2] == pytest.approx([spec.size[0], spec.size[1] / 2])
        else:
            assert g.size == pytest.approx(np.array(spec.size) / 2)
    # the table top is z = 0 and does not touch the robot's base
    t = m.geom("table")
    assert t.pos[2] + t.size[2] == pytest.approx(scene.TABLE_TOP_Z)
    assert t.pos[0] - t.size[0] > 0.09 + 0.05
