"""View-based PCA of the hand ("eigen-hands"), after the eigenface method (Turk & Pentland
1991), as the paper uses it (§IV-B): the input is the tracker's step-2 weight image of the hand
region (w_i = sqrt(o_b / r_b)), not the raw pixels, normalised with the tracked ellipse
(centre, size, orientation) to a fixed size; PCA (scikit-learn) gives the eigenspace and a
classifier in it gives the grasp type. `input="pixels"` runs the same pipeline on grey pixels
for comparison; `input="weights+pixels"` uses both images of the same normalised region.

`features="patch"` is the eigenface method itself (PCA of the standardised patch);
`features="hog"` first describes each normalised patch by a histogram of oriented gradients
(Dalal & Triggs 2005: 8x8-pixel cells, 9 unsigned orientations, 2x2-cell blocks, L2-Hys), then
PCA -- on held-out studio seeds the outline of the fingers generalises across skin tones,
sleeves and objects where the patch's raw values do not (benchmarks/bench_posture.py).

Models are saved as .npz (arrays only, no pickle): see docs/formats/demonstrations.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
from sklearn.decomposition import PCA

from demograsp.errors import ConfigError
from demograsp.io import write_npz

MODEL_VERSION = 1
INPUTS = ("weights", "pixels", "weights+pixels")
FEATURES = ("patch", "hog")
CLASSIFIERS = ("knn", "lda", "logistic")
NORMS = ("ellipse", "moments")


# --------------------------------------------------------------------------- normalisation
def ellipse_affine(center: Sequence[float], cov: np.ndarray, size: tuple[int, int] = (32, 32),
                   scale: float = 1.5, rotate: bool = True, offset: Sequence[float] = (0, 0),
                   min_anisotropy: float = 1.1) -> np.ndarray:
    """2x3 affine taking image pixels to the normalised patch: the ellipse's centre goes to
    the patch centre, its major axis (when `rotate` and the ellipse is elongated by at least
    `min_anisotropy`) points up, and `scale` major-axis standard deviations fill half the
    patch height. Scaling is isotropic so the hand's aspect ratio stays a feature.

    `offset` is the (x0, y0) of `image` inside the frame when `image` is a region crop."""
    cov = np.asarray(cov, float).reshape(2, 2)
    cov = 0.5 * (cov + cov.T)
    evals, evecs = np.linalg.eigh(cov)
    evals = np.maximum(evals, 1e-6)
    major = evecs[:, 1]
    if major[1] > 0:                      # point "up" (negative image y) for a fixed sign
        major = -major
    if rotate and np.sqrt(evals[1] / evals[0]) >= min_anisotropy:
        # rotate so that `major` maps to (0, -1)
        ang = -np.arctan2(major[0], -major[1])
    else:
        ang = 0.0
    c, s = np.cos(ang), np.sin(ang)
    Rm = np.array([[c, -s], [s, c]])      # maps `major` to (0, -1)
    w, h = size
    k = (0.5 * min(w, h)) / (scale * np.sqrt(evals[1]))
    A = k * Rm
    cx, cy = float(center[0]) - float(offset[0]), float(center[1]) - float(offset[1])
    t = np.array([0.5 * (w - 1), 0.5 * (h - 1)]) - A @ np.array([cx, cy])
    return np.hstack([A, t[:, None]])


def normalize_hand(image: np.ndarray, center: Sequence[float], cov: np.ndarray,
                   size: tuple[int, int] = (32, 32), scale: float = 1.5, rotate: bool = True,
                   offset: Sequence[float] = (0, 0)) -> np.ndarray:
    """The hand region warped to a fixed `size` (w, h) float32 patch (module docstring).
    `image`: a float weight image or a BGR/grey image (converted to grey in [0, 1])."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint8:
        img = img.astype(np.float32) / 255.0
    img = img.astype(np.float32, copy=False)
    M = ellipse_affine(center, cov, size, scale, rotate, offset)
    return cv2.warpAffine(img, M, tuple(int(v) for v in size), flags=cv2.INTER_AREA
                          if M[0, 0] ** 2 + M[0, 1] ** 2 < 1 else cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)


