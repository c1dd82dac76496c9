"""Studio motion: minimum-jerk paths, approach styles, timeline, postures (no rendering)."""

from __future__ import annotations

import numpy as np
import pytest

from demograsp import scene
from demograsp.synth import hand
from demograsp.synth.motion import (GRASP_ORIENTATION, grasp_target, hand_frame, minimum_jerk,
                                    min_jerk_profile, plan_timeline, surface_exit)


def test_minimum_jerk_without_via_matches_the_closed_form():
    rng = np.random.default_rng()
    p0, p1 = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
    path = minimum_jerk(p0, p1, n=200)
    s = min_jerk_profile(np.linspace(0, 1, 200))
    expected = p0 + s[:, None] * (p1 - p0)
    assert np.abs(path - expected).max() < 0.02 * np.linalg.norm(p1 - p0)
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1)
    peak = np.argmax(speed)
    assert 80 < peak < 120                                    # bell-shaped, peak mid-way
    assert speed[0] < 0.02 * speed[peak] and speed[-1] < 0.02 * speed[peak]


def test_minimum_jerk_passes_the_via_point():
    rng = np.random.default_rng()
    for _ in range(5):
        p0, p1, via = rng.uniform(-1, 1, (3, 3))
        frac = rng.uniform(0.3, 0.7)
        path = minimum_jerk(p0, p1, via, frac, n=121)
        assert np.allclose(path[0], p0) and np.allclose(path[-1], p1)
        assert np.allclose(path[int(round(frac * 120))], via)
        jerk = np.diff(path, 3, axis=0)
        straight = minimum_jerk(p0, p1, n=121)
        # with a via point the path is still smooth: no jerk spike beyond a few times the
        # straight path's
        assert np.abs(jerk).max() < 50 * np.abs(np.diff(straight, 3, axis=0)).max() + 1e-3


def test_hand_frame_is_a_rotation():
    rng = np.random.default_rng()
    n, f = rng.normal(size=(2, 3))
    R = hand_frame(n, f)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1)
    assert np.allclose(R[:, 2], n / np.linalg.norm(n))


@pytest.mark.parametrize("name", list(scene.OBJECTS))
def test_grasp_target_touches_the_object(name):
    spec = scene.OBJECTS[name]
    pose = (0.55, 0.02, 0.0, 0.3)
    for gt in ("cylindrical", "spherical"):              # palm-contact grasps
        R = hand_frame(*GRASP_ORIENTATION[gt])
        palm = grasp_target(name, pose, gt, R)
        # moving a little further along the palm normal enters the object
        inside = palm + 0.006 * R[:, 2]
        back = surface_exit(name, pose, inside, -R[:, 2])
        assert np.linalg.norm(back - palm) < 0.01
        assert palm[2] >= spec.grasp_height - 1e-6 or gt == "cylindrical"


@pytest.mark.parametrize("obj", list(scene.OBJECTS))
def test_timeline_per_object(obj):
    rng = np.random.default_rng()
    pose = (*scene.OBJECTS[obj].default_xy, 0.0, 0.0)
    tl = plan_timeline(obj, pose, 4, rng, distractors=["okay", "star"])
    prev_end = 0.0
    for r in tl.reaches:
        assert r.start_word_s >= prev_end
        assert r.start_word_s < r.reach_start_s < r.grasp_s < r.retreat_s < r.end_s
        assert 0.8 <= r.grasp_s - r.reach_start_s <= 2.0
        assert r.grasp_s + 0.2 <= r.stop_word_s <= r.retreat_s
        path = r.reach_path
        assert np.allclose(path[-1], r.grasp_point)
        z_end = r.grasp_point[2]
        if r.approach == "descending":                    # the box: from above
            assert path[:, 2].max() > z_end + 0.1
            assert path[-40, 2] > z_end + 0.01            # still coming down near the end
            assert (np.diff(path[-40:, 2]) < 1e-9).all()
        elif r.approach == "ascending":                   # the bottle: from below
            assert path[len(path) // 2, 2] < z_end
        else:                                             # the book: a high arc
            assert path[len(path) // 2, 2] > max(path[0, 2], z_end) + 0.08
        prev_end = r.end_s
    assert tl.duration_s > tl.reaches[-1].end_s
    words = [w for _, w in tl.words]
    assert words.count("start") == 4 and words.count("stop") == 4
    t = np.linspace(0, tl.duration_s, 400)
    st = tl.evaluate(t)
    assert st["pos"].shape == (400, 3) and st["posture"].shape == (400, len(hand.JOINTS))
    assert (st["pos"][:, 2] > 0.008).all()                # the palm stays above the table
    assert set(st["phase"]) == {"rest", "reach", "grasp", "retreat"}


def test_preshaping_opens_then_closes():
    rng = np.random.default_rng()
    tl = plan_timeline("bottle", (0.55, 0.1, 0.0, 0.0), 1, rng)
    r = tl.reaches[0]
    t = np.linspace(r.reach_start_s, r.grasp_s, 50, endpoint=False)
    a = tl.evaluate(t)["aperture"]
    assert (np.diff(a) >= -1e-9).all() and a[0] < 0.05 and a[-1] > 0.8
    mid = tl.evaluate(np.array([(r.reach_start_s + r.grasp_s) / 2]))["aperture"][0]
    assert 0.2 < mid < 0.8                                # pre-shaped, not yet closed


def test_four_distinct_postures():
    vecs = {g: hand.posture_vector(g) for g in scene.GRASP_TYPES}
    for i, a in enumerate(scene.GRASP_TYPES):
        for b in scene.GRASP_TYPES[i + 1:]:
            assert np.abs(vecs[a] - vecs[b]).max() > 0.3, (a, b)
    q = hand.preshape("pinch", np.array([0.0, 1.0]))
    assert np.allclose(q[0], hand.posture_vector("open"))
    assert np.allclose(q[1], vecs["pinch"])
