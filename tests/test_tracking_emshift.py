"""The EM-like tracker: fixed-point beta, convergence from an offset start, loss/re-acquisition."""

import cv2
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


def _hand_with_thumb(rng, H=240, W=320, background=None):
    """A shaded ellipse plus a thin 'thumb' bar sticking out of it: the centroid of the whole
    shape lies off the palm, where a kernel-bounded estimate is pulled back toward it."""
    axes = (rng.uniform(16, 24), rng.uniform(20, 28))
    c = np.array([rng.uniform(110, W - 110), rng.uniform(90, H - 90)])
    bg = grey_background(H, W, rng) if background is None else background
    frame, mask = render_hand(bg, tuple(c), axes, rng.uniform(0, 180))
    ang = rng.uniform(0, 2 * np.pi)
    u = np.array([np.cos(ang), np.sin(ang)])
    p0 = c + u * 0.6 * min(axes)
    p1 = c + u * (max(axes) + rng.uniform(10, 16))
    bar = np.zeros((H, W), np.uint8)
    cv2.line(bar, tuple(int(v) for v in p0), tuple(int(v) for v in p1), 1, 6)
    skin = frame[mask].reshape(-1, 3).mean(0)
    frame[bar > 0] = skin.astype(np.uint8)
    mask = mask | (bar > 0)
    frame = np.clip(frame + rng.normal(0, 1.5, frame.shape), 0, 255).astype(np.uint8)
    return frame, mask


def test_segment_centre_takes_in_the_thumb():
    seed = int(np.random.SeedSequence().entropy % 2**32)
    rng = np.random.default_rng(seed)
    err = {"segment": [], "weights": []}
    for _ in range(5):
        frame, mask = _hand_with_thumb(rng)
        tc, _ = mask_moments(mask)
        for how in err:
            tr = EMShiftTracker(center_estimate=how, motion_prediction=False)
            tr.start(frame, mask=mask)
            for _ in range(3):
                st = tr.update(frame)
            err[how].append(float(np.linalg.norm(st.center - tc)))
            if how == "segment":
                assert tr.segment_fpr_ < 0.03, seed    # a plain wall: the wide segment is trusted
    seg, ker = np.array(err["segment"]), np.array(err["weights"])
    assert np.median(seg) < 1.0 and seg.max() < 2.5, (seed, err)
    assert seg.mean() < ker.mean(), (seed, err)   # the kernel-bounded segment misses the thumb


def test_segment_not_trusted_over_skin_hued_wood():
    rng = np.random.default_rng(4)
    from demograsp.tracking.procedural import wood_texture
    frame, mask = render_hand(wood_texture(240, 320, rng), (160, 120), (22, 28), 20,
                              skin_bgr=TAN_SKIN_BGR)
    a = EMShiftTracker()
    a.start(frame, mask=mask)
    b = EMShiftTracker(center_estimate="weights")
    b.start(frame, mask=mask)
    assert a.segment_fpr_ > 0.03                    # the wood passes for hand: kernel-bounded
    assert a.ring_skin_ > 0.2                       # skin-hued surroundings: no palm refine
    sa, sb = a.update(frame), b.update(frame)
    assert np.allclose(sa.center, sb.center)


def test_large_target_sampled_on_a_grid():
    # a near, large hand is sampled every step-th pixel; the result matches every pixel's
    seed = int(np.random.SeedSequence().entropy % 2**32)
    rng = np.random.default_rng(seed)
    H, W = 480, 640
    c = (rng.uniform(250, 390), rng.uniform(200, 280))
    frame, mask = render_hand(grey_background(H, W, rng), c, (rng.uniform(45, 60),
                              rng.uniform(55, 70)), rng.uniform(0, 180))
    frame = np.clip(frame + rng.normal(0, 1.5, frame.shape), 0, 255).astype(np.uint8)
    tc, _ = mask_moments(mask)
    out = {}
    for budget in (None, 10000):
        tr = EMShiftTracker(pixel_budget=budget, motion_prediction=False)
        tr.start(frame, center=tc + 6.0, cov=mask_moments(mask)[1])
        st = tr.update(frame)
        st = tr.update(frame)
        out[budget] = st
        x0, y0, x1, y1 = st.region
        assert st.weights.shape == (y1 - y0, x1 - x0)
    assert tr._step(out[10000].cov) >= 2, seed
    assert np.linalg.norm(out[10000].center - tc) < 1.5, seed
    assert np.linalg.norm(out[10000].center - out[None].center) < 1.5, seed