def weight_moments(weights: np.ndarray, offset: Sequence[float] = (0, 0)
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Centre (2,) and covariance (2, 2) of a non-negative weight image (frame pixels)."""
    w = np.asarray(weights, float)
    ys, xs = np.mgrid[0:w.shape[0], 0:w.shape[1]]
    tot = w.sum()
    if tot <= 0:
        h, wd = w.shape
        return (np.array([wd / 2 + offset[0], h / 2 + offset[1]]),
                np.diag([(wd / 4) ** 2, (h / 4) ** 2]))
    mx, my = (w * xs).sum() / tot, (w * ys).sum() / tot
    dx, dy = xs - mx, ys - my
    cov = np.array([[(w * dx * dx).sum(), (w * dx * dy).sum()],
                    [(w * dx * dy).sum(), (w * dy * dy).sum()]]) / tot
    return np.array([mx + offset[0], my + offset[1]]), cov


# --------------------------------------------------------------------------- step-2 weights
def hs_bins(bgr: np.ndarray, bins: tuple[int, int] = (8, 8)) -> np.ndarray:
    """Joint hue x saturation bin index per pixel (the tracker's colour-only feature)."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    h = (hsv[..., 0].astype(np.int32) * bins[0]) // 180
    s = (hsv[..., 1].astype(np.int32) * bins[1]) // 256
    return h * bins[1] + s


def histogram(idx: np.ndarray, n_bins: int, weights: np.ndarray | None = None) -> np.ndarray:
    """Normalised histogram of bin indices (optionally kernel-weighted)."""
    hist = np.bincount(idx.ravel(), None if weights is None else weights.ravel(),
                       minlength=n_bins).astype(float)
    s = hist.sum()
    return hist / s if s > 0 else hist


def step2_weights(bgr: np.ndarray, target_hist: np.ndarray, center: Sequence[float],
                  cov: np.ndarray, bins: tuple[int, int] = (8, 8)) -> np.ndarray:
    """The EM-like tracker's step 2 on a colour-only feature: r = Gaussian-kernel-weighted
    histogram of the region (centre, cov), w_i = sqrt(o_b / r_b) (0 where r_b = 0).
    Returns a float32 image the size of `bgr`. Zivkovic & Kröse 2004."""
    idx = hs_bins(bgr, bins)
    h, w = idx.shape
    ys, xs = np.mgrid[0:h, 0:w]
    d = np.stack([xs - center[0], ys - center[1]], -1).astype(float)
    icov = np.linalg.inv(np.asarray(cov, float))
    m = np.einsum("...i,ij,...j->...", d, icov, d)
    kern = np.exp(-0.5 * m) * (m < 2.5 ** 2)
    r = histogram(idx, len(target_hist), kern)
    ratio = np.where(r > 0, target_hist / np.where(r > 0, r, 1.0), 0.0)
    return np.sqrt(ratio)[idx].astype(np.float32)


def skin_pixels_mask(bgr: np.ndarray) -> np.ndarray:
    """A fixed chromatic skin rule (YCrCb, Chai & Ngan 1999: 133 <= Cr <= 173,
    77 <= Cb <= 127) for building a skin target histogram where no tracker is at hand."""
    ycc = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)
    cr, cb = ycc[..., 1], ycc[..., 2]
    return (cr >= 133) & (cr <= 173) & (cb >= 77) & (cb <= 127)


def skin_target_histogram(images: Sequence[np.ndarray], bins: tuple[int, int] = (8, 8)
                          ) -> np.ndarray:
    """Target model o: the hue x saturation histogram of the skin pixels of `images`."""
    n = bins[0] * bins[1]
    hist = np.zeros(n)
    for img in images:
        mask = skin_pixels_mask(img)
        if mask.any():
            hist += np.bincount(hs_bins(img, bins)[mask], minlength=n)
    if hist.sum() == 0:
        raise ValueError("no skin pixels in the given images")
    return hist / hist.sum()


# --------------------------------------------------------------------------- HOG
def hog_features(patches: np.ndarray, cell: int = 8, bins: int = 9, block: int = 2
                 ) -> np.ndarray:
    """Histograms of oriented gradients of a batch of patches (n, h, w) -> (n, d).

    Central-difference gradients, unsigned orientation split linearly between the two nearest
    of `bins` bins, magnitude-weighted sums over `cell` x `cell` cells, and `block` x `block`
    cell blocks (stride one cell) normalised L2-Hys (clip 0.2). Describes the hand's outline
    independently of its grey level or weight scale (Dalal & Triggs 2005)."""
    P = np.asarray(patches, np.float64)
    if P.ndim == 2:
        P = P[None]
    n, h, w = P.shape
    ch, cw = h // cell, w // cell
    if ch < block or cw < block:
        raise ValueError(f"patch {w}x{h} too small for {block}x{block} cells of {cell} px")
    gx = np.zeros_like(P)
    gy = np.zeros_like(P)
    gx[:, :, 1:-1] = P[:, :, 2:] - P[:, :, :-2]
    gy[:, 1:-1, :] = P[:, 2:, :] - P[:, :-2, :]
    mag = np.hypot(gx, gy)[:, :ch * cell, :cw * cell]
    pos = (np.mod(np.arctan2(gy, gx), np.pi) / np.pi * bins - 0.5)[:, :ch * cell, :cw * cell]
    b0 = np.floor(pos).astype(np.int64)
    frac = pos - b0
    cells = ((np.arange(ch * cell) // cell)[:, None] * cw
             + (np.arange(cw * cell) // cell)[None, :])          # (h', w') cell index
    base = (np.arange(n)[:, None, None] * (ch * cw) + cells[None]) * bins
    H = np.bincount((base + b0 % bins).ravel(), (mag * (1 - frac)).ravel(),
                    minlength=n * ch * cw * bins)
    H += np.bincount((base + (b0 + 1) % bins).ravel(), (mag * frac).ravel(),
                     minlength=n * ch * cw * bins)
    H = H.reshape(n, ch, cw, bins)
    nb_y, nb_x = ch - block + 1, cw - block + 1
    B = np.stack([H[:, i:i + nb_y, j:j + nb_x] for i in range(block) for j in range(block)],
                 axis=3).reshape(n, nb_y, nb_x, -1)
    B = B / np.sqrt((B * B).sum(-1, keepdims=True) + 1e-6)
    B = np.minimum(B, 0.2)
    B = B / np.sqrt((B * B).sum(-1, keepdims=True) + 1e-6)
    return B.reshape(n, -1)


# --------------------------------------------------------------------------- the estimator
def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


class EigenHands:
    """View-based PCA + classifier on normalised hand patches (module docstring).

    fit(X, y): X (n, h, w) or (n, h*w) patches from `normalize_hand` (or the `patch`
    helper) -- for input="weights+pixels" (n, 2, h, w): the weight patch and the grey patch of
    the same region --, y labels (grasp type names). Learned attributes: `mean_`,
    `components_`, `explained_variance_`, `classes_`, and the classifier's arrays.

    features: "patch" (eigen-hands on the standardised patch) or "hog" (PCA of the patch's
    HOG descriptor, `hog_features` with `hog_cell`). rotate: turn the patch to the ellipse's
    major axis; with a fixed camera the hand's image orientation is itself a cue and the axis
    of a roundish hand region is unstable (off for the bundled model: measured better).

    reseed (weights only): the weight image is recomputed for each frame with the tracker's
    model rebuilt from the skin pixels inside the tracked ellipse (`EMShiftTracker.start`), so
    that the patches depend on the ellipse and the frame only -- not on how well the running
    tracker's colour model separates hand from background in that scene. Training on the
    studio's true hand ellipses and running on tracked ones then see the same kind of image.

    grow (with reseed): the re-seeding ellipse is the tracked one grown by this factor, so the
    weight image covers the whole hand even where the tracker sits on part of it (fingers).
    norm: "ellipse" -- the patch is normalised with the tracked ellipse; "moments" -- with the
    centre and covariance of the (re-seeded) weight image itself, which depends on the hand's
    image rather than on where and how large the tracker's ellipse happens to be."""

    def __init__(self, n_components: int = 20, input: str = "weights",
                 size: tuple[int, int] = (32, 32), scale: float = 1.5, rotate: bool = True,
                 classifier: str = "logistic", n_neighbors: int = 5, whiten: bool = True,
                 random_state: int = 0, reseed: bool = False, grow: float = 1.0,
                 norm: str = "ellipse", features: str = "patch", hog_cell: int = 8) -> None:
        if input not in INPUTS:
            raise ValueError(f"input must be one of {INPUTS}, not {input!r}")
        if classifier not in CLASSIFIERS:
            raise ValueError(f"classifier must be one of {CLASSIFIERS}, not {classifier!r}")
        if norm not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, not {norm!r}")
        if not grow > 0:
            raise ValueError(f"grow must be > 0, not {grow!r}")
        if features not in FEATURES:
            raise ValueError(f"features must be one of {FEATURES}, not {features!r}")
        if int(hog_cell) < 2:
            raise ValueError(f"hog_cell must be >= 2 pixels, not {hog_cell!r}")
        self.n_components = int(n_components)
        self.input = input
        self.size = (int(size[0]), int(size[1]))
        self.scale = float(scale)
        self.rotate = bool(rotate)
        self.classifier = classifier
        self.n_neighbors = int(n_neighbors)
        self.whiten = bool(whiten)
        self.random_state = int(random_state)
        self.reseed = bool(reseed)
        self.grow = float(grow)
        self.norm = norm
        self.features = features
        self.hog_cell = int(hog_cell)

    @property
    def channels(self) -> int:
        """Patches per sample: 2 for input="weights+pixels" (weights, grey), else 1."""
        return 2 if self.input == "weights+pixels" else 1

    # ----------------------------------------------------------------- inputs
    def patch(self, image: np.ndarray, center: Sequence[float], cov: np.ndarray,
              offset: Sequence[float] = (0, 0)) -> np.ndarray:
        """One normalised (h, w) patch from a weight image (input='weights') or a frame
        (input='pixels'), the tracked ellipse and the image's offset in the frame."""
        return normalize_hand(image, center, cov, self.size, self.scale, self.rotate, offset)

    def _prepare(self, X) -> np.ndarray:
        """Patches -> feature rows: per channel the standardised patch (features="patch") or
        its HOG descriptor (features="hog"), channels side by side."""
        X = np.asarray(X, np.float64)
        w, h = self.size
        c = self.channels
        if c == 1 and X.ndim == 2 and X.shape[1] == w * h:
            X = X.reshape(len(X), h, w)
        if c == 1 and X.ndim == 3:
            X = X[:, None]
        if X.ndim != 4 or X.shape[1:] != (c, h, w):
            want = f"(n, {h}, {w})" if c == 1 else f"(n, 2, {h}, {w}) (weights, pixels)"
            raise ValueError(f"patches must be {want}, got {X.shape}")
        parts = []
        for k in range(c):
            P = X[:, k]
            if self.features == "hog":
                parts.append(hog_features(P, self.hog_cell))
                continue
            # per-patch standardisation: invariance to the weight scale / illumination
            P = P.reshape(len(P), -1)
            P = P - P.mean(axis=1, keepdims=True)
            sd = P.std(axis=1, keepdims=True)
            parts.append(P / np.where(sd > 1e-9, sd, 1.0))
        return parts[0] if c == 1 else np.hstack(parts)

    # ----------------------------------------------------------------- fit / predict
    def fit(self, X, y) -> "EigenHands":
        Xp = self._prepare(X)
        y = np.asarray(y).astype(str)
        if len(Xp) != len(y):
            raise ValueError("X and y differ in length")
        self.classes_ = np.unique(y)
        if len(self.classes_) < 2:
            raise ValueError("need at least two classes to fit")
        k = int(min(self.n_components, len(Xp) - 1, Xp.shape[1]))
        pca = PCA(n_components=k, whiten=self.whiten, random_state=self.random_state)
        Z = pca.fit_transform(Xp)
        self.mean_ = pca.mean_
        self.components_ = pca.components_
        self.explained_variance_ = pca.explained_variance_
        yi = np.searchsorted(self.classes_, y)
        if self.classifier == "knn":
            self.train_z_ = Z
            self.train_y_ = yi
        elif self.classifier == "lda":
            from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

            clf = LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto").fit(Z, yi)
            self.coef_, self.intercept_ = clf.coef_, clf.intercept_
        else:
            from sklearn.linear_model import LogisticRegression

            clf = LogisticRegression(C=1.0, max_iter=2000).fit(Z, yi)
            self.coef_, self.intercept_ = clf.coef_, clf.intercept_
        return self

    def transform(self, X) -> np.ndarray:
        """Coordinates in the eigenspace (n, k)."""
        self._check_fitted()
        Z = (self._prepare(X) - self.mean_) @ self.components_.T
        if self.whiten:
            Z = Z / np.sqrt(self.explained_variance_)
        return Z

    def predict_proba(self, X) -> np.ndarray:
        """(n, n_classes) class probabilities, columns in `classes_` order."""
        Z = self.transform(X)
        C = len(self.classes_)
        if self.classifier == "knn":
            T = self.train_z_
            # squared distances by |a|^2 + |b|^2 - 2ab: (n, n_train) memory, not (n, n_train, k)
            d2 = np.maximum((Z * Z).sum(1)[:, None] + (T * T).sum(1)[None, :] - 2.0 * Z @ T.T,
                            0.0)
            k = min(self.n_neighbors, len(self.train_z_))
            nn = np.argpartition(d2, k - 1, axis=1)[:, :k]
            # the k chosen distances exactly (the expansion loses precision near 0)
            dn = np.sqrt(((Z[:, None, :] - T[nn]) ** 2).sum(-1))
            w = 1.0 / (dn + 1e-6)
            P = np.zeros((len(Z), C))
            np.add.at(P, (np.repeat(np.arange(len(Z)), k), self.train_y_[nn].ravel()),
                      w.ravel())
            return P / P.sum(axis=1, keepdims=True)
        D = Z @ self.coef_.T + self.intercept_
        if D.shape[1] == 1:                           # binary linear model
            p1 = 1.0 / (1.0 + np.exp(-D[:, 0]))
            return np.stack([1 - p1, p1], axis=1)
        return _softmax(D)

    def predict(self, X) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def decide(self, X) -> tuple[str, float]:
        """One label for a run of frames (e.g. those just before "stop"): the class with the
        highest mean probability, and that probability as the confidence."""
        P = self.predict_proba(X)
        if not len(P):
            raise ValueError("no frames to decide from")
        m = P.mean(axis=0)
        k = int(np.argmax(m))
        return str(self.classes_[k]), float(m[k])

    def _check_fitted(self) -> None:
        if not hasattr(self, "components_"):
            raise RuntimeError("EigenHands is not fitted; call fit() or load()")

    # ----------------------------------------------------------------- persistence
    def save(self, path: str | Path, **meta) -> None:
        """Write the model as .npz (arrays only; loads with allow_pickle=False)."""
        self._check_fitted()
        arrays = dict(version=MODEL_VERSION, n_components=self.n_components,
                      input=self.input, size=np.array(self.size), scale=self.scale,
                      rotate=self.rotate, classifier=self.classifier,
                      n_neighbors=self.n_neighbors, whiten=self.whiten,
                      random_state=self.random_state, reseed=self.reseed,
                      grow=self.grow, norm=self.norm, features=self.features,
                      hog_cell=self.hog_cell, classes=self.classes_,
                      mean=self.mean_, components=self.components_,
                      explained_variance=self.explained_variance_)
        if self.classifier == "knn":
            arrays.update(train_z=self.train_z_, train_y=self.train_y_)
        else:
            arrays.update(coef=self.coef_, intercept=self.intercept_)
        for k, v in meta.items():
            arrays[f"meta_{k}"] = np.asarray(v)
        write_npz(path, arrays)

    @classmethod
    def load(cls, path: str | Path) -> "EigenHands":
        path = Path(path)
        if not path.is_file():
            raise ConfigError("posture model not found", path)
        try:
            z = np.load(path, allow_pickle=False)
            if int(z["version"]) != MODEL_VERSION:
                raise ConfigError(f"posture model version {int(z['version'])}, this "
                                  f"demograsp reads {MODEL_VERSION}", path)
            m = cls(int(z["n_components"]), str(z["input"]), tuple(int(v) for v in z["size"]),
                    float(z["scale"]), bool(z["rotate"]), str(z["classifier"]),
                    int(z["n_neighbors"]), bool(z["whiten"]), int(z["random_state"]),
                    bool(z["reseed"]) if "reseed" in z.files else False,
                    float(z["grow"]) if "grow" in z.files else 1.0,
                    str(z["norm"]) if "norm" in z.files else "ellipse",
                    str(z["features"]) if "features" in z.files else "patch",
                    int(z["hog_cell"]) if "hog_cell" in z.files else 8)
            m.classes_ = z["classes"].astype(str)
            m.mean_, m.components_ = z["mean"], z["components"]
            m.explained_variance_ = z["explained_variance"]
            if m.classifier == "knn":
                m.train_z_, m.train_y_ = z["train_z"], z["train_y"].astype(int)
            else:
                m.coef_, m.intercept_ = z["coef"], z["intercept"]
            m.meta_ = {k[5:]: z[k] for k in z.files if k.startswith("meta_")}
        except ConfigError:
            raise
        except (OSError, KeyError, ValueError) as exc:
            raise ConfigError(f"not a demograsp posture model ({exc})", path) from None
        return m
