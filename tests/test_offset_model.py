"""The learned palm-offset correction (tracking.offset_model): fresh random data each run."""

import numpy as np
import pytest

from demograsp.tracking.offset_model import fit_linear_offset
from demograsp.tracking.stereo import CLOUD_DESCRIPTORS, linear_offset_model

FEATURES = ["axes", "sigmas", "height_quantiles", "median"]


def _descriptors(rng, k):
    """One random descriptor distribution: each column's spread and centre."""
    return rng.uniform(0.005, 0.05, k), rng.normal(0, 0.05, k)


def _data(rng, n, W, b, noise=0.002, dist=None):
    """n frames from `dist` (a fresh one when None): descriptors X, offsets X W + b + noise."""
    k = W.shape[0]
    scale, centre = _descriptors(rng, k) if dist is None else dist
    X = rng.normal(0, 1, (n, k)) * scale + centre
    return X, X @ W + b + rng.normal(0, noise, (n, 3))


def test_fit_recovers_a_linear_offset_despite_frames_tracked_on_the_wrong_thing():
    """Y = X W + b + mm noise, with 10 % of the frames off by 5-15 cm (a track on the table):
    the fitted model predicts fresh clean frames of the same descriptor distribution to within
    2 mm, much closer than plain least squares over the same frames, and the bad frames are the
    ones downweighted. (Test frames from a fresh distribution made it an extrapolation test
    that failed 3 % of runs; over 3000 seeds the RMS is now at most 0.64 mm, the ratio 0.21.)"""
    rng = np.random.default_rng()
    k = sum(CLOUD_DESCRIPTORS[f] for f in FEATURES)
    W = rng.normal(0, 0.3, (k, 3))
    b = rng.normal(0, 0.01, 3)
    dist = _descriptors(rng, k)
    X, Y = _data(rng, 1500, W, b, dist=dist)
    bad = rng.random(len(X)) < 0.1
    d = rng.normal(0, 1, (bad.sum(), 3))
    Y[bad] += d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.05, 0.15, (bad.sum(), 1))
    model, stats = fit_linear_offset(X, Y, FEATURES, alpha=1.0)
    assert model["features"] == FEATURES and np.shape(model["weights"]) == (k, 3)
    Xt, Yt = _data(rng, 500, W, b, noise=0.0, dist=dist)
    err = np.linalg.norm(Xt @ np.asarray(model["weights"]) + model["bias"] - Yt, axis=1)
    A = np.c_[X, np.ones(len(X))]
    coef = np.linalg.lstsq(A, Y, rcond=None)[0]
    err_ls = np.linalg.norm(np.c_[Xt, np.ones(len(Xt))] @ coef - Yt, axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.002
    assert np.sqrt(np.mean(err ** 2)) < 0.5 * np.sqrt(np.mean(err_ls ** 2))
    assert stats["frames"] == len(X) and stats["downweighted"] >= 0.09
    assert stats["rms_after_cm"] < stats["rms_before_cm"]
    # the tracker takes the model as it comes back (the hints' format)
    feats, Wt, bt = linear_offset_model(model)
    assert feats == FEATURES
    np.testing.assert_allclose(Wt, model["weights"])
    np.testing.assert_allclose(bt, model["bias"])


def test_fit_leaves_out_non_finite_frames_and_refuses_bad_input():
    rng = np.random.default_rng()
    k = CLOUD_DESCRIPTORS["sigmas"]
    W = rng.normal(0, 0.3, (k, 3))
    X, Y = _data(rng, 200, W, np.zeros(3))
    X[:20, 1] = np.nan
    _model, stats = fit_linear_offset(X, Y, ["sigmas"])
    assert stats["frames"] == 180
    clipped, _ = fit_linear_offset(X, Y, ["sigmas"], clip=0.05)
    C = np.asarray(clipped["clip"])
    inside = np.all((X[20:] >= C[:, 0]) & (X[20:] <= C[:, 1]), axis=1)
    assert C.shape == (k, 2) and np.all(C[:, 0] < C[:, 1])
    assert 0.6 < inside.mean() < 0.95                  # 5 % tails cut in each of 3 columns
    with pytest.raises(ValueError, match="tail fraction"):
        fit_linear_offset(X, Y, ["sigmas"], clip=0.5)
    with pytest.raises(ValueError, match="columns"):
        fit_linear_offset(X, Y, ["axes"])
    with pytest.raises(ValueError, match="unknown descriptor"):
        fit_linear_offset(X, Y, ["colour"])
    with pytest.raises(ValueError, match="alpha"):
        fit_linear_offset(X, Y, ["sigmas"], alpha=0.0)
    with pytest.raises(ValueError, match="usable frames"):
        fit_linear_offset(X[:4], Y[:4], ["sigmas"])
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        fit_linear_offset(X, Y[:, :2], ["sigmas"])


def _curved(rng, n, dist):
    """Descriptors of the "sigmas" and "curl" groups (4 columns) from `dist`, and an offset
    that is not linear in them (a bend and a product, cm-sized) plus mm noise."""
    scale, centre = dist
    X = rng.normal(0, 1, (n, 4)) * scale + centre
    Z = (X - centre) / scale
    Y = 0.02 * np.c_[np.abs(Z[:, 0]), np.tanh(2 * Z[:, 1]) * Z[:, 2], Z[:, 3] ** 2 - 1]
    return X, Y + rng.normal(0, 0.001, (n, 3))


def test_knn_offset_follows_an_offset_the_linear_fit_cannot():
    """Fresh random data whose offset bends with the cloud's shape: the kNN correction predicts
    fresh frames of the same distribution at most half as far off as the linear fit, leaves
    out non-finite frames, answers NaN where a descriptor is not finite or the cloud is far
    from every calibration frame, and its gate holds about `gate` of the calibration frames."""
    from demograsp.tracking.offset_model import KnnOffset
    rng = np.random.default_rng()
    dist = _descriptors(rng, 4)
    X, Y = _curved(rng, 3000, dist)
    X[:30, 2] = np.nan
    feats = ["sigmas", "curl"]
    knn = KnnOffset(k=10, gate=0.95).fit(X, Y, feats)
    assert len(knn.Y_) == 2970 and knn.features_ == feats
    lin, _ = fit_linear_offset(X, Y, feats, alpha=1.0)
    Xt, Yt = _curved(rng, 500, dist)
    P = knn.predict(Xt)
    inside = np.all(np.isfinite(P), axis=1)
    assert 0.85 < inside.mean() <= 1.0                # fresh frames mostly within the gate
    err = np.linalg.norm(P[inside] - Yt[inside], axis=1)
    err_lin = np.linalg.norm(Xt[inside] @ np.asarray(lin["weights"]) + lin["bias"]
                             - Yt[inside], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.5 * np.sqrt(np.mean(err_lin ** 2))
    far = dist[1] + 12 * dist[0]                       # 12 sigmas out in every column
    assert np.all(np.isnan(knn.predict(far)))
    one = Xt[0].copy()
    one[1] = np.inf
    assert knn.predict(one).shape == (3,) and np.all(np.isnan(knn.predict(one)))
    d, _ = knn._tree.query(knn.X_, knn.k + 1)
    assert abs(np.mean(d[:, -1] <= knn.max_distance_) - 0.95) < 0.01


def test_knn_offset_round_trips_through_its_file_and_refuses_bad_input(tmp_path):
    from demograsp.tracking.offset_model import KnnOffset
    rng = np.random.default_rng()
    dist = _descriptors(rng, 4)
    X, Y = _curved(rng, 400, dist)
    knn = KnnOffset(k=5).fit(X, Y, ["sigmas", "curl"])
    knn.save(tmp_path / "m.npz")
    back = KnnOffset.load(tmp_path / "m.npz")
    Xt, _ = _curved(rng, 200, dist)
    np.testing.assert_allclose(back.predict(Xt), knn.predict(Xt), atol=1e-5)
    assert back.k == 5 and back.max_distance_ == knn.max_distance_
    assert not (tmp_path / "m.npz.tmp").exists()
    (tmp_path / "junk.npz").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="junk.npz"):
        KnnOffset.load(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="no such"):
        KnnOffset.load(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="not fitted"):
        KnnOffset().predict(Xt)
    with pytest.raises(ValueError, match="k must be"):
        KnnOffset(k=0).fit(X, Y, ["sigmas", "curl"])
    with pytest.raises(ValueError, match="gate"):
        KnnOffset(gate=1.5).fit(X, Y, ["sigmas", "curl"])
    with pytest.raises(ValueError, match="columns"):
        KnnOffset().fit(X, Y, ["sigmas"])
    with pytest.raises(ValueError, match="unknown descriptor"):
        KnnOffset().fit(X, Y, ["colour"])
    with pytest.raises(ValueError, match="usable frames"):
        KnnOffset(k=10).fit(X[:10], Y[:10], ["sigmas", "curl"])
    with pytest.raises(ValueError, match="expected 4"):
        knn.predict(Xt[:, :3])
