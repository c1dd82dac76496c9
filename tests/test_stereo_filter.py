"""The 3D particle filter on a real reaching motion (DFKI motion capture) projected into a
virtual stereo pair with pixel noise; lost views, resampling, restarts, smoothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from demograsp.geometry.camera import StereoCamera
from demograsp.tracking.filter import ParticleFilter3D, estimate_pixel_noise, rts_smooth
from demograsp.tracking.stereo import filter_centres

MOCAP = Path(__file__).parent / "data" / "dfki_hand_mocap" / "recording.tsv"
FPS = 25.0


def load_mocap(marker: str = "hand_top") -> np.ndarray:
    """(T, 3) metres at 100 Hz of one marker of the Qualisys TSV export."""
    lines = MOCAP.read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("Frame\t"))
    j = lines[head].split("\t").index(f"{marker} X")
    rows = [line.split("\t")[j:j + 3] for line in lines[head + 1:] if line.strip()]
    return np.asarray(rows, float) / 1000.0


@pytest.fixture(scope="module")
def reach() -> np.ndarray:
    """About 12 s of the real hand path (several reach/withdraw cycles) at 25 Hz, placed
    ~1 m in front of the left camera (x right, y down, z forward)."""
    p = load_mocap()[::4][:300]
    p = p - p.mean(0)
    return p[:, [1, 2, 0]] * np.array([1.0, -1.0, 1.0]) + np.array([0.0, 0.05, 1.0])


@pytest.fixture(scope="module")
def cam() -> StereoCamera:
    return StereoCamera.ideal((640, 480), 60.0, 0.10)


def noisy_views(cam, p, sigma, rng):
    ul = cam.project(p, "left") + rng.normal(0, sigma, (len(p), 2))
    ur = cam.project(p, "right") + rng.normal(0, sigma, (len(p), 2))
    return ul, ur


def rmse(a, b, skip=10):
    e = np.linalg.norm(a - b, axis=1)[skip:]
    return float(np.sqrt(np.mean(e ** 2)))


def test_mocap_loader_is_real_motion():
    p = load_mocap()
    assert p.shape == (6000, 3)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) * 100.0
    assert 0.05 < np.median(speed) < 0.5          # ~0.16 m/s median (README)


@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_filter_error_shrinks_on_noisy_real_reach(reach, cam, seed):
    rng = np.random.default_rng(seed)
    sigma = 1.5
    ul, ur = noisy_views(cam, reach, sigma, rng)
    raw = cam.triangulate(ul, ur)
    pf = ParticleFilter3D(cam, pixel_sigma=sigma, dt=1 / FPS, seed=rng)
    est = [pf.step(a, b) for a, b in zip(ul, ur)]
    filt = np.array([e.p_left for e in est])
    means = np.array([np.r_[e.p_left, e.v_left] for e in est])
    smooth, _ = rts_smooth(means, np.array([e.cov6 for e in est]), 1 / FPS, pf.accel_sigma,
                           velocity_tau=pf.velocity_tau)
    e_raw, e_filt, e_smooth = rmse(raw, reach), rmse(filt, reach), rmse(smooth[:, :3], reach)
    assert e_filt < 0.85 * e_raw
    assert e_smooth < 0.85 * e_filt
    assert e_smooth < 0.02
    assert all(0.0 <= e.confidence <= 1.0 for e in est)


def test_one_view_lost_continues_on_the_other_ray(reach, cam):
    """Right view lost for 0.8 s mid-reach: the estimate stays on the left view's line of
    sight (its left projection is right), only its depth coasts on the motion model."""
    gap = np.zeros(len(reach), bool)
    gap[120:140] = True
    worst = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        ul, ur = noisy_views(cam, reach, 1.0, rng)
        pf = ParticleFilter3D(cam, pixel_sigma=1.0, dt=1 / FPS, seed=seed)
        est = [pf.step(a, None if g else b) for a, b, g in zip(ul, ur, gap)]
        p = np.array([e.p_left for e in est])
        conf = np.array([e.confidence for e in est])
        err = np.linalg.norm(p - reach, axis=1)
        proj = cam.project(p[gap], "left")
        assert np.median(np.linalg.norm(proj - cam.project(reach[gap], "left"), axis=1)) < 2.0
        assert np.median(conf[gap]) < 0.6 * np.median(conf[100:120])
        assert np.sqrt(np.mean(err[150:200] ** 2)) < 0.03      # recovered with both views
        worst.append(err[gap].max())
    # the true depth changes ~10 cm during the gap; coasting keeps most runs within that
    assert np.median(worst) < 0.10 and max(worst) < 0.35


def test_resampling_does_not_collapse(cam):
    rng = np.random.default_rng(3)
    p = np.array([0.05, -0.02, 0.9])
    pf = ParticleFilter3D(cam, n_particles=800, pixel_sigma=1.0, dt=1 / FPS, seed=4)
    for _ in range(300):
        ul = cam.project(p[None], "left")[0] + rng.normal(0, 1.0, 2)
        ur = cam.project(p[None], "right")[0] + rng.normal(0, 1.0, 2)
        est = pf.step(ul, ur)
    uniq = len(np.unique(np.round(pf.particles[:, :3], 7), axis=0))
    assert uniq > 0.5 * pf.n
    assert np.all(pf.particles[:, :3].std(0) > 1e-4)
    assert np.linalg.norm(est.p_left - p) < 0.02
    assert est.ess > 0.0 and np.isfinite(est.cov).all()


def test_restart_after_a_jump(cam):
    pf = ParticleFilter3D(cam, pixel_sigma=1.0, dt=1 / FPS, seed=0)
    a, b = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.1, 0.8])
    for _ in range(20):
        pf.step(cam.project(a[None], "left")[0], cam.project(a[None], "right")[0])
    est = pf.step(cam.project(b[None], "left")[0], cam.project(b[None], "right")[0])
    assert est.reinit
    assert np.linalg.norm(est.p_left - b) < 0.05


def test_same_seed_same_result(reach, cam):
    ul, ur = noisy_views(cam, reach[:60], 1.0, np.random.default_rng(0))
    runs = []
    for _ in range(2):
        pf = ParticleFilter3D(cam, dt=1 / FPS, seed=11)
        runs.append(np.array([pf.step(a, b).p_left for a, b in zip(ul, ur)]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_single_view_start_spreads_along_the_ray(cam):
    pf = ParticleFilter3D(cam, seed=0)
    uv = np.array([400.0, 200.0])
    pf.init_ray(uv, "right", depth_range=(0.5, 1.5))
    _, pr = pf.project(pf.particles[:, :3])
    assert np.allclose(pr, uv, atol=1e-6)
    depth = pf.particles[:, :3] @ cam.R.T + cam.T
    assert depth[:, 2].min() > 0.45 and depth[:, 2].max() < 1.6


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), sigma=st.floats(0.5, 3.0))
def test_pixel_noise_estimate(reach, cam, seed, sigma):
    rng = np.random.default_rng(seed)
    clean = cam.project(reach, "left")
    got = estimate_pixel_noise(clean + rng.normal(0, sigma, clean.shape))
    assert got == pytest.approx(sigma, rel=0.25)


def test_filter_centres_offline_beats_raw_and_handles_gaps(reach, cam):
    rng = np.random.default_rng(5)
    ul, ur = noisy_views(cam, reach, 1.5, rng)
    lost_l = np.zeros(len(reach), bool)
    lost_r = np.zeros(len(reach), bool)
    lost_l[:3] = lost_r[:3] = True                   # hand not found yet
    lost_r[200:210] = True
    ones = np.ones(len(reach))
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    p, conf, info = filter_centres(cam, ul, ur, ones, ones, lost_l, lost_r, FPS, T)
    assert np.isnan(p[:3]).all() and np.isfinite(p[3:]).all()
    assert info["pixel_sigma"] == pytest.approx(1.5, rel=0.3)
    raw = cam.triangulate(ul, ur) + T[:3, 3]
    truth = reach + T[:3, 3]
    assert rmse(p[3:], truth[3:]) < 0.6 * rmse(raw[3:], truth[3:])
    assert conf[200:210].mean() < conf[190:200].mean()


def test_optimal_proposal_follows_a_sharp_measurement(reach, cam):
    """With precise centres (0.1 px, as dense stereo gives) the plain SIR filter lags the fast
    parts of the real reach (few particles land where the sharp likelihood is); drawing the
    motion noise given the measurement (the default proposal) beats the raw triangulation,
    roughly halves the prior proposal's error and has no such lag spikes."""
    rng = np.random.default_rng()
    seed = int(rng.integers(1 << 30))
    ul = cam.project(reach, "left") + rng.normal(0, 0.1, (len(reach), 2))
    ur = cam.project(reach, "right") + rng.normal(0, 0.1, (len(reach), 2))
    raw = np.linalg.norm(cam.triangulate(ul, ur) - reach, axis=1)[10:]
    errs = {}
    for prop in ("prior", "optimal"):
        pf = ParticleFilter3D(cam, pixel_sigma=0.1, dt=1 / FPS, seed=seed, proposal=prop)
        p = np.array([pf.step(a, b).p_left for a, b in zip(ul, ur)])
        errs[prop] = np.linalg.norm(p - reach, axis=1)[10:]
    rms = {k: float(np.sqrt(np.mean(v ** 2))) for k, v in errs.items()}
    assert rms["optimal"] < float(np.sqrt(np.mean(raw ** 2))), (rms, seed)
    assert rms["optimal"] < 0.7 * rms["prior"], (rms, seed)
    assert errs["optimal"].max() < errs["prior"].max(), seed
    with pytest.raises(ValueError):
        ParticleFilter3D(cam, proposal="best")


