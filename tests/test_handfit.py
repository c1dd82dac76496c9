"""The hand-model fit (`tracking.handfit`): ICP of the hand's camera-facing side to a cloud,
and the frame-to-frame `PalmFitter` with its gate. Clouds are the model itself, posed at
random and sampled afresh (other points than the model's), with stereo-like noise."""

from __future__ import annotations

import numpy as np
import pytest

from demograsp.synth import hand as HM
from demograsp.tracking.handfit import (CANDIDATES, DepthWindow, PalmFitter, SurfaceModels,
                                        _rotation, hand_model, model_points)


@pytest.fixture(scope="module")
def hand():
    return hand_model()


def _posture(k: int) -> np.ndarray:
    _name, grasp, aperture = CANDIDATES[k]
    return HM.posture_vector("open") if grasp is None else \
        HM.preshape(grasp, np.array([aperture]))[0]


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix()


def _visible_cloud(hand, k: int, R: np.ndarray, t: np.ndarray, rng: np.random.Generator,
                   n: int = 300, noise: float = 0.0015) -> np.ndarray:
    """What the cameras (at the origin) see of posture k at pose (R, t), with noise."""
    P, N = model_points(hand, _posture(k), rng, 3e4)
    W = P @ R.T + t
    vis = np.einsum("ij,ij->i", N @ R.T, -W) > 0
    cloud = W[vis] + rng.normal(0, noise, (int(vis.sum()), 3))
    return cloud[rng.choice(len(cloud), min(n, len(cloud)), replace=False)]


K640 = np.array([[554.0, 0.0, 320.0], [0.0, 554.0, 240.0], [0.0, 0.0, 1.0]])


def _depth_window(hand, k: int, R: np.ndarray, t: np.ndarray, rng: np.random.Generator,
                  background: float = 1.6, occluder: tuple | None = None) -> DepthWindow:
    """What a 640x480 camera at the origin sees on a 2-px grid around posture k at (R, t):
    the hand's nearest surface (z-buffered points), a wall at `background` m behind it, and
    optionally a box `occluder` = (x0, x1, y0, y1, z) of non-hand pixels in front."""
    P, _N = model_points(hand, _posture(k), rng, 1e5)
    W = P @ R.T + t
    u = K640[0, 0] * W[:, 0] / W[:, 2] + K640[0, 2]
    v = K640[1, 1] * W[:, 1] / W[:, 2] + K640[1, 2]
    c = K640[:2, :2] @ (t[:2] / t[2]) + K640[:2, 2]
    ys, xs = np.mgrid[int(c[1]) - 120:int(c[1]) + 120:2, int(c[0]) - 120:int(c[0]) + 120:2]
    z = np.full(xs.shape, background)
    hand_px = np.zeros(xs.shape, bool)
    gx = np.rint((u - xs[0, 0]) / 2).astype(int)
    gy = np.rint((v - ys[0, 0]) / 2).astype(int)
    ok = (gx >= 0) & (gy >= 0) & (gx < xs.shape[1]) & (gy < xs.shape[0])
    np.minimum.at(z, (gy[ok], gx[ok]), W[ok, 2])
    hand_px[gy[ok], gx[ok]] = True
    if occluder is not None:
        x0, x1, y0, y1, zo = occluder
        box = (xs >= x0) & (xs < x1) & (ys >= y0) & (ys < y1) & (z > zo)
        z[box], hand_px[box] = zo, False
    z = z + rng.normal(0, 0.002, z.shape)
    return DepthWindow.from_points(np.c_[xs.ravel(), ys.ravel()], z.ravel(), hand_px.ravel(),
                                   K640, 2)


def test_free_space_tells_a_pose_that_is_seen_through_from_one_that_is_hidden(hand):
    rng = np.random.default_rng()
    models = SurfaceModels.shared()
    for _ in range(5):
        k = int(rng.integers(len(CANDIDATES)))
        # the palm toward the cameras, turned at random by up to ~35 degrees
        R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]) @ _rotation(
            rng.normal(0, 0.35, 3))
        t = np.r_[rng.uniform(-0.1, 0.1, 2), rng.uniform(0.9, 1.1)]
        win = _depth_window(hand, k, R, t, rng)
        assert models.violation(k, R, t, win) < 0.05
        # 5 cm sideways: much of the model now lies where the wall was seen through it
        d = np.r_[rng.normal(size=2), 0.0]
        moved = t + 0.05 * d / np.linalg.norm(d)
        assert models.violation(k, R, moved, win) > 0.15
        # a box in front of half the hand hides it: hidden is not seen through
        c = K640[:2, :2] @ (t[:2] / t[2]) + K640[:2, 2]
        hidden = _depth_window(hand, k, R, t, rng,
                               occluder=(c[0] - 150, c[0], c[1] - 150, c[1] + 150, t[2] - 0.15))
        assert models.violation(k, R, t, hidden) < 0.05
    # no depth at all: nothing to judge by
    empty = DepthWindow(np.full((4, 4), np.nan, np.float32), np.zeros((4, 4), bool), 0, 0, 2,
                        K640)
    assert models.violation(0, R, t, empty) == 0.0
    assert DepthWindow.from_points(np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool), K640,
                                   2) is None


