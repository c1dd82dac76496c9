"""The 3D particle filter on a real reaching motion (DFKI motion capture) projected into a
virtual stereo pair with pixel noise; lost views, resampling, restarts, smoothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from demograsp.geometry.camera import StereoCamera
from demograsp.tracking.filter import (ParticleFilter3D, estimate_pixel_noise,
                                      estimate_point_noise, rts_smooth)
from demograsp.tracking.stereo import (filter_centres, occlusion_depth_scale,
                                      relative_scores)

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


def random_cov(rng: np.random.Generator) -> np.ndarray:
    """A random anisotropic 3x3 covariance, sds 2-6 mm, random axes."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return (q * rng.uniform(0.002, 0.006, 3) ** 2) @ q.T


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_point_noise_estimate_recovers_the_covariance(reach, seed):
    """Second differences of the real reach plus fresh anisotropic 3D noise give back the
    noise covariance (a few wild points left out; the motion's own curvature adds a
    little; ~150 effective samples: variances within 0.5-2x along every direction)."""
    rng = np.random.default_rng(seed)
    C = random_cov(rng)
    p = reach + rng.multivariate_normal(np.zeros(3), C, len(reach))
    p[rng.choice(len(p), 5, replace=False)] += 0.2          # a few jumps
    got = estimate_point_noise(p)
    ev = np.linalg.eigvalsh(np.linalg.solve(np.linalg.cholesky(C), np.linalg.solve(
        np.linalg.cholesky(C), got).T))                        # whitened: ~ identity
    assert np.all(ev > 0.5) and np.all(ev < 2.0), ev
    valid = np.zeros(len(p), bool)
    assert np.allclose(estimate_point_noise(p, valid), np.eye(3) * 1e-6)   # too few: floor


def test_point_noise_of_a_track_still_along_an_axis_is_the_floor_there():
    """A track that does not move at all along one random axis (a still, noise-free synthetic
    scene gives exactly repeated points) has no noise there: the floor, not a singular-matrix
    error; the other axes keep their noise. Fresh noise and axis each run."""
    rng = np.random.default_rng()
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    n = 200
    p = rng.normal(0, 0.004, (n, 3))
    p[:, 0] = 0.0                                       # still along q's first column
    p = p @ q.T + rng.uniform(-0.3, 0.3, 3)
    got = estimate_point_noise(p)
    assert q[:, 0] @ got @ q[:, 0] == pytest.approx(1e-6, rel=1e-6)
    for k in (1, 2):                                    # 4 mm noise: 6 C = 6 * 16e-6 / 6
        assert 0.5 * 16e-6 < q[:, k] @ got @ q[:, k] < 2 * 16e-6
    still = np.tile(rng.uniform(-0.3, 0.3, 3), (n, 1))
    assert np.allclose(estimate_point_noise(still), np.eye(3) * 1e-6)


def dense_like_pairs(cam, p, rng, C):
    """Both views projected from ONE noisy 3D point per frame (as dense pairing feeds the
    filter): the views' pixel errors are correlated and the disparity is precise."""
    q = p + rng.multivariate_normal(np.zeros(3), C, len(p))
    return cam.project(q, "left"), cam.project(q, "right")


