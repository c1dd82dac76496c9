"""The palm offset's learned corrections (`StereoHandTracker` `hand_offset_linear`,
`hand_offset_knn`): the segment cloud's descriptors, and the linear and kNN models on them.

The segment centre the tracker measures is not the palm centre the learner wants; what the
hand-built offset (principal frame, curl term) still misses depends on how the hand is seen,
which the segment cloud's shape shows (`cloud_descriptors`). This module fits that
correction from frames with a known palm (the studio's truth; `benchmarks/
calibrate_hand_offset.py` collects them): ridge regression on standardised descriptors
(scikit-learn), reweighted so frames tracked on the wrong thing do not steer it
(`fit_linear_offset`), and the mean of the most alike calibration frames (`KnnOffset`), which
the tracker prefers wherever the cloud is like one it was fitted on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from demograsp.tracking.segment import SEGMENT_RADIUS, principal_frame


# the cloud's axes count where its covariance eigenvalues differ by this factor
HAND_AXES_RATIO = 1.5


def curl_shortening(cov: np.ndarray, extent: float) -> float:
    """How far (m) the hand cloud's major-axis standard deviation (sqrt of the largest
    eigenvalue of `cov`) falls short of `extent`; 0 when it is longer. Why: a hand curled round
    an object (the studio bottle's cylindrical grasp) shows a shorter cloud whose centre (the
    backs of the fingers) sits above the palm centre (`StereoHandTracker` `hand_curl_up`)."""
    ev = np.linalg.eigvalsh(np.asarray(cov, float))
    return max(0.0, float(extent) - float(np.sqrt(max(float(ev[-1]), 0.0))))


# `cloud_descriptors` groups and their sizes (`StereoHandTracker` `hand_offset_linear`)
CLOUD_DESCRIPTORS = {"axes": 9, "sigmas": 3, "curl": 1, "height_quantiles": 2, "median": 3,
                     "skew": 3}


def cloud_descriptors(points: np.ndarray, p: np.ndarray, cov: np.ndarray,
                      robot_T_left: np.ndarray, groups: list[str] | tuple[str, ...],
                      axes: np.ndarray | None = None, curl_extent: float = 0.045,
                      radius: float = SEGMENT_RADIUS) -> np.ndarray:
    """A hand segment cloud's shape as a few numbers (robot frame, m), for a linear palm-offset
    model (`StereoHandTracker` `hand_offset_linear`). `points` (N, 3) / `p` / `cov`: the
    segment's points, centre and covariance (left camera frame, `segment_hand_point`); the
    points within `radius` of `p` count. Groups, concatenated in the order given:
    "axes" the principal frame's x, y, z axes (`principal_frame`, or `axes` when given) in the
    robot frame (9); "sigmas" the square roots of `cov`'s eigenvalues, ascending (3); "curl"
    `curl_shortening(cov, curl_extent)` (1); "height_quantiles" the 5 and 95 % robot-frame
    heights of the points less the centre's (2; the 50 % one is the median's z); "median" the points' median less the centre
    (3); "skew" each robot axis' standardised third moment, clipped to +-3 (3). NaN where a
    group is not defined (axes of a round cloud, too few points).
    Why: the segment centre -> palm offset depends on how the hand is seen (turned, curled,
    partly hidden or with object points in the segment), which the cloud's shape shows."""
    T = np.asarray(robot_T_left, float)
    Tr = T[:3, :3]
    p = np.asarray(p, float).reshape(3)
    cov = np.asarray(cov, float).reshape(3, 3)
    X = np.asarray(points, float).reshape(-1, 3)
    near = X[np.sum((X - p) ** 2, axis=1) < radius * radius]
    if len(near) < 5:
        near = X
    rel = (near - p) @ Tr.T                       # the points about the centre, robot frame
    out: list[np.ndarray] = []
    for g in groups:
        if g == "axes":
            R = principal_frame(cov, p / np.linalg.norm(p), min_ratio=HAND_AXES_RATIO) \
                if axes is None else np.asarray(axes, float)
            out.append((Tr @ R).T.ravel())
        elif g == "sigmas":
            out.append(np.sqrt(np.maximum(np.linalg.eigvalsh(cov), 0.0)))
        elif g == "curl":
            out.append(np.array([curl_shortening(cov, curl_extent)]))
        elif g in ("height_quantiles", "median", "skew"):
            if len(rel) < 5:
                out.append(np.full(3, np.nan))
            elif g == "height_quantiles":
                out.append(np.percentile(rel[:, 2], [5.0, 95.0]))
            elif g == "median":
                out.append(np.median(rel, axis=0))
            else:
                r2 = rel * rel                   # products, not ** 3: float pow is 5x slower
                m2 = np.maximum(np.mean(r2, axis=0), 1e-12)
                out.append(np.clip(np.mean(r2 * rel, axis=0) / m2 ** 1.5, -3.0, 3.0))
        else:
            raise ValueError(f"unknown cloud descriptor {g!r} (one of "
                             f"{', '.join(CLOUD_DESCRIPTORS)})")
    return np.concatenate(out) if out else np.zeros(0)