def test_score_power_trusts_a_low_score_jump_less(cam):
    """Scores raised to a power make a low-score measurement (the trackers sliding off a fast
    hand) count far less against the motion model than a well-scored one: after a run of
    good frames on a still point, a jump seen with a dropped score moves the estimate less.
    Fresh random point and jump each run."""
    rng = np.random.default_rng()
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.9, 1.2)])
    ul, ur = cam.project(p[None], "left")[0], cam.project(p[None], "right")[0]
    jump = rng.uniform(3.0, 5.0) * np.array([rng.choice([-1.0, 1.0]), 0.0])
    moved = {1.0: 0.0, 8.0: 0.0}
    for power in moved:
        for seed in range(4):               # the mean over filter seeds, not one draw
            pf = ParticleFilter3D(cam, pixel_sigma=1.0, score_power=power, seed=seed)
            pf.init(p, sigma=0.01)
            for _ in range(15):
                pf.predict()
                est = pf.update(ul, ur, 0.9, 0.9)
            before = est.p_left.copy()
            pf.predict()
            est = pf.update(ul + jump, ur + jump, 0.6, 0.6)
            moved[power] += float(np.linalg.norm(est.p_left - before)) / 4
            assert 0.0 <= est.confidence <= 1.0
    assert moved[8.0] < 0.85 * moved[1.0]
