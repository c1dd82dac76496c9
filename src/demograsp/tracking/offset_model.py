"""Learning the linear palm-offset correction (`StereoHandTracker` `hand_offset_linear`).

The segment centre the tracker measures is not the palm centre the learner wants; what the
hand-built offset (principal frame, curl term) still misses depends on how the hand is seen,
which the segment cloud's shape shows (`stereo.cloud_descriptors`). This module fits that
correction from frames with a known palm (the studio's truth; `benchmarks/
calibrate_hand_offset.py` collects them): ridge regression on standardised descriptors
(scikit-learn), reweighted so frames tracked on the wrong thing do not steer it.
"""

from __future__ import annotations

import numpy as np


def fit_linear_offset(X: np.ndarray, Y: np.ndarray, features: list[str] | tuple[str, ...],
                      alpha: float = 3.0, rounds: int = 4, huber: float = 1.345,
                      clip: float | None = None) -> tuple[dict, dict]:
    """Fit Y (n, 3; robot frame, m: truth - centre - hand-built offset) ~ X @ W + b from the
    descriptors X (n, k) of the `features` groups -> (model, stats).

    `model` is the hints' `palm_offset_linear` ({"features", "weights" k x 3, "bias" 3}, in
    X's own units), `stats` {"frames", "rms_before_cm" (about the median), "rms_after_cm",
    "downweighted" (fraction)}. Ridge with `alpha` on standardised columns; then `rounds` of
    Huber reweighting on the residual length (frames beyond `huber` robust sigmas past the
    median residual get weight c / r). `clip` (a tail fraction, e.g. 0.005): the model also
    carries each descriptor's [clip, 1 - clip] quantile range ("clip"), into which the tracker
    clips a frame's descriptors. Rows with a non-finite value are left out; ValueError
    for mismatched shapes, fewer frames than 2 k, or a bad alpha."""
    from sklearn.linear_model import Ridge

    from demograsp.tracking.stereo import CLOUD_DESCRIPTORS

    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    if X.ndim != 2 or Y.shape != (len(X), 3):
        raise ValueError(f"X must be (n, k) and Y (n, 3); got {X.shape} and {Y.shape}")
    unknown = [f for f in features if f not in CLOUD_DESCRIPTORS]
    if unknown:
        raise ValueError(f"unknown descriptor groups {unknown} (one of "
                         f"{', '.join(CLOUD_DESCRIPTORS)})")
    k = sum(CLOUD_DESCRIPTORS[f] for f in features)
    if X.shape[1] != k:
        raise ValueError(f"X has {X.shape[1]} columns; features {list(features)} have {k}")
    if not (np.isfinite(alpha) and alpha > 0):
        raise ValueError(f"alpha must be > 0, not {alpha!r}")
    ok = np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(Y), axis=1)
    X, Y = X[ok], Y[ok]
    if len(X) < 2 * k:
        raise ValueError(f"{len(X)} usable frames; at least {2 * k} are needed for {k} "
                         "descriptors")
    mu, sd = X.mean(axis=0), X.std(axis=0)
    sd = np.where(sd > 1e-12, sd, 1.0)
    Z = (X - mu) / sd
    w = np.ones(len(X))
    model = Ridge(alpha=float(alpha))
    for _ in range(max(1, int(rounds))):
        model.fit(Z, Y, sample_weight=w)
        r = np.linalg.norm(Y - model.predict(Z), axis=1)
        med = np.median(r)
        c = med + huber * 1.4826 * np.median(np.abs(r - med)) + 1e-12
        w = np.where(r <= c, 1.0, c / np.maximum(r, 1e-12))
    W = model.coef_.T / sd[:, None]
    b = model.intercept_ - mu @ W
    before = np.sqrt(np.mean(np.sum((Y - np.median(Y, axis=0)) ** 2, axis=1)))
    after = np.sqrt(np.mean(np.sum((Y - X @ W - b) ** 2, axis=1)))
    out = {"features": list(features), "weights": [[float(v) for v in row] for row in W],
           "bias": [float(v) for v in b]}
    if clip is not None:
        if not 0 <= clip < 0.5:
            raise ValueError(f"clip must be a tail fraction in [0, 0.5), not {clip!r}")
        q = np.quantile(X, [clip, 1.0 - clip], axis=0).T
        out["clip"] = [[float(a), float(c)] for a, c in q]
    return out, {"frames": int(len(X)), "rms_before_cm": float(100 * before),
                 "rms_after_cm": float(100 * after), "downweighted": float(np.mean(w < 1.0))}
