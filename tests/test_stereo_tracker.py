"""StereoHandTracker / track_recording / HandTrack on a rendered stereo scene with known truth:
a shaded skin-coloured ball following the real DFKI hand path, ~1 m from a virtual stereo pair
(the silhouette of a sphere, rendered by ray casting in each camera)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from demograsp.geometry.camera import StereoCamera
from demograsp.geometry.transforms import apply_transform, make_transform
from demograsp.io import read_csv
from demograsp.recording import RecordingWriter
from demograsp.tracking.procedural import SKIN_BGR, grey_background
from demograsp.tracking.stereo import (CSV_COLUMNS, HandTrack, StereoHandTracker,
                                       epipolar_distance, estimate_offset, static_sigma,
                                       stuck_since, track_recording)
from test_stereo_filter import load_mocap

RADIUS = 0.045


def render_ball(cam: StereoCamera, p_left: np.ndarray, view: str, bg: np.ndarray,
                rng: np.random.Generator, radius: float = RADIUS) -> np.ndarray:
    """Ray-cast a Lambert-shaded skin-coloured sphere (centre p_left, left camera frame)."""
    K = cam.K1 if view == "left" else cam.K2
    c = p_left if view == "left" else cam.left_to_right(p_left)[0]
    img = bg.copy()
    H, W = img.shape[:2]
    uv = K @ c
    uv = uv[:2] / uv[2]
    r = K[0, 0] * radius / c[2] * 1.3 + 3
    x0, x1 = int(max(uv[0] - r, 0)), int(min(uv[0] + r + 1, W))
    y0, y1 = int(max(uv[1] - r, 0)), int(min(uv[1] + r + 1, H))
    if x1 <= x0 or y1 <= y0:
        return img
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(float)
    d = np.stack([(xx - K[0, 2]) / K[0, 0], (yy - K[1, 2]) / K[1, 1], np.ones_like(xx)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    b = d @ c
    disc = b * b - (c @ c - radius ** 2)
    hit = disc > 0
    n = (d * (b - np.sqrt(np.maximum(disc, 0)))[..., None] - c) / radius
    light = np.array([0.3, -0.5, -0.8]) / np.linalg.norm([0.3, -0.5, -0.8])
    shade = np.clip(0.55 + 0.45 * (n @ light), 0, 1)
    col = np.asarray(SKIN_BGR, float) * shade[..., None] + rng.normal(0, 2, hit.shape + (3,))
    img[y0:y1, x0:x1][hit] = np.clip(col[hit], 0, 255).astype(np.uint8)
    return img


def ball_path(n: int) -> np.ndarray:
    p = load_mocap()[::4][:n]
    p = p - p.mean(0)
    return p[:, [1, 2, 0]] * np.array([1.0, -1.0, 1.0]) + np.array([0.0, 0.05, 1.0])


@pytest.fixture(scope="module")
def scene():
    size = (320, 240)
    cam = StereoCamera.ideal(size, 60.0, 0.10)
    rng = np.random.default_rng(0)
    bg = grey_background(size[1], size[0], rng)
    path = ball_path(80)
    frames = [(render_ball(cam, p, "left", bg, rng), render_ball(cam, p, "right", bg, rng))
              for p in path]
    return cam, path, frames, bg


def run(tracker, frames):
    out = []
    for left, right in frames:
        out.append(tracker.start(left, right) if not tracker.started
                   else tracker.update(left, right))
    return out


def test_epipolar_distance(scene):
    cam = StereoCamera.ideal((640, 480), 60.0, 0.12)
    rng = np.random.default_rng()
    p = rng.uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 2.0], (40, 3))
    ul, ur = cam.project(p, "left"), cam.project(p, "right")
    assert np.all(epipolar_distance(cam, ul, ur) < 1e-6)
    dy = rng.uniform(-30, 30, 40)
    np.testing.assert_allclose(epipolar_distance(cam, ul, ur + np.c_[np.zeros(40), dy]),
                               np.abs(dy), atol=1e-6)


@pytest.mark.parametrize("use_filter", [False, True])
def test_tracks_the_ball_in_3d(scene, use_filter):
    cam, path, frames, _ = scene
    T = make_transform(np.eye(3), [0.1, -0.2, 0.5])
    states = run(StereoHandTracker(cam, T, filter=use_filter, seed=0), frames)
    assert states[0].started
    p = np.array([s.p_robot for s in states])
    err = np.linalg.norm(p - apply_transform(T, path), axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.015 and err.max() < 0.04
    assert not any(s.lost_left or s.lost_right for s in states)
    assert all(s.epipolar_px < 3.0 for s in states)
    conf = np.array([s.confidence for s in states])
    assert np.all((conf > 0) & (conf <= 1))


def test_start_refuses_epipolar_inconsistent_views(scene):
    cam, path, frames, bg = scene
    rng = np.random.default_rng(1)
    shifted = path[0] + np.array([0.0, 0.12, 0.0])       # right view sees it 12 cm lower
    right = render_ball(cam, shifted, "right", bg, rng)
    tr = StereoHandTracker(cam, epipolar_tol=8.0)
    st = tr.start(frames[0][0], right)
    assert not st.started and not tr.started
    assert "epipolar" in tr.last_rejection
    st = tr.start(frames[0][0], bg.copy())
    assert not st.started and "no skin blob in right" in tr.last_rejection
    assert tr.start(*frames[0]).started


def test_occluded_view_is_lost_and_the_filter_goes_on(scene):
    cam, path, frames, bg = scene
    occl = [(l, bg.copy() if 40 <= k < 48 else r) for k, (l, r) in enumerate(frames)]
    states = run(StereoHandTracker(cam, filter=True, seed=0), occl)
    lost_r = np.array([s.lost_right for s in states])
    assert lost_r[41:48].all() and not lost_r[:40].any()
    assert not any(s.lost_left for s in states)
    p = np.array([s.p_left for s in states])
    assert np.all(np.isfinite(p))
    err = np.linalg.norm(p - path, axis=1)
    assert err[40:48].max() < 0.08
    assert np.nanmean([s.confidence for s in states[41:48]]) < \
        np.nanmean([s.confidence for s in states[30:40]])
    assert np.isnan(states[44].p_raw_robot).all()
    # the right tracker re-acquires the ball once it is back
    assert not lost_r[-10:].any()
    assert np.sqrt(np.mean(err[-10:] ** 2)) < 0.02



def test_start_refuses_two_regions_that_are_not_one_surface(scene):
    """Two start regions on one image row (they pass the epipolar check of a rectified pair)
    whose disparity is 15-22 px off the left region's dense disparity are refused (a random
    frame and offset); the true pair starts, and with the check off the wrong one does too.
    (The check searches 4 tolerances around the pair's own disparity, 24 px at 320 wide: a
    pair more than that off cannot see the true surface, by design.)"""
    cam, path, frames, bg = scene
    rng = np.random.default_rng()
    k = int(rng.integers(0, len(frames)))
    uv_l, uv_r = cam.project(path[k][None], "left")[0], cam.project(path[k][None], "right")[0]
    r = cam.K1[0, 0] * RADIUS / path[k][2]
    cov = np.eye(2) * (0.5 * r) ** 2
    # the right region moved left: 15-22 px more disparity, a point 0.5-0.65 m away (inside
    # the depth range; moved right it would be farther than the range allows)
    wrong = uv_r - np.array([rng.uniform(15, 22), 0.0])
    tr = StereoHandTracker(cam)
    st = tr.start(frames[k][0], frames[k][1], (uv_l, cov), (wrong, cov))
    assert not st.started and "not one surface" in tr.last_rejection
    assert tr.start(frames[k][0], frames[k][1], (uv_l, cov), (uv_r, cov)).started
    off = StereoHandTracker(cam, pair_disparity_tol=0)
    assert off.start(frames[k][0], frames[k][1], (uv_l, cov), (wrong, cov)).started


def test_regrow_restarts_a_track_held_on_part_of_the_hand(scene):
    """Trackers started on a small part of the ball (a random frame; a 2 px ellipse inside
    it) are restarted on the skin detection of the whole ball by `regrow`; a track of the
    whole ball, or with the check off, is left alone."""
    cam, path, frames, bg = scene
    rng = np.random.default_rng()
    k = int(rng.integers(5, len(frames)))
    uv_l, uv_r = cam.project(path[k][None], "left")[0], cam.project(path[k][None], "right")[0]
    r = cam.K1[0, 0] * RADIUS / path[k][2]
    small = np.eye(2) * 2.0 ** 2
    recent = (list(f[0] for f in frames[k - 4:k + 1]), list(f[1] for f in frames[k - 4:k + 1]))
    for area in (0.0, 0.003):       # the ball shows 64 cm^2, a hand about 150
        tr = StereoHandTracker(cam, regrow_area=area)
        st = tr.start(frames[k][0], frames[k][1], (uv_l, small), (uv_r, small))
        assert st.started
        new = tr.regrow(*recent, st)
        if area == 0.0:
            assert new is None and tr.regrows == 0
            continue
        assert new is not None and new.started and tr.regrows == 1
        assert np.sqrt(np.linalg.det(new.left.cov)) > 4 * np.sqrt(np.linalg.det(st.left.cov))
        assert np.linalg.norm(new.left.center - uv_l) < 0.3 * r
        assert tr.regrow(*recent, new) is None          # the whole ball: nothing to do
    # `update` does it itself, every `regrow_every` frames
    tr = StereoHandTracker(cam, regrow_area=0.003, regrow_every=2)
    at = [cam.project(path[k - 4][None], v)[0] for v in ("left", "right")]
    assert tr.start(frames[k - 4][0], frames[k - 4][1], (at[0], small), (at[1], small)).started
    for left, right in frames[k - 3:k + 1]:
        st = tr.update(left, right)
    assert tr.regrows == 1 and st.started and not st.lost_left
    assert np.sqrt(np.linalg.det(st.left.cov)) > 4 * 2.0 ** 2


def test_track_back_follows_the_frames_before_a_restart_backwards(scene):
    """`_track_back` (after a regrow, `track_recording` tracks the frames since the start
    again, newest first, with the new trackers): from a start on the whole ball at a random
    frame, the 10 frames before it are tracked backwards to within a few px of the ball."""
    from collections import deque

    from demograsp.tracking.stereo import _track_back
    cam, path, frames, bg = scene
    rng = np.random.default_rng()
    k = int(rng.integers(12, len(frames)))
    ell = lambda j, v: (cam.project(path[j][None], v)[0],                    # noqa: E731
                        np.eye(2) * (0.5 * cam.K1[0, 0] * RADIUS / path[j][2]) ** 2)
    tr = StereoHandTracker(cam)
    assert tr.start(frames[k][0], frames[k][1], ell(k, "left"), ell(k, "right")).started
    got, c0 = {}, tr.left_tracker.state_.center.copy()
    before = deque((j, *frames[j]) for j in range(k - 10, k))
    first = _track_back(tr, before, lambda j, st: got.__setitem__(j, st))
    assert first == k - 10 and sorted(got) == list(range(k - 10, k))
    for j, st in got.items():
        assert np.linalg.norm(st.left.center - ell(j, "left")[0]) < 3.0
        assert np.linalg.norm(st.right.center - ell(j, "right")[0]) < 3.0
    assert np.array_equal(tr.left_tracker.state_.center, c0)    # the original is untouched
    assert _track_back(tr, deque(), lambda j, st: None) == 0

def _ball_recording(scene, folder, n: int):
    """The first n frames of the ball scene written as a recording folder (25 fps, PNG), and
    the ball's true path in its robot frame."""
    cam, path, frames, _ = scene
    robot_T_left = make_transform(np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float),
                                  [-0.1, 0.05, 0.8])
    with RecordingWriter(folder, cam, 25.0, robot_T_left, video="png") as w:
        for left, right in frames[:n]:
            w.add(left, right)
    return folder, apply_transform(robot_T_left, path[:n])


