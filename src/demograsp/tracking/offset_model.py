"""Learning the linear palm-offset correction (`StereoHandTracker` `hand_offset_linear`).

The segment centre the tracker measures is not the palm centre the learner wants; what the
hand-built offset (principal frame, curl term) still misses depends on how the hand is seen,
which the segment cloud's shape shows (`stereo.cloud_descriptors`). This module fits that
correction from frames with a known palm (the studio's truth; `benchmarks/
calibrate_hand_offset.py` collects them): ridge regression on standardised descriptors
(scikit-learn), reweighted so frames tracked on the wrong thing do not steer it
(`fit_linear_offset`), and the mean of the most alike calibration frames (`KnnOffset`), which
the tracker prefers wherever the cloud is like one it was fitted on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _checked_frames(X: np.ndarray, Y: np.ndarray, features: list[str] | tuple[str, ...]
                    ) -> tuple[np.ndarray, np.ndarray, int]:
    """Descriptors X (n, d) of the `features` groups and targets Y (n, 3) as float arrays,
    rows with a non-finite value left out, and d; ValueError for mismatched shapes, unknown
    groups or a column count the groups do not have."""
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
    ok = np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(Y), axis=1)
    return X[ok], Y[ok], k


def _standardisation(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each column's mean and standard deviation (1 where the column is constant)."""
    sd = X.std(axis=0)
    return X.mean(axis=0), np.where(sd > 1e-12, sd, 1.0)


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

    X, Y, k = _checked_frames(X, Y, features)
    if not (np.isfinite(alpha) and alpha > 0):
        raise ValueError(f"alpha must be > 0, not {alpha!r}")
    if len(X) < 2 * k:
        raise ValueError(f"{len(X)} usable frames; at least {2 * k} are needed for {k} "
                         "descriptors")
    mu, sd = _standardisation(X)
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


class KnnOffset:
    """The palm-offset correction as the mean of the k calibration frames whose segment clouds
    look most alike (`cloud_descriptors`, all groups, standardised): scikit-learn style
    `fit` / `predict`, saved as an .npz of the calibration frames.

    Why: what the hand-built offset misses is not linear in the cloud's shape (a hand opening
    to let go of the bottle, fingers towards the camera, needs 5 cm more depth than a closed
    one of similar spread). Over the development recordings' frames (the studio's calibration
    frames, seeds 11-13 and 40-47, as training), the per-frame residual was 1.63 cm RMS with
    the linear correction and 1.34 with this (3.4 % -> 1.3 % of frames beyond 3 cm); ridge on
    all groups 1.82, gradient boosting 1.40, small MLPs 1.40-1.46. More frames help: with the
    gate (the linear correction beyond it), 54 -> 102 calibration recordings took it from
    1.40 to 1.35 cm (k = 10) and 1.34 (k = 15). A mean of neighbours never
    extrapolates, and a cloud farther from the calibration frames than `max_distance_`
    (the k-th neighbour distance that `gate` of the calibration frames stay within, leave-one-
    out) gets NaN, so the caller keeps its other correction there."""

    def __init__(self, k: int = 10, gate: float = 0.99) -> None:
        self.k = int(k)
        self.gate = float(gate)
        self._tree = None

    def fit(self, X: np.ndarray, Y: np.ndarray, features: list[str] | tuple[str, ...]
            ) -> "KnnOffset":
        """X (n, d) descriptors of the `features` groups, Y (n, 3) targets (robot frame, m:
        truth - centre - hand-built offset). Rows with a non-finite value are left out;
        ValueError for mismatched shapes, unknown groups, k < 1, a gate outside (0, 1] or
        fewer than k + 1 usable frames."""
        from scipy.spatial import cKDTree

        X, Y, _d = _checked_frames(X, Y, features)
        if self.k < 1:
            raise ValueError(f"k must be >= 1, not {self.k}")
        if not 0 < self.gate <= 1:
            raise ValueError(f"gate must be a fraction in (0, 1], not {self.gate!r}")
        if len(X) < self.k + 1:
            raise ValueError(f"{len(X)} usable frames; at least k + 1 = {self.k + 1} are needed")
        self.features_ = list(features)
        self.center_, self.scale_ = _standardisation(X)
        self.X_ = (X - self.center_) / self.scale_
        self.Y_ = Y
        self._tree = cKDTree(self.X_)
        dist, _ = self._tree.query(self.X_, self.k + 1)        # itself first
        self.max_distance_ = float(np.quantile(dist[:, -1], self.gate))
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(n, d) or (d,) descriptors -> (n, 3) or (3,) corrections (robot frame, m); NaN rows
        where a descriptor is not finite or the k-th neighbour is beyond `max_distance_`."""
        if self._tree is None:
            raise ValueError("KnnOffset is not fitted")
        x = np.asarray(X, float)
        one = x.ndim == 1
        x = np.atleast_2d(x)
        if x.shape[1] != self.X_.shape[1]:
            raise ValueError(f"expected {self.X_.shape[1]} descriptors, got {x.shape[1]}")
        out = np.full((len(x), 3), np.nan)
        ok = np.all(np.isfinite(x), axis=1)
        if ok.any():
            dist, idx = self._tree.query((x[ok] - self.center_) / self.scale_, self.k)
            dist, idx = dist.reshape(-1, self.k), idx.reshape(-1, self.k)
            pred = self.Y_[idx].mean(axis=1)
            pred[dist[:, -1] > self.max_distance_] = np.nan
            out[ok] = pred
        return out[0] if one else out

    def save(self, path: str | Path) -> None:
        """Write the model (.npz: the calibration frames in float32, the standardisation and
        the gate distance) via a temporary file."""
        if self._tree is None:
            raise ValueError("KnnOffset is not fitted")
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, X=self.X_.astype(np.float32), Y=self.Y_.astype(np.float32),
                                center=self.center_, scale=self.scale_,
                                features=np.array(self.features_), k=self.k, gate=self.gate,
                                max_distance=self.max_distance_)
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> "KnnOffset":
        """Read a model written by `save`; ValueError naming the file when it is not one."""
        from scipy.spatial import cKDTree

        from demograsp.tracking.stereo import CLOUD_DESCRIPTORS

        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                X, Y = z["X"].astype(float), z["Y"].astype(float)
                center, scale = z["center"].astype(float), z["scale"].astype(float)
                feats = [str(f) for f in z["features"]]
                k, gate, top = int(z["k"]), float(z["gate"]), float(z["max_distance"])
        except FileNotFoundError:
            raise ValueError(f"{path}: no such palm-offset model file") from None
        except (OSError, KeyError, ValueError, EOFError) as e:
            raise ValueError(f"{path}: not a palm-offset kNN model (.npz with X, Y, center, "
                             f"scale, features, k, gate, max_distance): {e}") from None
        d = sum(CLOUD_DESCRIPTORS.get(f, -10 ** 6) for f in feats)
        if (d != X.shape[1] if X.ndim == 2 else True) or Y.shape != (len(X), 3) \
                or center.shape != (d,) or scale.shape != (d,) or not 1 <= k < len(X) \
                or not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))
                        and np.all(scale > 0) and np.isfinite(top)):
            raise ValueError(f"{path}: inconsistent palm-offset kNN model (features {feats}, "
                             f"X {X.shape}, Y {Y.shape}, k {k})")
        m = cls(k, gate)
        m.features_, m.center_, m.scale_, m.X_, m.Y_ = feats, center, scale, X, Y
        m.max_distance_ = top
        m._tree = cKDTree(X)
        return m
