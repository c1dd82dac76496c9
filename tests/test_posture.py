"""Eigen-hands posture classification and the grasp-type -> Barrett mapping."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from demograsp import scene
from demograsp.errors import ConfigError
from demograsp.posture import EigenHands, barrett_for, load_barrett_map, normalize_hand
from demograsp.posture.eigenhands import ellipse_affine, weight_moments

DIGITS = Path(__file__).parent / "data" / "sign_language_digits"


def _ellipse_image(rng, shape=(120, 160)):
    """A filled ellipse at a random place/size/angle; returns image, centre, cov, (a, b, ang)."""
    h, w = shape
    a, b = rng.uniform(14, 24), rng.uniform(6, 11)
    ang = rng.uniform(0, np.pi)
    c = np.array([rng.uniform(50, w - 50), rng.uniform(40, h - 40)])
    img = np.zeros(shape, np.float32)
    cv2.ellipse(img, (int(round(c[0] * 16)), int(round(c[1] * 16))),
                (int(a * 16), int(b * 16)), np.degrees(ang), 0, 360, 1.0, -1, cv2.LINE_AA, 4)
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    cov = R @ np.diag([a * a / 4, b * b / 4]) @ R.T     # uniform ellipse: var = axis^2 / 4
    return img, c, cov, (a, b, ang)


def test_normalisation_is_canonical():
    """Whatever the ellipse's place, size and angle, its patch is centred, upright and of
    one size."""
    rng = np.random.default_rng()
    size, scale = (32, 32), 2.0
    for _ in range(20):
        img, c, cov, (a, b, _) = _ellipse_image(rng)
        p = normalize_hand(img, c, cov, size, scale)
        pc, pcov = weight_moments(p)
        assert np.allclose(pc, [15.5, 15.5], atol=0.6)
        evals, evecs = np.linalg.eigh(pcov)
        assert abs(evecs[1, 1]) > 0.99                  # major axis vertical
        # `scale` major-axis sigmas fill half the patch height
        assert np.sqrt(evals[1]) == pytest.approx(16 / scale, rel=0.08)
        assert np.sqrt(evals[0] / evals[1]) == pytest.approx(b / a, rel=0.12)


def test_region_offset_equals_full_frame():
    rng = np.random.default_rng()
    img, c, cov, _ = _ellipse_image(rng)
    x0, y0 = 20, 10
    full = normalize_hand(img, c, cov)
    crop = normalize_hand(img[y0:, x0:], c, cov, offset=(x0, y0))
    assert np.abs(full - crop).max() < 1e-4
    M = ellipse_affine(c, cov)
    assert np.allclose(M[:, :2] @ c + M[:, 2], [15.5, 15.5])


def _shape_patch(kind, rng, model):
    """A hand-like blob: palm + 1, 2 or 5 fingers, at a random place, size and angle."""
    img = np.zeros((160, 160), np.float32)
    s = rng.uniform(0.8, 1.2)
    cv2.circle(img, (80, 90), int(22 * s), 1.0, -1)
    n = {"one": 1, "two": 2, "five": 5}[kind]
    for k in range(n):
        ang = np.radians(-90 + (k - (n - 1) / 2) * 22)
        tip = (int(80 + 55 * s * np.cos(ang)), int(90 + 55 * s * np.sin(ang)))
        cv2.line(img, (80, 90), tip, 1.0, int(7 * s))
    M = cv2.getRotationMatrix2D((80, 80), rng.uniform(-25, 25), 1.0)
    M[:, 2] += rng.uniform(-10, 10, 2)
    img = cv2.warpAffine(img, M, (160, 160))
    img = img * rng.uniform(0.5, 2.0) + rng.normal(0, 0.05, img.shape).astype(np.float32)
    c, cov = weight_moments(np.clip(img, 0, None))
    return model.patch(img, c, cov)


@pytest.mark.parametrize("classifier,features", [("knn", "patch"), ("lda", "patch"),
                                                 ("logistic", "patch"), ("knn", "hog"),
                                                 ("logistic", "hog")])
def test_eigenhands_learns_shapes_and_roundtrips(tmp_path, classifier, features):
    rng = np.random.default_rng()
    m = EigenHands(n_components=15, classifier=classifier, features=features)
    kinds = ["one", "two", "five"]
    Xtr = np.array([_shape_patch(k, rng, m) for k in kinds for _ in range(40)])
    ytr = np.repeat(kinds, 40)
    Xte = np.array([_shape_patch(k, rng, m) for k in kinds for _ in range(15)])
    yte = np.repeat(kinds, 15)
    m.fit(Xtr, ytr)
    assert np.mean(m.predict(Xte) == yte) >= 0.85
    P = m.predict_proba(Xte)
    assert P.shape == (45, 3) and np.allclose(P.sum(1), 1)
    label, conf = m.decide(Xte[:15])
    assert label == "one" and 1 / 3 < conf <= 1
    m.save(tmp_path / "m.npz", trained_on="shapes")
    m2 = EigenHands.load(tmp_path / "m.npz")
    assert np.allclose(m2.predict_proba(Xte), P)
    assert list(m2.classes_) == sorted(kinds) and str(m2.meta_["trained_on"]) == "shapes"


def test_load_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        EigenHands.load(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(ConfigError, match="bad.npz"):
        EigenHands.load(bad)
    with pytest.raises(ValueError):
        EigenHands(input="depth")


def _digit_samples():
    """Real hand photos -> tracker weight images + ellipses (the tracker started on the skin
    pixels, one EM update), and the same ellipses for raw pixels."""
    from demograsp.tracking.emshift import EMShiftTracker
    from demograsp.tracking.skin import skin_mask

    imgs, ys, states = [], [], []
    for d in sorted(p for p in DIGITS.iterdir() if p.is_dir()):
        for f in sorted(d.glob("*.JPG")):
            im = cv2.resize(cv2.imread(str(f)), (100, 100), interpolation=cv2.INTER_AREA)
            tr = EMShiftTracker(reacquire=False)
            tr.start(im, mask=skin_mask(im))
            states.append(tr.update(im))
            imgs.append(im)
            ys.append(d.name)
    return imgs, np.array(ys), states


def test_real_hand_shapes_weights_and_pixels():
    from sklearn.model_selection import StratifiedKFold

    imgs, y, states = _digit_samples()
    assert len(set(y)) == 10 and len(y) >= 200
    acc = {}
    for inp in ("weights", "pixels"):
        m0 = EigenHands(input=inp, rotate=False)
        X = np.array([m0.patch(s.weights, s.center, s.cov, s.region[:2]) if inp == "weights"
                      else m0.patch(im, s.center, s.cov) for s, im in zip(states, imgs)])
        scores = []
        for tr, te in StratifiedKFold(5, shuffle=True, random_state=0).split(X, y):
            m = EigenHands(n_components=30, input=inp, rotate=False,
                           classifier="logistic").fit(X[tr], y[tr])
            scores.append(np.mean(m.predict(X[te]) == y[te]))
        acc[inp] = float(np.mean(scores))
    # 10 classes (chance 0.1); 22 photos per class
    assert acc["weights"] >= 0.5 and acc["pixels"] >= 0.35, acc


def test_barrett_default_covers_grasp_types():
    table = load_barrett_map()
    assert set(scene.GRASP_TYPES) <= set(table)
    for g in scene.GRASP_TYPES:
        cfg = barrett_for(g)
        assert 0 <= cfg.spread_rad <= np.pi + 1e-3 and len(cfg.fingers_rad) == 3
        assert all(p <= f for p, f in zip(cfg.preshape_rad, cfg.fingers_rad))
        assert set(cfg.to_json()) >= {"spread_rad", "fingers_rad"}
    assert barrett_for("pinch").spread_rad != barrett_for("cylindrical").spread_rad


def test_barrett_user_file(tmp_path, monkeypatch):
    p = tmp_path / "mine.toml"
    p.write_text("[hook]\nspread_rad = 0.5\nfingers_rad = [2.0, 2.0, 0.1]\n")
    assert barrett_for("hook", p).fingers_rad == (2.0, 2.0, 0.1)
    monkeypatch.setenv("DEMOGRASP_BARRETT", str(p))
    assert list(load_barrett_map()) == ["hook"]
    with pytest.raises(ConfigError, match="mine.toml"):
        barrett_for("pinch")
    p.write_text("[hook]\nspread_rad = 5.0\nfingers_rad = [2.0, 2.0, 0.1]\n")
    with pytest.raises(ConfigError, match="spread_rad"):
        load_barrett_map(p)
    p.write_text("[hook]\nspread_rad = 0.5\nfingers_rad = [2.0, 2.0]\n")
    with pytest.raises(ConfigError, match="fingers_rad"):
        load_barrett_map(p)
    p.write_text("[hook\n")
    with pytest.raises(ConfigError, match="TOML"):
        load_barrett_map(p)


def test_cli_barrett_table(capsys):
    from demograsp.cli import main

    assert main(["posture", "barrett"]) == 0
    out = capsys.readouterr().out
    assert all(g in out for g in scene.GRASP_TYPES)


def test_jitter_track_moves_ellipses_only():
    from demograsp.posture.training import jitter_track
    from demograsp.tracking.emshift import TrackState
    from demograsp.tracking.stereo import HandTrack

    rng = np.random.default_rng()
    n = 6
    states = [TrackState(np.array([50.0, 40.0]) + rng.normal(0, 5, 2),
                         np.diag(rng.uniform(50, 200, 2)), rng.random((20, 30)).astype(np.float32),
                         (0, 0, 30, 20), 3, 0.9, False) for _ in range(n)]
    z = np.zeros((n, 2))
    track = HandTrack(np.arange(n), np.arange(n) / 25.0, np.zeros((n, 3)), np.ones(n),
                      np.zeros(n, bool), np.zeros(n, bool), z, z.copy(),
                      states_left=states, states_right=list(states))
    out = jitter_track(track, [1, 3], rng)
    for f in range(n):
        a, b = track.states_left[f], out.states_left[f]
        assert b.weights is a.weights
        moved = not np.allclose(a.center, b.center)
        assert moved == (f in (1, 3))
    assert track.states_left[1] is states[1]             # the original is untouched


def test_reseed_flag_roundtrip(tmp_path):
    rng = np.random.default_rng()
    X = rng.random((30, 32, 32))
    y = np.repeat(["a", "b", "c"], 10)
    m = EigenHands(n_components=5, reseed=True).fit(X, y)
    m.save(tmp_path / "m.npz")
    assert EigenHands.load(tmp_path / "m.npz").reseed is True


def test_bundled_model_covers_grasp_types():
    from demograsp.posture import load_bundled_model

    m = load_bundled_model()
    assert sorted(m.classes_) == sorted(scene.GRASP_TYPES)
    # the tracker's weight image is (part of) the input; the eigenspace spans its features
    assert m.input in ("weights", "weights+pixels") and m.reseed
    w, h = m.size
    assert m.components_.shape[1] == m._prepare(np.zeros((1, m.channels, h, w))).shape[1]


def test_grow_and_norm_roundtrip_and_checks(tmp_path):
    rng = np.random.default_rng()
    X = rng.random((30, 32, 32))
    y = np.repeat(["a", "b", "c"], 10)
    g = float(rng.uniform(1.1, 2.0))
    m = EigenHands(n_components=5, reseed=True, grow=g, norm="moments", classifier="knn",
                   n_neighbors=7).fit(X, y)
    m.save(tmp_path / "m.npz")
    back = EigenHands.load(tmp_path / "m.npz")
    assert back.grow == pytest.approx(g) and back.norm == "moments" and back.n_neighbors == 7
    assert np.allclose(back.predict_proba(X), m.predict_proba(X))
    with pytest.raises(ValueError):
        EigenHands(norm="box")
    with pytest.raises(ValueError):
        EigenHands(grow=0.0)


def test_track_patches_moments_norm_centres_the_weights():
    """norm="moments": the patch is centred on the weight image's own centroid, wherever the
    tracked ellipse sits on it (the tracker may sit on the fingers)."""
    from types import SimpleNamespace

    from demograsp.demonstrations import track_patches

    rng = np.random.default_rng()
    img, c, cov, _ = _ellipse_image(rng)
    ang = rng.uniform(0, 2 * np.pi)                    # a tracker 3-6 px off the blob's centre
    off = rng.uniform(3, 6) * np.array([np.cos(ang), np.sin(ang)])
    st = SimpleNamespace(center=c + off, cov=cov * 0.6, weights=img, region=(0, 0, 160, 120))
    track = SimpleNamespace(states_left=[st], states_right=[], lost_left=np.zeros(1, bool),
                            lost_right=np.ones(1, bool))
    m = EigenHands(norm="moments", scale=2.5)         # the whole blob inside the patch
    P, where = track_patches(m, track, np.array([0]), ("left",))
    assert list(where) == [0]
    pc, _ = weight_moments(P[0])
    assert np.allclose(pc, [15.5, 15.5], atol=0.7)
    P2, _ = track_patches(EigenHands(norm="ellipse", scale=2.5), track, np.array([0]),
                          ("left",))
    assert np.linalg.norm(weight_moments(P2[0])[0] - 15.5) > 1.5


def test_hog_features_describe_outline_not_grey_level():
    """HOG: the same descriptor for a patch at any contrast / brightness; another for the
    patch turned by 90 degrees; vectorised batch = one at a time."""
    from demograsp.posture.eigenhands import hog_features

    rng = np.random.default_rng()
    img, c, cov, _ = _ellipse_image(rng)
    p = normalize_hand(img, c, cov, (32, 32), 2.0, rotate=False)
    p = p + 0.05 * rng.random(p.shape).astype(np.float32)
    h = hog_features(p)
    assert h.shape == (1, 3 * 3 * 4 * 9) and np.all(h >= 0)
    a, b = rng.uniform(0.5, 3.0), rng.uniform(-1, 1)
    assert np.allclose(hog_features(a * p + b), h, atol=1e-4)
    assert np.abs(hog_features(np.rot90(p).copy()) - h).max() > 0.05
    batch = np.stack([p, p.T, 1 - p])
    one = np.concatenate([hog_features(q) for q in batch])
    assert np.allclose(hog_features(batch), one)
    assert hog_features(np.zeros((2, 32, 32)), cell=4).shape == (2, 7 * 7 * 4 * 9)
    with pytest.raises(ValueError):
        hog_features(np.zeros((8, 8)), cell=8)


def test_weights_plus_pixels_model_and_patches(tmp_path):
    """input="weights+pixels": samples are (2, h, w) (weights, grey); track_patches makes
    them from the tracked state and the frame; the model round-trips with its features."""
    from types import SimpleNamespace

    from demograsp.demonstrations import track_patches

    rng = np.random.default_rng()
    m = EigenHands(n_components=10, input="weights+pixels", features="hog", rotate=False,
                   classifier="knn", n_neighbors=5, hog_cell=4)
    kinds = ["one", "two", "five"]
    Xtr = np.array([[_shape_patch(k, rng, m), _shape_patch(k, rng, m)] for k in kinds
                    for _ in range(30)])
    ytr = np.repeat(kinds, 30)
    m.fit(Xtr, ytr)
    assert np.mean(m.predict(Xtr) == ytr) > 0.9
    with pytest.raises(ValueError, match="weights, pixels"):
        m.predict(Xtr[:, 0])
    m.save(tmp_path / "wp.npz")
    back = EigenHands.load(tmp_path / "wp.npz")
    assert (back.input, back.features, back.hog_cell, back.rotate) == \
        ("weights+pixels", "hog", 4, False)
    assert np.allclose(back.predict_proba(Xtr), m.predict_proba(Xtr))

    img, c, cov, _ = _ellipse_image(rng)
    frame = np.dstack([(img * 200).astype(np.uint8)] * 3)
    st = SimpleNamespace(center=c, cov=cov, weights=img, region=(0, 0, 160, 120))
    track = SimpleNamespace(states_left=[st], states_right=[], lost_left=np.zeros(1, bool),
                            lost_right=np.ones(1, bool))
    P, where = track_patches(m, track, np.array([0]), ("left",), {("left", 0): frame})
    assert P.shape == (1, 2, 32, 32) and list(where) == [0]
    assert np.allclose(P[0, 0], m.patch(img, c, cov))
    assert np.allclose(P[0, 1], m.patch(frame, c, cov))
    P, _ = track_patches(m, track, np.array([0]), ("left",), {})      # no frame: no sample
    assert P.shape == (0, 2, 32, 32)


def test_knn_probabilities_match_brute_force():
    """The knn posterior (distance-weighted votes of the k nearest training points in the
    eigenspace) equals a direct computation."""
    rng = np.random.default_rng()
    X = rng.random((60, 32, 32))
    y = rng.choice(["a", "b", "c"], 60)
    m = EigenHands(n_components=8, classifier="knn", n_neighbors=7).fit(X, y)
    Xt = rng.random((9, 32, 32))
    Z = m.transform(Xt)
    P = m.predict_proba(Xt)
    for z, p in zip(Z, P):
        d = np.sqrt(((m.train_z_ - z) ** 2).sum(1))
        nn = np.argsort(d)[:7]
        want = np.zeros(len(m.classes_))
        np.add.at(want, m.train_y_[nn], 1.0 / (d[nn] + 1e-6))
        assert np.allclose(p, want / want.sum(), atol=1e-6)