def test_track_recording_csv_round_trip(scene, tmp_path):
    out, truth = _ball_recording(scene, tmp_path / "rec", 40)
    tracks = {}
    for raw in (True, False):
        tr = track_recording(out, raw=raw, progress=False)
        assert len(tr) == 40 and tr.raw == raw
        err = np.linalg.norm(tr.p_robot - truth, axis=1)
        assert np.sqrt(np.mean(err ** 2)) < 0.015
        assert len(tr.states_left) == 40 and tr.states_left[5].weights.dtype == np.float32
        tracks[raw] = tr
    # raw and filtered come from the same 2D tracking
    np.testing.assert_allclose(tracks[True].centers_left, tracks[False].centers_left)
    csv = tmp_path / "track.csv"
    tracks[False].write_csv(csv)
    cols = read_csv(csv, CSV_COLUMNS)
    assert list(cols)[:len(CSV_COLUMNS)] == list(CSV_COLUMNS)
    back = HandTrack.read_csv(csv)
    np.testing.assert_allclose(back.p_robot, tracks[False].p_robot, rtol=1e-12)
    np.testing.assert_array_equal(back.lost_right, tracks[False].lost_right)
    np.testing.assert_allclose(back.centers_right, tracks[False].centers_right)
    np.testing.assert_allclose(back.p_raw_robot, tracks[False].p_raw_robot)
    # a constant offset (e.g. blob centre -> palm centre) is measured and applied
    off = estimate_offset(tracks[False], truth + [0.0, 0.0, 0.03])
    assert off[2] == pytest.approx(0.03, abs=0.01)
    shifted = tracks[False].with_offset(off)
    assert np.allclose(shifted.p_robot - tracks[False].p_robot, off)


BOX = ((-5.0, 5.0), (-5.0, 5.0), (-5.0, 5.0))     # the static check runs with a workspace


def _force_static_drop(monkeypatch, fire: int) -> None:
    """Make `_check_static` drop the trackers in the `fire`-th update() (start: 0)."""
    orig = StereoHandTracker._check_static

    def forced(self, left, right, st):
        self._calls = getattr(self, "_calls", 0) + 1
        if self._calls == fire and self.started:
            self.started = False
            self.left_tracker = self.right_tracker = None
            self.static_restarts += 1
            return
        orig(self, left, right, st)

    monkeypatch.setattr(StereoHandTracker, "_check_static", forced)


def test_a_static_drop_marks_its_frames_lost_and_the_smoother_bridges_them(scene, tmp_path,
                                                                          monkeypatch):
    """When `_check_static` drops the trackers (forced here at a random frame), the
    `static_frames` frames before are marked lost in both views (no raw point), the next
    start does not restart the filter, and the smoothed track crosses the gap near the
    ball; with `static_drop=False` those frames stay tracked. (Without `static_extend`: the
    ball keeps moving, but slowly enough at places for the frames before to count as stuck.)"""
    out, truth = _ball_recording(scene, tmp_path / "rec", 50)
    rng = np.random.default_rng()
    fire = int(rng.integers(20, 40))
    _force_static_drop(monkeypatch, fire)
    tr = track_recording(out, progress=False, keep_states=False, static_frames=6,
                         workspace=BOX, static_extend=False)
    gap = np.arange(fire - 5, fire + 1)
    assert tr.lost_left[gap].all() and tr.lost_right[gap].all()
    assert np.isnan(tr.p_raw_robot[gap]).all()
    assert not tr.lost_left[fire - 6] and not tr.lost_right[fire - 6]
    err = np.linalg.norm(tr.p_robot - truth, axis=1)
    assert np.isfinite(err[gap]).all() and err[gap].max() < 0.03
    kept = track_recording(out, progress=False, keep_states=False, static_frames=6,
                           workspace=BOX, static_drop=False)
    assert not kept.lost_left[gap[:-1]].any()