def test_measured_noise_beats_the_pixel_model_on_dense_like_pairs(cam):
    """Pairs from one 3D point (depth noise 3 mm, lateral 1 mm) look like ~1 px of centre
    noise per view, which the pixel model turns into centimetres of depth noise, so on the
    real reach played 3x faster its forward filter lags in depth; the measured covariance
    follows it (smoothed: below the raw points), and "auto" picks it. Independent centres
    keep the pixel model under "auto"."""
    rng = np.random.default_rng()
    p = load_mocap()[::12][:300]
    p = p - p.mean(0)
    fast = p[:, [1, 2, 0]] * np.array([1.0, -1.0, 1.0]) + np.array([0.0, 0.05, 1.0])
    ray = np.array([0.0, 0.0, 1.0])
    C = np.diag([0.001, 0.001, 0.003]) ** 2
    ul, ur = dense_like_pairs(cam, fast, rng, C)
    n = len(fast)
    ones, lost = np.ones(n), np.zeros(n, bool)
    raw = rmse(cam.triangulate(ul, ur), fast)
    seed = int(rng.integers(1 << 30))
    err = {}
    for mode in ("pixel", "measured", "auto"):
        for smooth in (False, True):
            P, _c, info = filter_centres(cam, ul, ur, ones, ones, lost, lost, FPS,
                                         measurement_noise=mode, noise_scale=1.0, seed=seed,
                                         smooth=smooth)
            err[mode, smooth] = rmse(P, fast)
        if mode == "auto":
            got = info["measurement_cov"]
            assert got is not None
            # the fast motion's own curvature adds a little (sd within ~1.6x)
            assert 0.5 * C[2, 2] < float(ray @ got @ ray) < 2.5 * C[2, 2]
    assert err["measured", False] < 0.5 * err["pixel", False], (err, seed)
    assert err["measured", True] < raw, (err, raw, seed)
    assert err["auto", True] == pytest.approx(err["measured", True])
    ul2, ur2 = noisy_views(cam, fast, 1.0, rng)           # independent centres
    _p, _c, info = filter_centres(cam, ul2, ur2, ones, ones, lost, lost, FPS)
    assert info["measurement_cov"] is None
    with pytest.raises(ValueError):
        filter_centres(cam, ul, ur, ones, ones, lost, lost, FPS, measurement_noise="best")


def _settled_at(pf: ParticleFilter3D, cam: StereoCamera, p: np.ndarray) -> np.ndarray:
    """Start the filter at the still point p and feed it p's projections for 15 frames;
    return its estimate (left frame)."""
    pf.init(p, sigma=0.005)
    ul, ur = cam.project(p[None], "left")[0], cam.project(p[None], "right")[0]
    for _ in range(15):
        pf.predict()
        est = pf.update(ul, ur)
    return est.p_left.copy()


def test_robust_measurement_resists_one_wild_pair(cam):
    """With a sharp measured covariance the optimal proposal moves every particle toward a
    wild pair (20-30 cm off along the ray, fresh each run); the Student-t inflation keeps
    the estimate near the still hand."""
    rng = np.random.default_rng()
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.9, 1.2)])
    wild = p * (1.0 + rng.uniform(0.2, 0.3) / np.linalg.norm(p))
    C = np.diag([0.001, 0.001, 0.003]) ** 2
    moved = {}
    for robust in (False, True):
        pf = ParticleFilter3D(cam, pixel_sigma=0.5, seed=int(rng.integers(1 << 30)),
                              measurement_cov=C, robust_measurement=robust)
        before = _settled_at(pf, cam, p)
        pf.predict()
        est = pf.update(cam.project(wild[None], "left")[0], cam.project(wild[None], "right")[0])
        moved[robust] = float(np.linalg.norm(est.p_left - before))
    assert moved[True] < 0.3 * moved[False], moved


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_relative_scores_see_drops_not_levels(seed):
    """A view with its own steady level scores ~1 against its running median; a drop below
    it shows as the ratio; frames not valid do not count in the reference."""
    rng = np.random.default_rng(seed)
    level = rng.uniform(0.5, 0.95)
    sc = np.clip(level + rng.normal(0, 0.005, 200), 0, 1)
    sc[150:155] = level * 0.7
    valid = np.ones(200, bool)
    valid[100:110] = False
    sc[100:110] = 0.0
    rel = relative_scores(sc, valid, 50)
    assert np.all(rel <= 1.0)
    # the noise (0.005) is up to 1 % of the level: 5 sigma below 1 at the lowest level
    assert np.all(rel[60:100] > 0.95)
    assert np.allclose(rel[150:155], 0.7, atol=0.03)
    assert np.all(rel[156:200] > 0.95)                     # the drop is not the new level