def test_icp_recovers_the_palm_of_a_randomly_posed_hand(hand):
    rng = np.random.default_rng()
    models = SurfaceModels.shared()
    errs = []
    for _ in range(40):
        k = int(rng.integers(len(CANDIDATES)))
        R, t = _random_rotation(rng), np.r_[rng.uniform(-0.2, 0.2, 2), rng.uniform(0.8, 1.2)]
        cloud = _visible_cloud(hand, k, R, t, rng)
        w = rng.normal(size=3)
        R0 = R @ _rotation(w / np.linalg.norm(w) * np.radians(8))   # 8 degrees off
        d = rng.normal(size=3)
        t0 = t + d / np.linalg.norm(d) * 0.01                     # 1 cm off
        _R, t1, rms = models.icp(k, cloud, R0, t0, iters=10)
        errs.append(np.linalg.norm(t1 - t))
        assert np.isfinite(rms)
    errs = np.array(errs)
    # edge-on hands (little of the palm in view) may keep a few mm; most converge
    assert np.median(errs) < 0.002, np.round(np.sort(errs) * 100, 2)
    assert np.mean(errs < 0.003) >= 0.8, np.round(np.sort(errs) * 100, 2)


def test_many_starts_at_once_fit_as_if_each_ran_alone(hand):
    rng = np.random.default_rng()
    models = SurfaceModels.shared()
    k = int(rng.integers(len(CANDIDATES)))
    R, t = _random_rotation(rng), np.r_[rng.uniform(-0.2, 0.2, 2), rng.uniform(0.8, 1.2)]
    cloud = _visible_cloud(hand, k, R, t, rng, n=200)
    # mixed postures; starts near the pose, turned far from it, and 20 cm off
    ks = rng.integers(len(CANDIDATES), size=9)
    R0 = np.array([R @ _rotation(rng.normal(0, s, 3)) for s in [0.1] * 3 + [2.0] * 6])
    t0 = t + rng.normal(0, 0.01, (9, 3))
    t0[-1] += 0.2
    Rs, ts, res = models.icp_many(ks, cloud, R0, t0, iters=5)
    assert np.isfinite(res[:3]).all()
    # too few points to match (< 10): no fit (inf), the start given back
    Rf, tf, rf = models.icp_many(ks, cloud[:9], R0, t0)
    assert np.isinf(rf).all() and np.array_equal(Rf, R0) and np.array_equal(tf, t0)
    for i in range(9):
        Ri, ti, ri = models.icp(int(ks[i]), cloud, R0[i], t0[i], iters=5)
        assert np.allclose(Rs[i], Ri, atol=1e-9) and np.allclose(ts[i], ti, atol=1e-9)
        assert ri == res[i] or abs(ri - res[i]) < 1e-12
    # the free-space test of many poses at once: each as if alone
    win = _depth_window(hand, k, R, t, rng)
    many = models.violation_many(ks, Rs, ts, win)
    assert np.allclose(many, [models.violation(int(ks[i]), Rs[i], ts[i], win)
                              for i in range(9)], atol=1e-12)
    assert (many >= 0).all() and (many <= 1).all() and many.std() > 0


def test_the_nearest_point_grid_holds_the_kd_trees_nearest_point():
    rng = np.random.default_rng()
    models = SurfaceModels.shared()
    k = int(rng.integers(len(CANDIDATES)))
    P, N = models.points[k], models.normals[k]
    i = rng.integers(0, len(P), 3000)
    # points within about a centimetre of the surface, as the cloud is near convergence
    Q = P[i] + N[i] * rng.uniform(-0.01, 0.01, (3000, 1)) + rng.normal(0, 0.003, (3000, 3))
    _d, nearest = models.trees[k].query(Q)
    found = (models.near(k, Q) == nearest[:, None]).any(axis=1)
    assert found.mean() > 0.95, found.mean()       # 0.985 measured
    # far outside the grid: its edge's candidates, still valid model indices
    far = models.near(k, np.array([[1.0, -1.0, 2.0], [-5.0, 0.0, 0.0]]))
    assert far.shape == (2, models.near(k, Q[:1]).shape[1])
    assert ((far >= 0) & (far < len(P))).all()