def test_stuck_since_goes_back_while_both_views_sat_still():
    """Centres that jump about (>= 2 radii a frame) and then sit within half a radius of one
    place: the run found starts where they settled, or `max_back` frames before `first`;
    a NaN centre or a skipped frame stops it. Fresh random tracks each run."""
    rng = np.random.default_rng()
    for _ in range(20):
        n, radius = int(rng.integers(30, 60)), float(rng.uniform(3, 12))
        settle = int(rng.integers(5, n - 12))
        last = n - 1
        first = int(rng.integers(settle + 1, last - 2))
        max_back = int(rng.integers(1, 12))
        place = rng.uniform(50, 250, (2, 2))
        walk = np.cumsum(rng.choice([-1, 1], (n, 2, 2)) * rng.uniform(2.2, 4, (n, 2, 2))
                         * radius, axis=0) + place
        c = np.where((np.arange(n) >= settle)[:, None, None],
                     place + rng.uniform(-0.35, 0.35, (n, 2, 2)) * radius, walk)
        # the frame before settling is at least 2 radii from the place in the left view
        c[settle - 1, 0] = place[0] + radius * 2.5 * np.array([np.cos(t := rng.uniform(0, 6.3)),
                                                               np.sin(t)])
        cl, cr = c[:, 0], c[:, 1]
        want = max(settle, first - max_back)
        assert stuck_since(cl, cr, first, last, radius, max_back) == want
        assert stuck_since(cl, cr, first, last, radius, 0) == first
        if want < first:
            k = int(rng.integers(want, first))
            nan_r = cr.copy()
            nan_r[k] = np.nan
            assert stuck_since(cl, nan_r, first, last, radius, max_back) == k + 1
            skip = np.zeros(n, bool)
            skip[k] = True
            assert stuck_since(cl, cr, first, last, radius, max_back, skip) == k + 1


def test_a_static_drop_also_drops_the_frames_the_track_already_sat_there(tmp_path,
                                                                          monkeypatch):
    """The ball moves 8 px a frame (more than `static_sigma`, 6 px at 320x240) and then stands
    still; the trackers are dropped (forced) 10 frames later, 6 counted by the detector. The
    frames since it stopped are marked lost as well (`static_extend`), those 2 frames before
    are not; without `static_extend` only the 6 counted frames are (the 2D tracking is the
    same)."""
    rng = np.random.default_rng()
    size = (320, 240)
    cam = StereoCamera.ideal(size, 60.0, 0.10)
    bg = grey_background(size[1], size[0], rng)
    assert static_sigma((size[1], size[0])) == 6.0
    n, hold = 40, int(rng.integers(16, 24))
    step = 8.0 / cam.K1[0, 0]                                    # 8 px a frame at 1 m
    x = step * (np.minimum(np.arange(n), hold) - hold / 2) + rng.uniform(-0.02, 0.02)  # in view
    path = np.c_[x, np.full(n, rng.uniform(-0.02, 0.02)), np.ones(n)]
    robot_T_left = make_transform(np.eye(3), [0.0, 0.0, 0.0])
    with RecordingWriter(tmp_path / "rec", cam, 25.0, robot_T_left, video="png") as w:
        for p in path:
            w.add(render_ball(cam, p, "left", bg, rng), render_ball(cam, p, "right", bg, rng))
    fire = hold + 10
    _force_static_drop(monkeypatch, fire)
    kw = dict(progress=False, keep_states=False, static_frames=6, workspace=BOX)
    tr = track_recording(tmp_path / "rec", **kw)
    # (a frame of tracker lag or overshoot where the ball stops is allowed either side)
    assert tr.lost_left[hold + 1:fire + 1].all() and tr.lost_right[hold + 1:fire + 1].all()
    assert np.isnan(tr.p_raw_robot[hold + 1:fire + 1]).all()
    assert not tr.lost_left[hold - 2] and not tr.lost_right[hold - 2]
    plain = track_recording(tmp_path / "rec", static_extend=False, **kw)
    assert plain.lost_left[fire - 5:fire + 1].all()
    assert plain.lost_left[hold + 1:fire - 5].sum() <= 1
    np.testing.assert_allclose(plain.centers_left, tr.centers_left)  # same 2D tracking


def _state_at(center, cov, shape):
    from demograsp.tracking.emshift import TrackState, ellipse_box

    box = ellipse_box(center, cov, 2.5, shape)
    w = np.ones((box[3] - box[1], box[2] - box[0]), np.float32)
    return TrackState(center=np.asarray(center, float), cov=np.asarray(cov, float), weights=w,
                      region=box, iterations=1, score=1.0, lost=False)


def test_match_region_recovers_a_subpixel_shift():
    """A textured patch shifted by a known sub-pixel disparity is found to ~0.1 px."""
    import cv2

    from demograsp.tracking.stereo import match_region, match_right

    rng = np.random.default_rng()
    for _ in range(5):
        base = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 2.0)
        shift = rng.uniform(-30, -5), rng.uniform(-1.5, 1.5)
        M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
        right = cv2.warpAffine(base, M, (320, 240), flags=cv2.INTER_CUBIC,
                               borderMode=cv2.BORDER_REFLECT)
        left8, right8 = base.astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8)
        c = np.array([160.0 + rng.uniform(-20, 20), 120.0 + rng.uniform(-10, 10)])
        st = _state_at(c, np.diag([120.0, 90.0]), left8.shape)
        found, score = match_region(left8, right8, st, (c[0] - 40, c[1] - 4, c[0], c[1] + 4))
        assert score > 0.9
        np.testing.assert_allclose(found - c, shift, atol=0.2)
        guess = c + np.array(shift) + np.array([rng.uniform(-5, 5), rng.uniform(-1, 1)])
        found2, _ = match_right(left8, right8, st, guess, search=12, search_y=4)
        np.testing.assert_allclose(found2 - c, shift, atol=0.2)


def test_epipolar_box_spans_the_depth_range():
    from demograsp.tracking.stereo import epipolar_box

    cam = StereoCamera.ideal((640, 480), 60.0, 0.1)
    p = np.array([[0.05, 0.02, 1.0]])
    uv_l, uv_r = cam.project(p, "left")[0], cam.project(p, "right")[0]
    x0, y0, x1, y1 = epipolar_box(cam, uv_l, "left", (0.5, 2.0))
    assert x0 < uv_r[0] < x1 and y0 < uv_r[1] < y1
    assert y1 - y0 < 10                                  # rectified: a horizontal band
    far = cam.project(p * 2.0, "right")[0]               # same ray, 2 m
    near = cam.project(p * 0.5, "right")[0]
    assert x0 <= min(far[0], near[0]) + 5 and x1 >= max(far[0], near[0]) - 5
    bx0, by0, bx1, by1 = epipolar_box(cam, uv_r, "right", (0.5, 2.0))
    assert bx0 < uv_l[0] < bx1 and by0 < uv_l[1] < by1


def test_lost_view_is_reseeded_from_the_other(scene):
    """A second, static ball appears in both views and the right tracker is forced onto it:
    the two centres break the epipolar constraint, the right view is dropped (it disagrees
    with the filter) and re-seeded from the left view's hand region along the epipolar line."""
    cam, path, frames, bg = scene
    rng = np.random.default_rng(2)
    other = np.array([0.25, 0.2, 1.1])
    tr = StereoHandTracker(cam, filter=True, seed=0)
    run(tr, frames[:20])
    both = []
    for k in range(20, 50):
        left = render_ball(cam, other, "left", frames[k][0], rng)
        right = render_ball(cam, other, "right", frames[k][1], rng)
        both.append((left, right))
    rt = tr.right_tracker
    rt.state_.center = cam.project(other[None], "right")[0]
    if getattr(rt.state_, "em_center", None) is not None:
        rt.state_.em_center = rt.state_.center.copy()
    rt.velocity_ = np.zeros(2)
    states = run(tr, both)
    assert tr.reseeds >= 1
    assert states[0].lost_right                      # dropped as inconsistent
    err = np.linalg.norm(np.array([s.right.center for s in states[-10:]])
                         - cam.project(path[40:50], "right"), axis=1)
    assert np.all(err < 4.0)
    assert not any(s.lost_right for s in states[-10:])