def linear_offset_model(model: dict, source: str = "hand_offset_linear"
                        ) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Check a linear palm-offset model {"features": [group, ...], "weights": (k, 3),
    "bias": (3,)} (`cloud_descriptors` groups, k their total size; robot frame, m) and return
    (features, weights, bias); ValueError naming `source` and the field otherwise."""
    if not isinstance(model, dict):
        raise ValueError(f"{source} must be an object with features, weights, bias")
    feats = model.get("features")
    if not isinstance(feats, (list, tuple)) or not all(f in CLOUD_DESCRIPTORS for f in feats):
        raise ValueError(f"{source}.features must be a list of {', '.join(CLOUD_DESCRIPTORS)}")
    k = sum(CLOUD_DESCRIPTORS[f] for f in feats)
    try:
        W = np.asarray(model.get("weights"), float).reshape(k, 3)
        b = np.asarray(model.get("bias"), float).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"{source}.weights must be {k} x 3 and {source}.bias 3 numbers "
                         f"(for features {list(feats)})") from None
    if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
        raise ValueError(f"{source}.weights and bias must be finite")
    return list(feats), W, b


PACKAGE_MODEL_PREFIX = "package:"


def knn_offset_model(model: KnnOffset | str | Path, source: str = "hand_offset_knn"
                     ) -> KnnOffset:
    """A kNN palm-offset model (`offset_model.KnnOffset`) from itself, a file path or
    "package:NAME" (a model shipped in demograsp/data, e.g. the studio hand's); ValueError
    naming `source` and the file otherwise."""
    if isinstance(model, KnnOffset):
        return model
    if not isinstance(model, (str, Path)):
        raise ValueError(f"{source} must be a KnnOffset or the path of one (.npz), not "
                         f"{type(model).__name__}")
    text = str(model)
    if text.startswith(PACKAGE_MODEL_PREFIX):
        from importlib.resources import files

        name = text[len(PACKAGE_MODEL_PREFIX):]
        if not name or "/" in name or "\\" in name or name.startswith("."):
            raise ValueError(f"{source}: {text!r} does not name a file in demograsp/data")
        path = Path(str(files("demograsp") / "data" / name))
    else:
        path = Path(text)
    try:
        return KnnOffset.load(path)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None


def linear_offset_clip(model: dict, source: str = "hand_offset_linear") -> np.ndarray | None:
    """The optional descriptor range of a linear palm-offset model (`linear_offset_model`):
    "clip" [[lo, hi], ...] (k x 2, lo <= hi, finite) -> (k, 2) array, or None without one;
    ValueError naming `source` otherwise. The tracker clips each descriptor into it before
    the correction, so a cloud unlike any the model was fitted on (a hand mostly hidden
    behind the object) is not extrapolated to."""
    if model.get("clip") is None:
        return None
    k = sum(CLOUD_DESCRIPTORS[f] for f in model["features"])
    try:
        C = np.asarray(model["clip"], float).reshape(k, 2)
    except (TypeError, ValueError):
        raise ValueError(f"{source}.clip must be {k} pairs [lo, hi]") from None
    if not (np.all(np.isfinite(C)) and np.all(C[:, 0] <= C[:, 1])):
        raise ValueError(f"{source}.clip must be finite pairs with lo <= hi")
    return C


def _checked_frames(X: np.ndarray, Y: np.ndarray, features: list[str] | tuple[str, ...]
                    ) -> tuple[np.ndarray, np.ndarray, int]:
    """Descriptors X (n, d) of the `features` groups and targets Y (n, 3) as float arrays,
    rows with a non-finite value left out, and d; ValueError for mismatched shapes, unknown
    groups or a column count the groups do not have."""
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