@pytest.mark.parametrize("with_window", [False, True])
def test_palm_fitter_follows_a_moving_hand_and_refuses_a_far_guess(hand, with_window):
    rng = np.random.default_rng()
    fitter = PalmFitter(seed=int(rng.integers(1 << 30)))
    k = 0                                                       # the open hand
    # the palm facing the cameras (hand +z toward the origin), turned a little at random
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]) @ _rotation(rng.normal(0, 0.2, 3))
    p0, v = np.array([0.0, 0.05, 1.0]), np.array([0.006, -0.002, 0.004])   # m per frame
    bias = rng.normal(size=3)
    bias *= 0.015 / np.linalg.norm(bias)        # the tracker's own palm estimate: 1.5 cm off
    errs = []
    for i in range(25):
        t = p0 + i * v
        cloud = _visible_cloud(hand, k, R, t, rng, n=600)
        centre = cloud.mean(0)
        win = _depth_window(hand, k, R, t, rng) if with_window else None
        fit = fitter.update(cloud, centre, t + bias, tracking=i > 0, window=win)
        assert fit is not None
        if fit.accepted:
            assert fit.violation <= 0.1 if with_window else fit.violation == 0.0
            errs.append(np.linalg.norm(fit.palm - t))
    # nearly every fit used (a cold search or a frame may be refused as seen through: of 150
    # draws with the window, 138 kept all 25, 7 kept 24, 4 kept 23 and 1 kept 22), and much
    # closer than the guess it was given
    assert len(errs) >= 20, len(errs)
    assert np.median(errs) < 0.004, np.round(np.array(errs) * 100, 2)
    # a guess 6 cm off the hand (the tracker elsewhere): the fit is not used
    t = p0 + 25 * v
    cloud = _visible_cloud(hand, k, R, t, rng, n=600)
    fit = fitter.update(cloud, cloud.mean(0), t + np.array([0.06, 0.0, 0.0]))
    assert fit is None or not fit.accepted


def test_palm_fitter_needs_a_cloud():
    fitter = PalmFitter()
    assert fitter.update(np.zeros((10, 3)), np.zeros(3), np.zeros(3)) is None
    assert fitter.update(np.ones((100, 3)), np.full(3, np.nan), np.ones(3)) is None


def test_palm_fit_hint_reaches_the_tracker_and_bad_ones_are_refused(tmp_path):
    from demograsp.errors import RecordingError
    from demograsp.geometry.camera import StereoCamera
    from demograsp.tracking.stereo import (StereoHandTracker, hint_tracker_kwargs,
                                           tracking_hints)

    h = tracking_hints({"tracking": {"palm_fit_weight": "0.5", "hand_point": "segment",
                                     "correspondence": "dense"}})
    kw = hint_tracker_kwargs(h)
    assert kw["palm_fit"] == 0.5
    assert "palm_fit_every" not in kw
    h3 = tracking_hints({"tracking": {"palm_fit_weight": 0.5, "palm_fit_every": 4,
                                      "hand_point": "segment", "correspondence": "dense"}})
    assert hint_tracker_kwargs(h3)["palm_fit_every"] == 4
    for bad in (0, "x", 2.5, True, None):
        with pytest.raises(RecordingError, match="palm_fit_every"):
            tracking_hints({"tracking": {"palm_fit_every": bad}}, tmp_path / "r.json")
    cam = StereoCamera.ideal((640, 480), 60.0, 0.10)
    assert StereoHandTracker(cam, **kw).palm_fitter is not None
    assert StereoHandTracker(cam, correspondence="dense").palm_fitter is None
    for bad in (1.5, "x"):
        with pytest.raises(RecordingError, match="palm_fit_weight"):
            tracking_hints({"tracking": {"palm_fit_weight": bad}}, tmp_path / "r.json")
    with pytest.raises(RecordingError, match="palm_fit_weight needs hand_point"):
        tracking_hints({"tracking": {"palm_fit_weight": 0.5, "hand_point": "segment"}},
                       tmp_path / "r.json")           # no dense pairing: no segment cloud
    with pytest.raises(ValueError, match="palm_fit"):
        StereoHandTracker(cam, palm_fit=-0.1)
    for bad in (0, 1.5):
        with pytest.raises(ValueError, match="palm_fit_every"):
            StereoHandTracker(cam, correspondence="dense", hand_point="segment", palm_fit=0.5,
                              palm_fit_every=bad)