def test_implausible_3d_jump_is_reported_lost_then_believed(scene):
    """Both trackers jumping together to an object 50 cm away (consistent in stereo, so no
    epipolar check can see it) is flagged lost rather than reported as a 50 cm move in a
    frame or two; once a hand could have got there at `max_speed`, the new place is believed."""
    cam, path, frames, bg = scene
    shift = np.array([0.4, 0.0, 0.3])
    firsts = {}
    for max_speed in (3.0, np.inf):
        rng = np.random.default_rng(3)
        tr = StereoHandTracker(cam, filter=False, max_speed=max_speed)
        run(tr, frames[:30])
        far = [(render_ball(cam, p + shift, "left", bg, rng),
                render_ball(cam, p + shift, "right", bg, rng)) for p in path[30:50]]
        states = run(tr, far)
        got = np.array([s.p_raw_robot for s in states])
        moved = np.linalg.norm(got - path[30:50], axis=1)
        ok = np.flatnonzero(np.isfinite(moved))
        assert ok.size and np.all(np.abs(moved[ok] - 0.5) < 0.07)   # only the new place
        assert not states[-1].lost_left and not states[-1].lost_right
        firsts[max_speed] = int(ok[0])
    # 0.5 m at 3 m/s takes (0.5 - 0.05) / 0.12 ~ 4 frame periods since the last accepted
    # point (frame 29); without the gate it is believed as soon as the trackers find it
    assert firsts[np.inf] <= 1 and 3 <= firsts[3.0] <= 5


def test_dense_points_lie_on_the_ball_surface(scene):
    """Dense block matching over the tracked region gives every ball pixel its own depth: the
    3D points with hand-like weights lie on the sphere (not a blob centroid's depth)."""
    from demograsp.tracking.stereo import dense_hand_points, hand_centroid_3d
    cam, path, frames, _ = scene
    tr = StereoHandTracker(cam, filter=False)
    k = int(np.random.default_rng().integers(5, len(frames)))
    st = tr.start(*frames[k - 3])
    for left, right in frames[k - 2:k + 1]:
        st = tr.update(left, right)
    import cv2
    g = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames[k]]
    X, w = dense_hand_points(g[0], g[1], st.left, cam,
                             float(st.left.center[0] - st.right.center[0]))
    # each point's true depth: where its pixel's ray meets the sphere
    d = X / np.linalg.norm(X, axis=1, keepdims=True)
    bb = d @ path[k]
    disc = bb * bb - (path[k] @ path[k] - RADIUS ** 2)
    on = (w >= 1.0) & (disc > 0)
    assert on.sum() > 100
    true_z = (bb - np.sqrt(np.maximum(disc, 0)))[on] * d[on, 2]
    fb = cam.K1[0, 0] * np.linalg.norm(cam.T)          # disparity = fb / z (px)
    disp_err = np.abs(fb / X[on, 2] - fb / true_z)
    assert np.median(disp_err) < 0.75, np.median(disp_err)   # centroid pairing: ~2 px
    c = hand_centroid_3d(X, w)
    # the visible cap's centre: in front of the ball's centre, along the viewing ray
    ray = path[k] / np.linalg.norm(path[k])
    d = c - path[k]
    assert -RADIUS < d @ ray < -0.2 * RADIUS
    assert np.linalg.norm(d - (d @ ray) * ray) < 0.01


def test_hand_centroid_3d_ignores_far_clutter():
    """Mean shift from the prior stays on the hand's cluster when a weighted clutter cloud
    (the table, the arm) shares the region."""
    from demograsp.tracking.stereo import hand_centroid_3d
    rng = np.random.default_rng()
    c = rng.uniform([-0.2, -0.1, 0.8], [0.2, 0.1, 1.2])
    hand = c + rng.normal(0, 0.02, (800, 3))
    clutter = c + np.array([0.0, 0.25, 0.3]) + rng.normal(0, 0.03, (600, 3))
    X = np.r_[hand, clutter]
    w = np.r_[rng.uniform(0.8, 2.0, 800), rng.uniform(0.3, 1.5, 600)]
    p = hand_centroid_3d(X, w, prior=c + rng.normal(0, 0.02, 3))
    assert np.linalg.norm(p - c) < 0.01
    assert np.isnan(hand_centroid_3d(X[:5], w[:5])).all()


def test_largest_component_keeps_the_hand_and_drops_what_is_not_joined_to_it():
    """A hand-sized surface sampled every 4 mm and a smaller hand-coloured blob in a random
    direction, more than two voxel diagonals (2 sqrt(3) voxels: the farthest two points of
    touching cubes can be) from it: the blob is dropped, the whole surface kept; joined by a
    bridge of points closer than a voxel they are one part; a single part is kept whole."""
    from demograsp.tracking.stereo import largest_component
    rng = np.random.default_rng()
    c = rng.uniform([-0.2, -0.1, 0.8], [0.2, 0.1, 1.2])
    u, v = np.meshgrid(np.arange(-0.08, 0.08, 0.004), np.arange(-0.05, 0.05, 0.004))
    hand = c + np.c_[u.ravel(), v.ravel(), 0.01 * np.sin(20 * u.ravel())] \
        + rng.uniform(-0.001, 0.001, (u.size, 3))
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    ball = rng.normal(size=(300, 3))
    ball *= 0.02 * rng.uniform(0, 1, (300, 1)) ** (1 / 3) / np.linalg.norm(ball, axis=1,
                                                                        keepdims=True)
    far = c + d * rng.uniform(0.2, 0.3) + ball
    P = np.r_[hand, far]
    gap = np.min(np.linalg.norm(far[:, None] - hand[None], axis=2))
    assert gap > 2 * np.sqrt(3) * 0.02                 # the set-up itself
    keep = largest_component(P, 0.02)
    assert keep[:len(hand)].all() and not keep[len(hand):].any()
    a = far[np.argmin(np.linalg.norm(far - c, axis=1))]
    b = hand[np.argmin(np.linalg.norm(hand - a, axis=1))]
    bridge = b + np.linspace(0, 1, 80)[:, None] * (a - b)           # < 1 voxel apart
    assert largest_component(np.r_[P, bridge], 0.02).all()
    assert largest_component(hand, 0.02).all()
    assert largest_component(hand[:1], 0.02).all()
    cam = StereoCamera.ideal((320, 240), 60.0, 0.10)
    assert StereoHandTracker(cam, correspondence="dense", hand_point="segment",
                             segment_connect=0.0).segment_connect == 0.0
    for bad in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="segment_connect"):
            StereoHandTracker(cam, correspondence="dense", hand_point="segment",
                              segment_connect=bad)


def test_dense_pairing_tracks_the_ball(scene):
    """correspondence='dense': both views' measurements are projections of one 3D point, so
    the raw track is the ball's visible-surface centre: after its constant offset (toward the
    camera) it follows the path to a few mm."""
    cam, path, frames, _ = scene
    states = run(StereoHandTracker(cam, filter=False, correspondence="dense"), frames)
    assert all(s.started and not s.lost_left and not s.lost_right for s in states)
    p = np.array([s.p_left for s in states])
    d = p - path
    off = np.median(d, axis=0)
    assert -RADIUS < off[2] < -0.2 * RADIUS
    res = np.linalg.norm(d - off, axis=1)
    assert np.sqrt(np.mean(res ** 2)) < 0.008 and res.max() < 0.025
    # the pair fed on is one 3D point: zero epipolar error
    ml = np.array([s.match_left for s in states])
    mr = np.array([s.match_right for s in states])
    assert np.all(epipolar_distance(cam, ml, mr) < 1e-6)


def test_dense_pairing_needs_a_rectified_pair():
    cam = StereoCamera.ideal((320, 240), 60.0, 0.10)
    from demograsp.tracking.stereo import is_rectified
    assert is_rectified(cam)
    R = np.array([[np.cos(0.05), 0, np.sin(0.05)], [0, 1, 0], [-np.sin(0.05), 0, np.cos(0.05)]])
    tilted = StereoCamera(cam.K1, cam.D1, cam.K2, cam.D2, R, cam.T, cam.image_size)
    assert not is_rectified(tilted)
    assert StereoHandTracker(tilted, correspondence="dense").correspondence == "match"