def test_palm_refine_keeps_the_real_hand():
    # the shipped `demograsp track VIDEO` path (skin initialisation, palm refinement, at most
    # refine_max_iter EM iterations) on the real video's first 150 frames: the centre stays in
    # the MediaPipe-labelled box and the 2-sigma box is the hand's, not the forearm's
    import json
    from pathlib import Path

    from demograsp.tracking import find_hand
    from demograsp.tracking.emshift import track_sequence
    data = Path(__file__).parent / "data" / "real_hand_video"
    labels = json.loads((data / "labels.json").read_text())["frames"]
    cap = cv2.VideoCapture(str(data / "video.mp4"))
    frames = []
    while len(frames) < 150:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    assert find_hand(frames[:5][::-1]) is not None
    states = list(track_sequence(frames, refine="palm"))
    inside, iou_ok, iters = [], [], []
    for i, st in enumerate(states):
        hands = labels[i]["hands"]
        if st is None or not hands:
            continue
        x0, y0, x1, y1 = hands[0]["bbox"]
        cx, cy = st.center
        inside.append(not st.lost and x0 <= cx <= x1 and y0 <= cy <= y1)
        bx0, by0, bx1, by1 = st.bbox(2.0)
        ix = max(0.0, min(x1, bx1) - max(x0, bx0))
        iy = max(0.0, min(y1, by1) - max(y0, by0))
        inter = ix * iy
        iou_ok.append(inter / ((x1 - x0) * (y1 - y0) + (bx1 - bx0) * (by1 - by0) - inter) >= 0.3)
        iters.append(st.iterations)
    assert len(inside) > 100
    assert np.mean(inside) >= 0.9 and np.mean(iou_ok) >= 0.85
    assert max(iters[1:]) <= EMShiftTracker().refine_max_iter


def test_fast_moments_and_grid_weights_match_the_plain_forms():
    from demograsp.tracking.emshift import _fast_moments, _Region
    from demograsp.tracking.features import FeatureExtractor
    seed = int(np.random.SeedSequence().entropy % 2**32)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        m = rng.random((int(rng.integers(5, 60)), int(rng.integers(5, 60)))) < 0.3
        if m.sum() < 3:
            continue
        ys, xs = np.nonzero(m)
        c, v = _fast_moments(xs, ys)
        c0, v0 = mask_moments(m)
        assert np.allclose(c, c0, atol=1e-9) and np.allclose(v, v0, atol=1e-9), seed
    frame = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    fx = FeatureExtractor("color+texture")
    values = rng.random(fx.n_bins).astype(np.float32)
    for st in (2, 3, 4):
        reg = _Region(fx, frame, (10, 7, 150, 111), st)
        x0, y0 = int(rng.integers(10, 40)), int(rng.integers(7, 40))
        box = (x0, y0, x0 + int(rng.integers(5, 100)), y0 + int(rng.integers(5, 60)))
        ky = np.minimum((np.arange(box[1], box[3]) - 7 + st // 2) // st, len(reg.gy) - 1)
        kx = np.minimum((np.arange(box[0], box[2]) - 10 + st // 2) // st, len(reg.gx) - 1)
        assert np.array_equal(reg.full_res(values, box), values[reg.bins2d[ky][:, kx]]), seed