def test_occlusion_depth_scale_flags_a_shrunk_segment():
    """Point counts at their own level give 1; a run far below the running median (the
    hand behind an object) gets (ratio / q)^power; frames without a dense point stay 1
    and do not pull the reference down. Fresh random level each run."""
    rng = np.random.default_rng()
    level = rng.uniform(300, 1200)
    n = np.round(level * rng.uniform(0.9, 1.1, 200))
    n[120:130] = np.round(level * 0.2)
    n[60:70] = 0
    valid = n > 0
    f = occlusion_depth_scale(n, valid, ratio=0.6, power=4.0)
    assert np.all(f >= 1.0)
    assert np.all(f[:120] == 1.0) and np.all(f[135:] == 1.0)
    q = n[120:123] / np.median(n[70:120])
    assert np.allclose(f[120:123], (0.6 / q) ** 4, rtol=0.15)
    assert np.all(f[123:130] > 10.0)      # the flagged run does not enter the reference


def test_occlusion_reference_holds_through_a_long_occlusion():
    """A long run of shrunk counts (the hand behind a bottle for 80 frames, counts drifting
    between 0.1 and 0.5 of the level) stays flagged to its end with the reference taken from
    admitted frames, where the trailing median took the run in and let its second half
    through; after the run the counts at their level give 1 again; a run longer than `span`
    frames becomes the new level after `span` frames; a mild drop (above `admit`) is followed
    within `window` frames. Fresh random counts each run."""
    rng = np.random.default_rng()
    level = rng.uniform(300, 1200)
    n = np.round(level * rng.uniform(0.9, 1.1, 400))
    n[150:230] = np.round(level * rng.uniform(0.1, 0.45, 80))
    valid = np.ones(400, bool)
    valid[rng.choice(400, 20, replace=False)] = False      # a few frames without a pair
    f = occlusion_depth_scale(n, valid, window=50, span=150)
    run = np.arange(150, 230)[valid[150:230]]
    assert np.all(f[run] > 1.0)
    assert np.all(f[230:] == 1.0) and np.all(f[:150] == 1.0)
    assert np.all(f[~valid] == 1.0)
    old = occlusion_depth_scale(n, valid, window=50, reference="trailing")
    assert np.any(old[run] == 1.0)
    m = n.copy()
    m[150:] = np.round(level * rng.uniform(0.2, 0.3, 250))  # the level itself changes
    g = occlusion_depth_scale(m, np.ones(400, bool), window=50, span=150)
    assert np.all(g[150:290] > 1.0)
    assert np.all(g[300:] == 1.0)
    # a real change to 0.55 of the level (the hand turning): flagged at first, then followed,
    # since such counts still enter the reference; with admit = ratio they stay flagged
    k = n.copy()
    k[150:] = np.round(level * rng.uniform(0.53, 0.57, 250))
    h = occlusion_depth_scale(k, np.ones(400, bool), window=50, span=150, admit=0.5)
    assert np.all(h[150:155] > 1.0) and np.all(h[200:] == 1.0)
    strict = occlusion_depth_scale(k, np.ones(400, bool), window=50, span=150, admit=0.6)
    assert np.all(strict[150:290] > 1.0)
    with pytest.raises(ValueError, match="reference"):
        occlusion_depth_scale(n, valid, reference="mean")
    with pytest.raises(ValueError, match="span"):
        occlusion_depth_scale(n, valid, span=0)