def test_background_gain_marks_unchanged_known_pixels():
    """Pixels equal to the background (and known) get the floor; changed or unknown ones 1;
    outside the region everything stays 1. Fresh random images each run."""
    from demograsp.tracking.stereo import background_gain

    rng = np.random.default_rng()
    H, W = 60, 80
    bg = rng.integers(0, 256, (H, W)).astype(np.uint8)
    gray = bg.copy()
    y0, x0 = int(rng.integers(10, 30)), int(rng.integers(10, 40))
    gray[y0:y0 + 12, x0:x0 + 12] = np.where(bg[y0:y0 + 12, x0:x0 + 12] < 128, 255, 0)
    known = np.ones((H, W), bool)
    known[:5, :] = False
    g = background_gain(gray, bg, known, (0, 0, W, H), floor=0.05)
    assert g.shape == (H, W) and g.dtype == np.float32
    assert np.all(g[y0 + 2:y0 + 10, x0 + 2:x0 + 10] == 1.0)        # changed: the hand
    assert np.all(g[:5, :] == 1.0)                                  # unknown background
    far = np.ones((H, W), bool)
    far[max(y0 - 2, 0):y0 + 14, max(x0 - 2, 0):x0 + 14] = False
    far[:5, :] = False
    assert np.all(g[far] == np.float32(0.05))                       # unchanged scene
    g2 = background_gain(gray, bg, known, (0, 0, 10, 10))
    assert np.all(g2[:, 10:] == 1.0) and np.all(g2[10:, :] == 1.0)


def test_rescue_restarts_em_around_a_view_whose_score_dropped(scene):
    """A left state that has slid off the ball (centre 1.5 start-sigmas away, score well below
    the view's recent median) is replaced by the best of the EM restarts around it, which is
    back on the ball; a state scoring as usual is left alone."""
    import copy

    cam, path, frames, _ = scene
    tr = StereoHandTracker(cam, filter=False, rescue=True)
    run(tr, frames[:30])
    lt = tr.left_tracker
    k = 30
    truth = cam.project(path[k][None], "left")[0]
    good = lt.relocate(frames[k][0], truth)
    same = tr._rescue(0, lt, frames[k][0], good)
    assert same is good and tr.rescues == 0
    sx = tr.rescue_sigmas * np.sqrt(lt.ref_cov_[0, 0])
    bad = copy.copy(good)
    bad.center = truth + np.array([sx * np.random.default_rng().choice([-1, 1]), 0.0])
    bad.score = 0.5 * good.score
    fixed = tr._rescue(0, lt, frames[k][0], bad)
    assert tr.rescues == 1 and fixed.score > bad.score
    assert np.linalg.norm(fixed.center - truth) < 3.0
    assert lt.state_ is fixed and not fixed.lost


def _state_on(tracker, frame, uv):
    st = tracker.relocate(frame, uv)
    assert not st.lost
    return st


@pytest.mark.parametrize("gate", [True, False])
def test_single_view_far_from_the_last_point_is_not_believed(scene, gate):
    """Left lost, the right tracker re-acquired on a second skin-coloured ball 40 cm away
    (as the demo's tracker did on the demonstrator's neck): with `last_gate` the lone view
    is out of `max_speed` reach of the last accepted 3D point, so both views are reported
    lost instead of feeding a wrong ray to the filter; without it the far view is kept."""
    import copy

    cam, path, frames, bg = scene
    rng = np.random.default_rng()
    tr = StereoHandTracker(cam, filter=False, last_gate=gate, rescue=False)
    run(tr, frames[:30])
    k = 30
    other = path[k] + np.array([rng.choice([-0.4, 0.4]), 0.0, 0.0])
    left = render_ball(cam, other, "left", frames[k][0], rng)
    right = render_ball(cam, other, "right", frames[k][1], rng)
    st_r = _state_on(tr.right_tracker, right, cam.project(other[None], "right")[0])
    st_l = copy.copy(tr.left_tracker.state_)
    st_l.lost = True
    out = tr._combine(st_l, st_r, left, right, reinit=False)
    assert out.lost_left
    assert out.lost_right == gate
    # the ball where the track is stays believable in a single view
    near = _state_on(tr.right_tracker, right, cam.project(path[k][None], "right")[0])
    tr2 = StereoHandTracker(cam, filter=False, last_gate=gate, rescue=False)
    run(tr2, frames[:30])
    out2 = tr2._combine(st_l, near, left, right, reinit=False)
    assert out2.lost_left and not out2.lost_right


@pytest.mark.parametrize("gate", [True, False])
def test_inconsistent_pair_drops_the_view_out_of_reach(scene, gate):
    """No filter (offline tracking) and the two views disagree: the view whose centre lies
    out of reach of the last accepted 3D point goes (`last_gate`), even when it scores
    higher; without the gate the lower score goes."""
    cam, path, frames, bg = scene
    rng = np.random.default_rng()
    tr = StereoHandTracker(cam, filter=False, last_gate=gate, rescue=False)
    run(tr, frames[:30])
    k = 30
    other = path[k] + np.array([0.0, rng.choice([-0.3, 0.3]), 0.0])
    left = render_ball(cam, other, "left", frames[k][0], rng)
    right = render_ball(cam, other, "right", frames[k][1], rng)
    st_l = _state_on(tr.left_tracker, left, cam.project(other[None], "left")[0])
    st_r = _state_on(tr.right_tracker, right, cam.project(path[k][None], "right")[0])
    st_l.score, st_r.score = 0.9, 0.7
    out = tr._combine(st_l, st_r, left, right, reinit=False)
    assert out.lost_left == gate and out.lost_right != gate
    assert tr._jumped == [gate, False]


def test_reseed_of_a_jumped_view_keeps_its_model(scene):
    """A view dropped for jumping out of reach is re-seeded with EM from the epipolar match
    and its existing model (a new model from the match could stick to a skin-hued object);
    any other lost view gets a new model from the matched region, as before."""
    from demograsp.tracking.stereo import _LazyGray

    cam, path, frames, bg = scene
    for jumped in (True, False):
        tr = StereoHandTracker(cam, filter=True, seed=0)
        run(tr, frames[:20])
        model = tr.right_tracker.model_.copy()
        k = 20
        good = tr.left_tracker.update(frames[k][0])
        tr._jumped = [False, jumped]
        st = tr._reseed(1, good, _LazyGray(*frames[k]), frames[k][1])
        assert st is not None and not st.lost
        truth = cam.project(path[k][None], "right")[0]
        assert np.linalg.norm(st.center - truth) < 3.0
        assert np.array_equal(tr.right_tracker.model_, model) == jumped
        assert tr._jumped == [False, False]


def test_near_hand_3d_drops_an_object_in_front_of_the_hand():
    """`depth_model`: a skin-hued ball 25-35 cm in front of the hand that overlaps the hand's
    mask in the image (a bottle cap under the resting hand) leaves both masks; the hand's own
    pixels stay."""
    from demograsp.tracking.stereo import _near_hand_3d
    rng = np.random.default_rng()
    size = (320, 240)
    cam = StereoCamera.ideal(size, 60.0, 0.10)
    bg = grey_background(size[1], size[0], rng)
    hand = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03), rng.uniform(0.9, 1.1)])
    # the cap: nearer the cameras, on a ray through the hand's lower rim
    ray = (hand + np.array([0.0, RADIUS * 0.8, 0.0])) / np.linalg.norm(hand)
    cap = ray / ray[2] * (hand[2] - rng.uniform(0.25, 0.35))
    views, masks = [], []
    for view in ("left", "right"):
        only_hand = render_ball(cam, hand, view, bg, rng)
        both = render_ball(cam, cap, view, only_hand, rng, radius=0.02)
        m_hand = np.any(only_hand != bg, axis=2)
        m_cap = np.any(both != only_hand, axis=2)
        views.append(both)
        masks.append((m_hand & ~m_cap, m_cap))
    ml, mr = _near_hand_3d(masks[0][0] | masks[0][1], masks[1][0] | masks[1][1],
                           views[0], views[1], cam)
    for out, (m_hand, m_cap) in zip((ml, mr), masks):
        assert m_cap.sum() > 30
        # (40 seeds: at most 24 % of the cap kept, its rim; at least 93 % of the hand)
        assert (out & m_cap).sum() < 0.4 * m_cap.sum()
        assert (out & m_hand).sum() > 0.85 * m_hand.sum()


