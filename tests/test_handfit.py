"""The hand-model fit (`tracking.handfit`): ICP of the hand's camera-facing side to a cloud,
and the frame-to-frame `PalmFitter` with its gate. Clouds are the model itself, posed at
random and sampled afresh (other points than the model's), with stereo-like noise."""

from __future__ import annotations

import numpy as np
import pytest

from demograsp.synth import hand as HM
from demograsp.tracking.handfit import (CANDIDATES, PalmFitter, SurfaceModels, _rotation,
                                        hand_model, model_points)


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


def test_palm_fitter_follows_a_moving_hand_and_refuses_a_far_guess(hand):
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
        fit = fitter.update(cloud, centre, t + bias, tracking=i > 0)
        assert fit is not None and fit.accepted
        errs.append(np.linalg.norm(fit.palm - t))
    # much closer than the guess it was given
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