def _moved_by_jump(cam: StereoCamera, p: np.ndarray, q: np.ndarray, C: np.ndarray,
                   scale: float, **kw) -> tuple[float, np.ndarray]:
    """A filter settled at p (measured noise C) is shown the projections of q once, with
    depth scale `scale`: (how far its estimate moved, mean of filter seeds 0-2; the three
    estimates (3, 3))."""
    tot, ests = 0.0, []
    for seed in range(3):
        pf = ParticleFilter3D(cam, pixel_sigma=0.5, seed=seed, measurement_cov=C, **kw)
        before = _settled_at(pf, cam, p)
        pf.predict()
        qq = np.asarray(q, float)[None]
        est = pf.update(cam.project(qq, "left")[0], cam.project(qq, "right")[0],
                        depth_scale=scale)
        tot += float(np.linalg.norm(est.p_left - before)) / 3
        ests.append(est.p_left)
    return tot, np.array(ests)


def test_depth_scale_keeps_the_ray_and_lets_the_depth_coast(cam):
    """A measurement jumped along its viewing ray (as a half-hidden hand's visible centre
    does) moves a filter with a large depth scale far less, while a sideways jump still
    moves it as much. Fresh random point and jumps each run."""
    rng = np.random.default_rng()
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.9, 1.2)])
    ray = p / np.linalg.norm(p)
    side = np.cross(ray, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    C = np.diag([0.001, 0.001, 0.003]) ** 2
    moved = {}
    for kind, jump in (("depth", ray * rng.uniform(0.04, 0.06)),
                       ("side", side * rng.uniform(0.01, 0.02))):
        for scale in (1.0, 400.0):
            moved[kind, scale] = _moved_by_jump(cam, p, p + jump, C, scale)[0]
    assert moved["depth", 400.0] < 0.4 * moved["depth", 1.0], moved
    assert moved["side", 400.0] > 0.7 * moved["side", 1.0], moved


def test_smoothing_runs_across_the_filters_own_restart(reach, cam):
    """Both views drift 25-125 px sideways for 5 frames (the visible part of a hand sliding
    off it), then are lost for 10: the filter coasts away, and when the hand is seen again
    it restarts itself. Smoothed across that restart, the coasted frames are pulled back by
    the frames after it; cut there (`smooth_across_reinit=False`), they keep the drift. A
    restart of the trackers (`restarts`) is cut either way. Fresh noise and place each run."""
    rng = np.random.default_rng()
    ul, ur = noisy_views(cam, reach, 1.0, rng)
    n = len(reach)
    k = int(rng.integers(60, 220))
    drift = 25.0 * np.arange(1, 6)
    ul[k - 5:k, 0] += drift
    ur[k - 5:k, 0] += drift
    lost = np.zeros(n, bool)
    lost[k:k + 10] = True
    ones = np.ones(n)
    seed = int(rng.integers(1 << 30))
    err, out = {}, {}
    for across in (False, True):
        P, _c, info = filter_centres(cam, ul, ur, ones, ones, lost, lost, FPS, seed=seed,
                                     smooth_across_reinit=across)
        assert info["restarts"] == 2                     # the start and the one after the gap
        err[across] = float(np.sqrt(np.mean(np.sum((P[k:k + 10] - reach[k:k + 10]) ** 2, 1))))
        restarts = np.zeros(n, bool)
        restarts[k + 10] = True
        out[across] = filter_centres(cam, ul, ur, ones, ones, lost, lost, FPS, seed=seed,
                                     smooth_across_reinit=across, restarts=restarts)[0]
    assert err[True] < 0.6 * err[False], (err, k, seed)
    assert np.array_equal(out[True], out[False], equal_nan=True)


def test_occlusion_lateral_lets_a_hidden_hands_sideways_jump_coast_too(cam):
    """With `occlusion_lateral` a large depth scale damps a sideways jump of the measurement
    as well (the visible wrist of a hand behind the bottle is off across the ray), while at
    depth scale 1 the filter is unchanged, bit for bit. Fresh random point and jump each
    run; negative powers are refused."""
    rng = np.random.default_rng()
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.9, 1.2)])
    side = np.cross(p / np.linalg.norm(p), [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    q = (p + side * rng.uniform(0.01, 0.02))[None]
    C = np.diag([0.001, 0.001, 0.003]) ** 2
    moved = {}
    for lateral in (0.0, 0.5):
        for scale in (1.0, 400.0):
            moved[lateral, scale] = _moved_by_jump(cam, p, q[0], C, scale,
                                                   occlusion_lateral=lateral)
    assert np.array_equal(moved[0.0, 1.0][1], moved[0.5, 1.0][1])
    assert moved[0.5, 400.0][0] < 0.7 * moved[0.0, 400.0][0], moved
    with pytest.raises(ValueError, match="occlusion_lateral"):
        ParticleFilter3D(cam, occlusion_lateral=-1.0)
    with pytest.raises(ValueError, match="n_particles"):
        ParticleFilter3D(cam, n_particles=0)


# --------------------------------------------------------------------------- segment hand point
@pytest.fixture(scope="module")
def ball_scene():
    """A shaded skin-coloured ball on a grey background, ~1 m from a virtual stereo pair (the
    scene of test_stereo_tracker), with a started stereo tracker on one random frame."""
    import cv2

    from test_stereo_tracker import ball_path, render_ball
    from demograsp.tracking.procedural import grey_background
    from demograsp.tracking.stereo import StereoHandTracker

    size = (320, 240)
    cam = StereoCamera.ideal(size, 60.0, 0.10)
    rng = np.random.default_rng()
    bg = grey_background(size[1], size[0], rng)
    path = ball_path(40)
    k = int(rng.integers(5, len(path)))
    frames = [(render_ball(cam, p, "left", bg, rng), render_ball(cam, p, "right", bg, rng))
              for p in path[k - 4:k + 1]]
    tr = StereoHandTracker(cam, filter=False)
    st = tr.start(*frames[0])
    for left, right in frames[1:]:
        st = tr.update(left, right)
    gray = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames[-1]]
    return cam, path[k], frames[-1], gray, tr, st


def _shifted(state, shift):
    """The tracker's state moved by `shift` px, with uniform weights over its new region (a
    tracker whose ellipse sits on one side of the hand)."""
    from demograsp.tracking.emshift import TrackState, ellipse_box

    c = np.asarray(state.center, float) + shift
    box = ellipse_box(c, state.cov, 2.5, (240, 320))
    w = np.ones((box[3] - box[1], box[2] - box[0]), np.float32)
    return TrackState(center=c, cov=state.cov, weights=w, region=box,
                      iterations=state.iterations, score=state.score, lost=False)


def test_segment_point_does_not_follow_the_ellipse(ball_scene):
    """The visible-hand centre of the tracker's 2.5-sigma region moves with the ellipse when it
    sits on one side of the hand; the whole segment's centre (hand posterior over a 4-sigma
    window) stays at the visible cap's centre, on the ray through the ball's centre."""
    from demograsp.tracking.stereo import dense_hand_points, hand_centroid_3d, \
        segment_hand_point
    from test_stereo_tracker import RADIUS

    cam, p_true, (left, _right), gray, tr, st = ball_scene
    guess = float(st.left.center[0] - st.right.center[0])
    sd = float(np.sqrt(np.linalg.eigvalsh(st.left.cov).max()))
    ang = np.random.default_rng().uniform(0, 2 * np.pi)
    shift = 1.2 * sd * np.array([np.cos(ang), np.sin(ang)])
    seg, vis = [], []
    for s in (np.zeros(2), shift):
        state = _shifted(st.left, s)
        _pts, p, _cov, _pv = segment_hand_point(gray[0], gray[1], left, state, tr.left_tracker,
                                                cam, guess, return_cov=True)
        X, w = dense_hand_points(gray[0], gray[1], state, cam, guess)
        seg.append(p)
        vis.append(hand_centroid_3d(X, w))
    moved_vis = np.linalg.norm(vis[1] - vis[0])
    moved_seg = np.linalg.norm(seg[1] - seg[0])
    assert moved_vis > 0.006, moved_vis
    assert moved_seg < 0.4 * moved_vis and moved_seg < 0.004, (moved_seg, moved_vis)
    ray = p_true / np.linalg.norm(p_true)
    d = seg[0] - p_true
    assert -RADIUS < d @ ray < -0.2 * RADIUS
    assert np.linalg.norm(d - (d @ ray) * ray) < 0.005


def test_segment_point_drops_points_near_the_table(ball_scene):
    """`floor`: points less than `above` over a support plane do not count (skin-hued wood
    passes the hand posterior): a plane through the ball's lower part lifts the centre."""
    from demograsp.tracking.stereo import segment_hand_point

    cam, p_true, (left, _right), gray, tr, st = ball_scene
    guess = float(st.left.center[0] - st.right.center[0])
    up = np.array([0.0, -1.0, 0.0])                    # left camera: y points down
    cut = float(np.random.default_rng().uniform(-0.01, 0.01))
    floor = (up, -(p_true @ up) - cut)                 # height 0 at the ball's centre + cut
    base = segment_hand_point(gray[0], gray[1], left, st.left, tr.left_tracker, cam, guess)
    pts, p, _cov, _pv = segment_hand_point(gray[0], gray[1], left, st.left, tr.left_tracker,
                                           cam, guess, floor=floor, above=0.0,
                                           return_cov=True)
    assert len(pts) > 50
    assert np.all(pts @ up + floor[1] >= 0.0)
    assert (p - base) @ up > 0.01


def test_hand_point_option_is_checked():
    from demograsp.tracking.stereo import StereoHandTracker

    cam = StereoCamera.ideal((320, 240), 60.0, 0.10)
    with pytest.raises(ValueError, match="hand_point"):
        StereoHandTracker(cam, hand_point="palm")


def test_principal_frame_recovers_a_hand_clouds_axes():
    """A flat elongated cloud (fingers x longest, palm normal z thinnest) in a random
    orientation: the frame's axes are the cloud's, x signed against the viewing direction
    and z along it, right-handed."""
    from scipy.spatial.transform import Rotation

    from demograsp.tracking.stereo import principal_frame

    rng = np.random.default_rng()
    R = Rotation.random(random_state=rng).as_matrix()
    pts = rng.normal(0, 1, (4000, 3)) * np.array([0.05, 0.025, 0.008])
    X = pts @ R.T
    view = rng.normal(0, 1, 3)
    view /= np.linalg.norm(view)
    F = principal_frame(np.cov(X.T), view)
    assert np.allclose(F.T @ F, np.eye(3), atol=1e-9) and np.linalg.det(F) > 0
    for j in (0, 2):
        assert abs(F[:, j] @ R[:, j]) > 0.99
    assert F[:, 0] @ view <= 0 and F[:, 2] @ view >= 0
    assert np.isnan(principal_frame(np.full((3, 3), np.nan), view)).all()


def test_segment_offset_turns_with_the_cloud(ball_scene):
    """`offset_frame`: the offset is added in the segment's principal frame (for a ball the
    axes are arbitrary but orthonormal: the point moves by exactly the offset's length)."""
    from demograsp.tracking.stereo import segment_hand_point

    cam, _p, (left, _right), gray, tr, st = ball_scene
    guess = float(st.left.center[0] - st.right.center[0])
    off = np.random.default_rng().uniform(-0.03, 0.03, 3)
    base = segment_hand_point(gray[0], gray[1], left, st.left, tr.left_tracker, cam, guess)
    moved = segment_hand_point(gray[0], gray[1], left, st.left, tr.left_tracker, cam, guess,
                               offset_frame=off)
    assert np.isclose(np.linalg.norm(moved - base), np.linalg.norm(off), atol=1e-9)


def test_studio_hints_reach_the_tracker():
    """The studio's recording.json hints parse and become tracker keywords (offline and live
    read them alike); a bad hand point or offset names the field."""
    from demograsp.errors import RecordingError
    from demograsp.synth.studio import studio_tracking_hints
    from demograsp.tracking.stereo import (StereoHandTracker, hint_tracker_kwargs,
                                           tracking_hints)

    h = tracking_hints({"tracking": studio_tracking_hints()})
    kw = hint_tracker_kwargs(h)
    assert kw["hand_point"] == "segment" and kw["correspondence"] == "dense"
    tr = StereoHandTracker(StereoCamera.ideal((320, 240), 60.0, 0.10), **kw)
    assert tr.hand_point == "segment" and tr.table_z == 0.0
    assert np.allclose(tr.hand_offset, h["palm_offset_hand"])
    assert np.allclose(tr.hand_offset_ref, h["palm_offset_hand_ref_left"])
    assert tr.palm_fitter is None                    # no size given: no hand-model fit
    with pytest.raises(RecordingError, match="hand_point"):
        tracking_hints({"tracking": {"hand_point": "palm"}})
    with pytest.raises(RecordingError, match="palm_offset_hand"):
        tracking_hints({"tracking": {"palm_offset_hand": [0.0, 1.0]}})


def test_studio_hints_ask_for_the_hand_model_fit_only_at_640():
    """A studio recording at least 480 px wide carries the hand-model fit's hints (weight 0.5,
    every 3rd frame), and they reach the tracker; a 320x240 one carries none."""
    from demograsp.synth.studio import (PALM_FIT_HINTS, PALM_FIT_MIN_WIDTH,
                                        studio_tracking_hints)
    from demograsp.tracking.stereo import (StereoHandTracker, hint_tracker_kwargs,
                                           tracking_hints)

    small = studio_tracking_hints((320, 240))
    assert "palm_fit_weight" not in small and "palm_fit_every" not in small
    for size in ((640, 480), (PALM_FIT_MIN_WIDTH, 360)):
        h = tracking_hints({"tracking": studio_tracking_hints(size)})
        assert {k: h[k] for k in PALM_FIT_HINTS} == PALM_FIT_HINTS
        tr = StereoHandTracker(StereoCamera.ideal(size, 60.0, 0.10), **hint_tracker_kwargs(h))
        assert tr.palm_fitter is not None and tr.palm_fit == 0.5 and tr.palm_fit_every == 3
    # the rest is the same at both sizes
    big = studio_tracking_hints((640, 480))
    assert {k: v for k, v in big.items() if k not in PALM_FIT_HINTS} == small


def test_carry_pair_offset_feeds_the_pairs_point_to_a_lone_view():
    """Where one view tracks alone its input is its centre plus the last both-view (measured -
    centre) difference; both-view frames, lost frames and centroid pairing are unchanged."""
    from demograsp.tracking.stereo import carry_pair_offset

    rng = np.random.default_rng()
    n = 60
    c = rng.uniform(50, 250, (n, 2))
    d = rng.normal(0, 5, (n, 2))
    m = c + d
    lost_this = np.zeros(n, bool)
    lost_other = np.zeros(n, bool)
    a = int(rng.integers(5, 40))
    lost_other[a:a + 4] = True                        # this view alone for 4 frames
    lost_this[a + 10:a + 12] = True                   # this view lost: untouched
    m_alone = m.copy()
    m_alone[a:a + 4] = c[a:a + 4]                     # what track_recording had fed
    out = carry_pair_offset(c, m_alone, lost_this, lost_other)
    assert np.allclose(out[a:a + 4], c[a:a + 4] + d[a - 1])
    keep = np.ones(n, bool)
    keep[a:a + 4] = False
    assert np.array_equal(out[keep], m_alone[keep])
    assert np.array_equal(carry_pair_offset(c, c, lost_this, lost_other), c)
    assert np.array_equal(carry_pair_offset(c, m_alone, lost_this, lost_other, max_gap=0),
                          m_alone)