def test_near_hand_3d_with_a_floor_drops_what_lies_on_it():
    """`depth_model_table`: with a floor plane cutting through the lower rim of the hand (a
    fresh random ball), the mask pixels whose 3D points lie below `above` over it go (both
    views); the hand's upper part stays. No floor: nothing is dropped."""
    from demograsp.tracking.stereo import _near_hand_3d
    rng = np.random.default_rng()
    size = (320, 240)
    cam = StereoCamera.ideal(size, 60.0, 0.10)
    bg = grey_background(size[1], size[0], rng)
    hand = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03), rng.uniform(0.9, 1.1)])
    views = [render_ball(cam, hand, v, bg, rng) for v in ("left", "right")]
    masks = [np.any(im != bg, axis=2) for im in views]
    # "up" is -y in the left camera frame; the floor 0.6 radii below the centre
    floor = (np.array([0.0, -1.0, 0.0]), hand[1] + 0.6 * RADIUS)
    same = _near_hand_3d(masks[0], masks[1], views[0], views[1], cam)
    assert all(np.array_equal(a, b) for a, b in zip(same, masks))
    ml, mr = _near_hand_3d(masks[0], masks[1], views[0], views[1], cam, floor=floor,
                           above=0.0)
    K = cam.K1
    row = lambda y: K[1, 1] * y / hand[2] + K[1, 2]      # image row of a height on the ball
    ys = np.nonzero(masks[0])[0]
    low, high = ys > row(hand[1] + 0.75 * RADIUS), ys < row(hand[1] + 0.3 * RADIUS)
    kept = ml[masks[0]]
    assert low.sum() > 10 and high.sum() > 50
    assert kept[low].mean() < 0.3 and kept[high].mean() > 0.9
    assert 0.5 * masks[1].sum() < mr.sum() < masks[1].sum()


def _random_cloud_cov(rng: np.random.Generator, sigmas: np.ndarray) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Q @ np.diag(np.asarray(sigmas, float) ** 2) @ Q.T


def test_curl_shortening_is_the_major_sigma_shortfall():
    """Fresh random hand-cloud covariances: the shortfall of the major-axis sigma below the
    extent, 0 for a cloud longer than it."""
    from demograsp.tracking.stereo import curl_shortening
    rng = np.random.default_rng()
    for _ in range(20):
        s = np.sort(rng.uniform(0.005, 0.08, 3))[::-1]
        cov = _random_cloud_cov(rng, s)
        extent = rng.uniform(0.02, 0.07)
        assert curl_shortening(cov, extent) == pytest.approx(max(0.0, extent - s[0]), abs=1e-9)


def test_curl_term_moves_a_short_cloud_down_in_the_robot_frame():
    """`hand_curl_up`: a short (curled-hand) cloud's palm offset gains curl_up x shortfall along
    the robot's up axis, the same offset as without it otherwise; a long (open) cloud's offset
    is unchanged. Random camera pose, cloud orientation and sizes."""
    rng = np.random.default_rng()
    cam = StereoCamera.ideal((320, 240), 60.0, 0.10)
    yaw = rng.uniform(-np.pi, np.pi)
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    robot_T_left = make_transform(Rz @ np.array([[0, 0, 1.0], [-1.0, 0, 0], [0, -1.0, 0]]),
                                  rng.normal(0, 0.3, 3))
    kw = dict(hand_offset=(-0.0376, 0.0011, 0.0123), hand_curl_extent=0.045)
    plain = StereoHandTracker(cam, robot_T_left, **kw)
    curled = StereoHandTracker(cam, robot_T_left, hand_curl_up=-2.0, **kw)
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2)])
    up_left = robot_T_left[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    for major, short in ((0.03, True), (0.065, False)):
        cov = _random_cloud_cov(rng, [major, 0.6 * major, 0.3 * major])
        a = plain._palm_offset(p, cov, tracking=False)
        b = curled._palm_offset(p, cov, tracking=False)
        want = -2.0 * (0.045 - major) * up_left if short else np.zeros(3)
        np.testing.assert_allclose(b - a, want, atol=1e-12)
        if short:   # 3 cm down in the robot frame for a 1.5 cm shortfall
            assert (robot_T_left[:3, :3] @ (b - a))[2] == pytest.approx(-0.03, abs=1e-9)


def test_curl_hints_reach_the_tracker_and_bad_ones_are_refused(tmp_path):
    from demograsp.errors import RecordingError
    from demograsp.tracking.stereo import hint_tracker_kwargs, tracking_hints
    h = tracking_hints({"tracking": {"palm_offset_curl_up": "-2.5", "hand_curl_extent_m": 0.04}})
    kw = hint_tracker_kwargs(h)
    assert kw["hand_curl_up"] == -2.5 and kw["hand_curl_extent"] == 0.04
    with pytest.raises(RecordingError, match="palm_offset_curl_up"):
        tracking_hints({"tracking": {"palm_offset_curl_up": [1, 2]}}, tmp_path / "r.json")


def _random_robot_T_left(rng: np.random.Generator) -> np.ndarray:
    yaw = rng.uniform(-np.pi, np.pi)
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    return make_transform(Rz @ np.array([[0, 0, 1.0], [-1.0, 0, 0], [0, -1.0, 0]]),
                          rng.normal(0, 0.3, 3))


def test_cloud_descriptors_describe_a_known_cloud_in_the_robot_frame():
    """Fresh random Gaussian clouds with a known covariance, seen from a random camera pose:
    the sigmas are the covariance's, the axes are the principal frame turned into the robot
    frame, the height quantiles and the median those of the points' robot-frame heights."""
    from demograsp.tracking.stereo import cloud_descriptors, principal_frame
    rng = np.random.default_rng()
    T = _random_robot_T_left(rng)
    for _ in range(5):
        s = np.sort(rng.uniform(0.006, 0.05, 3))[::-1]
        cov = _random_cloud_cov(rng, s)
        p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2)])
        pts = rng.multivariate_normal(p, cov, size=4000)
        x = cloud_descriptors(pts, p, cov, T, ["sigmas", "axes", "height_quantiles", "median",
                                               "curl"], radius=1.0)
        assert x.shape == (3 + 9 + 2 + 3 + 1,)
        np.testing.assert_allclose(x[:3], np.sort(s), rtol=1e-9)
        R = principal_frame(cov, p / np.linalg.norm(p), min_ratio=1.5)
        axes_robot = x[3:12].reshape(3, 3).T          # columns: x, y, z axes, robot frame
        np.testing.assert_allclose(axes_robot, T[:3, :3] @ R, atol=1e-12)
        rel = (pts - p) @ T[:3, :3].T
        np.testing.assert_allclose(x[12:14], np.percentile(rel[:, 2], [5, 95]), atol=1e-12)
        np.testing.assert_allclose(x[14:17], np.median(rel, axis=0), atol=1e-12)
        sd_z = np.sqrt((T[:3, :3] @ cov @ T[:3, :3].T)[2, 2])      # a Gaussian's 5-95 % spread
        assert x[13] - x[12] == pytest.approx(2 * 1.6449 * sd_z, rel=0.1)
        assert x[17] == pytest.approx(max(0.0, 0.045 - s[0]), abs=1e-12)
    with pytest.raises(ValueError, match="unknown cloud descriptor"):
        cloud_descriptors(pts, p, cov, T, ["volume"])


