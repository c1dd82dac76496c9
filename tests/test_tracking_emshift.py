"""The EM-like tracker: fixed-point beta, convergence from an offset start, loss/re-acquisition."""

import numpy as np
import pytest

from demograsp.errors import ConfigError
from demograsp.tracking import EMShiftTracker, TrackState
from demograsp.tracking.emshift import (box_to_ellipse, collapse_beta, fixed_point_beta,
                                        kernel_second_moment, mask_moments)
from demograsp.tracking.procedural import (TAN_SKIN_BGR, grey_background, make_sequence,
                                           render_hand)


def test_beta_derivation():
    assert fixed_point_beta(2.5) == pytest.approx(1.456, abs=2e-3)
    assert collapse_beta(2.5) == pytest.approx(1.167, abs=2e-3)
    # Monte Carlo check of the truncated second moment
    rng = np.random.default_rng(0)
    p = rng.standard_normal((400_000, 2))
    r = np.hypot(*p.T)
    assert kernel_second_moment(2.0) == pytest.approx(np.mean(p[r < 2, 0] ** 2), rel=0.01)
    with pytest.raises(ConfigError):
        EMShiftTracker(beta=1.1)
    with pytest.raises(ConfigError):
        fixed_point_beta(1.5)


@pytest.mark.parametrize("features", ["color", "color+texture"])
def test_converges_on_rendered_ellipse_from_offset(features):
    seed = int(np.random.SeedSequence().entropy % 2**32)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        H, W = 240, 320
        axes = (rng.uniform(12, 30), rng.uniform(12, 30))
        c = np.array([rng.uniform(70, W - 70), rng.uniform(70, H - 70)])
        frame, mask = render_hand(grey_background(H, W, rng), tuple(c), axes, rng.uniform(0, 180))
        frame = np.clip(frame + rng.normal(0, 1.5, frame.shape), 0, 255).astype(np.uint8)
        tc, tcov = mask_moments(mask)
        offset = rng.normal(0, 1, 2)
        offset *= 0.5 * min(axes) / np.linalg.norm(offset)
        tr = EMShiftTracker(features=features, motion_prediction=False)
        tr.start(frame, center=tc + offset, cov=tcov * rng.uniform(0.7, 1.3), mask=mask)
        for _ in range(4):
            st = tr.update(frame)
        msg = f"seed={seed} axes={axes} c={c}"
        assert not st.lost, msg
        assert np.linalg.norm(st.center - tc) < 1.5, msg
        ratio = np.sqrt(np.linalg.det(st.cov) / np.linalg.det(tcov))
        assert 0.85 < ratio < 1.15, msg
        assert st.score > 0.8, msg


def test_state_fields():
    seq = make_sequence(3, size=(320, 240), seed=3, background="grey")
    tr = EMShiftTracker()
    st = tr.start(seq.frames[0], mask=seq.masks[0])
    st = tr.update(seq.frames[1])
    assert isinstance(st, TrackState)
    x0, y0, x1, y1 = st.region
    assert st.weights.dtype == np.float32 and st.weights.shape == (y1 - y0, x1 - x0)
    assert 0.0 <= st.score <= 1.0 + 1e-9
    assert tr.model_.shape == (512,) and tr.model_.sum() == pytest.approx(1.0)
    # weights are high on the hand and ~0 on the grey background
    m = seq.masks[1][y0:y1, x0:x1]
    assert st.weights[m].mean() > 5 * st.weights[~m].mean()


def test_lost_when_hand_leaves_and_reacquired():
    seq = make_sequence(45, size=(320, 240), seed=5, background="grey", absent=(15, 25),
                        speed=2.0)
    tr = EMShiftTracker()
    tr.start(seq.frames[0], mask=seq.masks[0])
    lost = [tr.update(f).lost for f in seq.frames[1:]]
    lost = np.array([False] + lost)
    assert not lost[:15].any()
    assert lost[16:25].all()          # raised within a frame of leaving
    assert not lost[28:].any()        # cleared within 3 frames of coming back
    st = tr.state_
    assert np.linalg.norm(st.center - seq.center[-1]) < 3.0


def test_wood_colour_texture_keeps_the_hand():
    seq = make_sequence(40, size=(640, 480), seed=1, background="wood", skin_bgr=TAN_SKIN_BGR)
    tr = EMShiftTracker("color+texture")
    tr.start(seq.frames[0], mask=seq.masks[0])
    err, lost = [], []
    for i in range(1, len(seq.frames)):
        st = tr.update(seq.frames[i])
        err.append(np.linalg.norm(st.center - seq.center[i]))
        lost.append(st.lost)
    assert not any(lost)
    assert np.median(err) < 4.0


def test_box_init_uses_skin_pixels():
    seq = make_sequence(2, size=(320, 240), seed=7, background="grey")
    ys, xs = np.nonzero(seq.masks[0])
    box = (xs.min() - 8, ys.min() - 8, xs.max() - xs.min() + 16, ys.max() - ys.min() + 16)
    c, v = box_to_ellipse(box)
    tr = EMShiftTracker()
    tr.start(seq.frames[0], center=c, cov=v)
    st = tr.update(seq.frames[1])
    assert np.linalg.norm(st.center - seq.center[1]) < 2.0
    with pytest.raises(ConfigError):
        box_to_ellipse((0, 0, -1, 5))