def test_linear_offset_adds_its_robot_frame_correction_where_the_axes_are_defined():
    """`hand_offset_linear`: with zero weights the per-frame offset moves by the bias (robot
    frame, turned into the left frame); with weights on the sigmas by W^T sigmas as well; a
    round cloud (axes undefined) keeps the last offset, with no correction added again."""
    rng = np.random.default_rng()
    cam = StereoCamera.ideal((320, 240), 60.0, 0.10)
    T = _random_robot_T_left(rng)
    kw = dict(hand_offset=(-0.0376, 0.0011, 0.0123), hand_curl_up=-2.0)
    bias = rng.normal(0, 0.01, 3)
    W = rng.normal(0, 0.2, (3, 3))
    plain = StereoHandTracker(cam, T, **kw)
    lin = StereoHandTracker(cam, T, hand_offset_linear={
        "features": ["sigmas"], "weights": W.tolist(), "bias": bias.tolist()}, **kw)
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2)])
    for major in (0.03, 0.065):
        s = np.array([major, 0.6 * major, 0.3 * major])
        cov = _random_cloud_cov(rng, s)
        a = plain._palm_offset(p, cov, tracking=False)
        b = lin._palm_offset(p, cov, tracking=False, points=rng.multivariate_normal(p, cov, 500))
        want = T[:3, :3].T @ (np.sort(s) @ W + bias)
        np.testing.assert_allclose(b - a, want, atol=1e-12)
    lin._off_last = b
    round_cov = np.eye(3) * 0.03 ** 2
    np.testing.assert_allclose(lin._palm_offset(p, round_cov, tracking=False), b, atol=1e-15)


def test_hand_built_offset_is_the_palm_offset_before_the_linear_correction():
    """`hand_built_offset` (what the calibration fits the correction to) plus the correction is
    the tracker's offset, on a fresh random cloud with defined axes, not tracking."""
    rng = np.random.default_rng()
    cam = StereoCamera.ideal((320, 240), 60.0, 0.10)
    T = _random_robot_T_left(rng)
    bias = rng.normal(0, 0.01, 3)
    tr = StereoHandTracker(cam, T, hand_offset=(-0.0376, 0.0011, 0.0123), hand_curl_up=-2.0,
                           hand_offset_linear={"features": ["sigmas"],
                                               "weights": np.zeros((3, 3)).tolist(),
                                               "bias": bias.tolist()})
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2)])
    cov = _random_cloud_cov(rng, np.array([0.03, 0.02, 0.008]))
    _R, off, extra = tr.hand_built_offset(p, cov)
    np.testing.assert_allclose(tr._palm_offset(p, cov, tracking=False), off + extra
                               + T[:3, :3].T @ bias, atol=1e-12)


def test_palm_offset_turns_at_most_its_rate_while_tracking_and_freely_after_a_restart():
    """While tracking, the per-frame offset moves at most `hand_offset_rate` / fps from the
    last frame's, toward this frame's own; after a restart (not tracking) it is this frame's
    own, however far. Fresh random clouds and offsets."""
    from demograsp.tracking.stereo import HAND_OFFSET_RATE

    rng = np.random.default_rng()
    cam = StereoCamera.ideal((320, 240), 60.0, 0.10)
    T = _random_robot_T_left(rng)
    fps = 25.0
    tr = StereoHandTracker(cam, T, fps=fps, hand_offset=(-0.0376, 0.0011, 0.0123))
    assert tr.hand_offset_rate == HAND_OFFSET_RATE
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2)])
    cov = _random_cloud_cov(rng, np.array([0.03, 0.02, 0.008]))
    own = tr._palm_offset(p, cov, tracking=False)
    top = HAND_OFFSET_RATE / fps
    for dist in (0.5 * top, 3.0 * top, 0.05):
        d = rng.normal(size=3)
        last = own + dist * d / np.linalg.norm(d)
        tr._off_last = last
        got = tr._palm_offset(p, cov, tracking=True)
        step = got - last
        assert np.linalg.norm(step) <= top * (1 + 1e-9)
        np.testing.assert_allclose(step / np.linalg.norm(step), (own - last) / dist,
                                   atol=1e-9)
        if dist <= top:
            np.testing.assert_allclose(got, own, atol=1e-12)
        tr._off_last = last
        np.testing.assert_allclose(tr._palm_offset(p, cov, tracking=False), own, atol=1e-12)


def test_linear_offset_clip_bounds_the_descriptors_the_correction_sees():
    """A model with a "clip" range: the correction is that of the descriptors clipped into it
    (a cloud unlike the calibration clouds is not extrapolated to); inside the range it is
    the unclipped one."""
    rng = np.random.default_rng()
    cam = StereoCamera.ideal((320, 240), 60.0, 0.10)
    T = _random_robot_T_left(rng)
    kw = dict(hand_offset=(-0.0376, 0.0011, 0.0123), hand_curl_up=-2.0)
    W = rng.normal(0, 0.5, (3, 3))
    model = {"features": ["sigmas"], "weights": W.tolist(), "bias": [0.0, 0.0, 0.0]}
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2)])
    s = np.array([0.065, 0.04, 0.02])
    cov = _random_cloud_cov(rng, s)
    lo, hi = np.sort(s) * 0.5, np.sort(s) * 0.8               # every sigma above its range
    plain = StereoHandTracker(cam, T, **kw)
    wide = StereoHandTracker(cam, T, hand_offset_linear={**model, "clip": np.c_[
        np.sort(s) * 0.5, np.sort(s) * 2.0].tolist()}, **kw)
    tight = StereoHandTracker(cam, T, hand_offset_linear={**model, "clip": np.c_[lo, hi].tolist()},
                              **kw)
    a = plain._palm_offset(p, cov, tracking=False)
    pts = rng.multivariate_normal(p, cov, 500)
    np.testing.assert_allclose(wide._palm_offset(p, cov, tracking=False, points=pts) - a,
                               T[:3, :3].T @ (np.sort(s) @ W), atol=1e-12)
    np.testing.assert_allclose(tight._palm_offset(p, cov, tracking=False, points=pts) - a,
                               T[:3, :3].T @ (hi @ W), atol=1e-12)


def test_linear_offset_hints_reach_the_tracker_and_bad_ones_are_refused(tmp_path):
    from demograsp.errors import RecordingError
    from demograsp.tracking.stereo import hint_tracker_kwargs, tracking_hints
    model = {"features": ["sigmas", "curl"], "weights": np.arange(12.0).reshape(4, 3).tolist(),
             "bias": [0.01, 0.0, -0.01]}
    kw = hint_tracker_kwargs(tracking_hints({"tracking": {"palm_offset_linear": model}}))
    feats, W, b = StereoHandTracker(StereoCamera.ideal((320, 240), 60.0, 0.1),
                                    **kw).hand_offset_linear
    assert feats == ["sigmas", "curl"] and W.shape == (4, 3) and b[2] == -0.01
    bad = dict(model, weights=[[1.0, 2.0, 3.0]])
    with pytest.raises(RecordingError, match="palm_offset_linear.weights"):
        tracking_hints({"tracking": {"palm_offset_linear": bad}}, tmp_path / "r.json")
    with pytest.raises(RecordingError, match="palm_offset_linear.features"):
        tracking_hints({"tracking": {"palm_offset_linear": dict(model, features=["x"])}},
                       tmp_path / "r.json")
    for clip in ([[0.0, 1.0]], [[1.0, 0.0]] * 4, [[0.0, float("nan")]] * 4):
        with pytest.raises(RecordingError, match="palm_offset_linear.clip"):
            tracking_hints({"tracking": {"palm_offset_linear": dict(model, clip=clip)}},
                           tmp_path / "r.json")
    ok = tracking_hints({"tracking": {"palm_offset_linear": dict(model, clip=[[0, 1]] * 4)}})
    assert ok["palm_offset_linear"]["clip"].shape == (4, 2)


def test_region_disparity_is_the_disparity_of_the_surface_under_the_region():
    """A textured square in front of a textured wall (fresh random disparities, a rectified
    pair): the region on the square measures the square's disparity, a region on the wall the
    wall's."""
    from demograsp.tracking.stereo import region_disparity
    rng = np.random.default_rng()
    W, H = 320, 240
    d_wall, d_square = int(rng.integers(14, 22)), int(rng.integers(30, 45))
    tex = lambda h, w: cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32),
                                        (0, 0), 1.0)
    wall = tex(H, W + d_wall)
    left = wall[:, :W].copy()            # a wall point u is at x = u left, u - d right
    right = wall[:, d_wall:].copy()
    x0, y0, s = int(rng.integers(140, 200)), int(rng.integers(70, 120)), 60
    sq = tex(s, s)
    left[y0:y0 + s, x0:x0 + s] = sq
    right[y0:y0 + s, x0 - d_square:x0 - d_square + s] = sq
    left, right = (np.clip(a, 0, 255).astype(np.uint8) for a in (left, right))
    cov = np.eye(2) * 8.0 ** 2
    on_square = region_disparity(left, right, np.array([x0 + s / 2, y0 + s / 2]), cov, (10, 60))
    on_wall = region_disparity(left, right, np.array([285.0, 38.0]), cov, (10, 60))
    # a region too near the left edge for the search has no disparity
    assert np.isnan(region_disparity(left, right, np.array([30.0, 38.0]), cov, (10, 60)))
    assert abs(on_square - d_square) < 1.0
    assert abs(on_wall - d_wall) < 1.0


@pytest.mark.parametrize("dense, recent", [(True, False), (True, True), (False, False)])
def test_a_reacquired_pair_without_depth_is_paired_densely(scene, dense, recent):
    """The ball hidden for a few frames and back elsewhere: both views are re-acquired at
    once (`_reacquire`). When no tracked dense pair has been accepted in the last second or
    since the track started (the filter's depth is stale or none; book30 640: a start whose
    pair was refused, then re-acquired centre pairs only, and the filter sat 70 cm off) the
    re-acquired pair is the dense one, a 3D point on the ball; otherwise (here 4 frames after
    one), or with `reacquire_dense` off, the two centres as before (bottle23 640: a wrong
    re-acquisition's dense depth, 26 cm off, would have entered the filter)."""
    cam, path, frames, bg = scene
    rng = np.random.default_rng(5)
    ws = ((-0.6, 0.6), (-0.6, 0.6), (0.5, 1.6))
    # the 2D trackers do not search on their own: the stereo re-acquisition finds the ball
    tr = StereoHandTracker(cam, correspondence="dense", workspace=ws, reacquire_dense=dense,
                           filter=False, tracker_kw={"reacquire": False})
    run(tr, frames[:20])
    assert tr.started and tr._dense_age == 0
    if not recent:
        tr._dense_age = np.inf               # as after a start whose pair was refused
    blank = (bg.copy(), bg.copy())
    for _ in range(4):
        st = tr.update(*blank)
    assert st.lost_left and st.lost_right
    p_new = path[19] + np.array([0.12, -0.06, 0.05])        # back, somewhere else
    pair = (render_ball(cam, p_new, "left", bg, rng), render_ball(cam, p_new, "right", bg, rng))
    before = tr.reacquisitions
    st = tr.update(*pair)
    assert tr.reacquisitions == before + 1 and not st.lost_left and not st.lost_right
    if dense and not recent:
        assert st.match_left is not None and st.dense_points > 0
        # the visible surface's centre: about a radius nearer than the centre
        assert np.linalg.norm(st.p_raw_robot - p_new) < 0.04
    else:
        assert st.match_left is None and st.dense_points == 0


def test_palm_fit_on_a_pair_that_is_not_rectified_is_refused(scene, tmp_path):
    """The hand-model fit needs the dense segment cloud, which needs a rectified pair: a
    recording whose calibration is not rectified gets an error naming its calibration file
    (the tracker would fall back to NCC pairing and have no cloud to fit)."""
    import dataclasses
    import json

    from demograsp.errors import RecordingError

    cam = scene[0]
    c, s = np.cos(np.radians(2.0)), np.sin(np.radians(2.0))
    turned = dataclasses.replace(cam, R=np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]]))
    out, _truth = _ball_recording((turned,) + tuple(scene[1:]), tmp_path / "rec", 3)
    meta = json.loads((out / "recording.json").read_text())
    meta["tracking"] = {"correspondence": "dense", "hand_point": "segment",
                        "palm_fit_weight": 0.5}
    (out / "recording.json").write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="not rectified") as e:
        track_recording(out, progress=False)
    assert "calibration.yaml" in str(e.value)


def test_knn_offset_replaces_the_linear_one_within_its_gate_and_not_beyond():
    """`hand_offset_knn`: for a cloud like the calibration clouds (fresh random sigmas near
    theirs) the correction is the kNN's (here the calibration frames' common target, robot
    frame, turned into the left frame) in place of the linear one; for a cloud unlike any
    (sigmas three times as large) the linear one is kept."""
    from demograsp.tracking.offset_model import KnnOffset
    rng = np.random.default_rng()
    cam = StereoCamera.ideal((320, 240), 60.0, 0.10)
    T = _random_robot_T_left(rng)
    kw = dict(hand_offset=(-0.0376, 0.0011, 0.0123), hand_curl_up=-2.0)
    s0 = np.array([0.012, 0.025, 0.045])                 # ascending, as the descriptor is
    X = s0 * (1 + rng.normal(0, 0.05, (300, 3)))
    target = rng.normal(0, 0.02, 3)
    knn = KnnOffset(k=10).fit(X, np.tile(target, (300, 1)), ["sigmas"])
    W, bias = rng.normal(0, 0.2, (3, 3)), rng.normal(0, 0.01, 3)
    linear = {"features": ["sigmas"], "weights": W.tolist(), "bias": bias.tolist()}
    plain = StereoHandTracker(cam, T, **kw)
    both = StereoHandTracker(cam, T, hand_offset_linear=linear, hand_offset_knn=knn, **kw)
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2)])
    for factor, want_knn in ((1.0, True), (3.0, False)):
        s = s0[::-1] * factor * (1 + rng.normal(0, 0.02, 3))
        cov = _random_cloud_cov(rng, s)
        a = plain._palm_offset(p, cov, tracking=False)
        b = both._palm_offset(p, cov, tracking=False)
        want = T[:3, :3].T @ (target if want_knn else np.sort(s) @ W + bias)
        np.testing.assert_allclose(b - a, want, atol=1e-12)


def test_knn_offset_hints_resolve_beside_the_recording_and_bad_ones_are_refused(tmp_path):
    """palm_offset_knn: a relative path is the recording folder's, "package:NAME" one shipped
    with demograsp (the studio hand's: every descriptor group); a missing or broken file is
    refused naming it."""
    from demograsp.errors import RecordingError
    from demograsp.tracking.offset_model import KnnOffset
    from demograsp.tracking.stereo import (CLOUD_DESCRIPTORS, hint_tracker_kwargs,
                                           knn_offset_model, tracking_hints)
    rng = np.random.default_rng()
    KnnOffset(k=3).fit(rng.normal(0, 1, (50, 3)), rng.normal(0, 0.01, (50, 3)),
                       ["sigmas"]).save(tmp_path / "hand.npz")
    h = tracking_hints({"tracking": {"palm_offset_knn": "hand.npz"}}, tmp_path / "recording.json")
    tr = StereoHandTracker(StereoCamera.ideal((320, 240), 60.0, 0.1), **hint_tracker_kwargs(h))
    assert tr.hand_offset_knn.features_ == ["sigmas"] and tr.hand_offset_knn.k == 3
    studio = knn_offset_model("package:hand_offset_knn.npz")
    assert studio.features_ == list(CLOUD_DESCRIPTORS) and len(studio.Y_) > 10000
    with pytest.raises(RecordingError, match="no model file"):
        tracking_hints({"tracking": {"palm_offset_knn": "other.npz"}}, tmp_path / "recording.json")
    with pytest.raises(RecordingError, match="palm_offset_knn must be"):
        tracking_hints({"tracking": {"palm_offset_knn": 3}}, tmp_path / "recording.json")
    (tmp_path / "broken.npz").write_bytes(b"\x00" * 10)
    with pytest.raises(ValueError, match="broken.npz"):
        knn_offset_model(str(tmp_path / "broken.npz"))
    with pytest.raises(RecordingError, match="broken.npz"):
        tracking_hints({"tracking": {"palm_offset_knn": "broken.npz"}},
                       tmp_path / "recording.json")
    with pytest.raises(RecordingError, match="demograsp/data"):
        tracking_hints({"tracking": {"palm_offset_knn": "package:nothing.npz"}},
                       tmp_path / "recording.json")
    with pytest.raises(ValueError, match="demograsp/data"):
        knn_offset_model("package:../x.npz")
