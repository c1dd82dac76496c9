"""SIFT object models: train from images, find in a scene image, locate in 3D (paper §IV-C;
Lowe, IJCV 2004).

Each known object is a set of training views. Recognition matches the scene's SIFT
descriptors against every view (Lowe's ratio test), fits a homography with RANSAC and calls the
object found when enough matches agree (`min_inliers`), or, for a small object with fewer
(`min_inliers_3d`), when its keypoints triangulate onto its known upright shape (a 25-px
bottle in a 320x240 frame gives 6-11 inliers). Location in 3D: the inlier keypoints
of the left image are matched into the right image along the epipolar line and triangulated
with the stereo calibration; the robust centre of those surface points, pushed back by the
object's known half depth along the horizontal viewing direction, is the object's position
(objects with a shape: the fitted upright shape's base centre). In a recording the objects
are located in several rest frames before the hand comes in and the frames' consensus kept.

Object database (a folder the user can copy, docs/formats/demonstrations.md):
    DB/<name>/*.png|*.jpg       training views of the object
    DB/<name>/object.json       optional: {"shape", "size", "depth_m", "z_m"} (see `ObjectInfo`)
    DB/<name>/descriptors.npz   cache of keypoints + descriptors; rebuilt when the images change
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from demograsp.errors import ConfigError, DemograspError
from demograsp.geometry.camera import StereoCamera
from demograsp.geometry.transforms import apply_transform
from demograsp.io import atomic_path, read_json, write_json

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")
CACHE_NAME = "descriptors.npz"
INFO_NAME = "object.json"
CACHE_VERSION = 1

RATIO = 0.75
MIN_INLIERS = 12
# A detection with fewer inliers than MIN_INLIERS (a small object: a bottle 25 px wide shows
# a strip of its label, which gives 6-10 matches) is kept only when its stereo evidence
# agrees with the object's known shape (`_verified_3d`): enough keypoints triangulate, in
# front of the camera, onto the fitted upright shape standing on the table.
MIN_INLIERS_3D = 6
MIN_POINTS_3D = 5
RANSAC_PX = 5.0
SCENE_UPSCALE = 2.0
# default frames for `locate_in_recording`: the first REST_S seconds (before the hand moves
# in; a demonstrator says "start" first), every REST_STEP-th frame
REST_S = 0.45
REST_STEP = 2


# --------------------------------------------------------------------------- features
def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img.astype(np.uint8, copy=False)


def sift_features(image: np.ndarray, n_features: int = 0, mask: np.ndarray | None = None,
                  upscale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoint positions (N, 2) float32 pixels and descriptors (N, 128) float32.

    `upscale` > 1 runs SIFT on an enlarged copy (bicubic) and maps the positions back: small
    objects in a scene (a bottle 40 px wide) give two to three times more keypoints."""
    sift = cv2.SIFT_create(nfeatures=int(n_features))
    g = _gray(image)
    if upscale != 1.0:
        g = cv2.resize(g, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_CUBIC)
        if mask is not None:
            mask = cv2.resize(mask, (g.shape[1], g.shape[0]), interpolation=cv2.INTER_NEAREST)
    kps, desc = sift.detectAndCompute(g, mask)
    if desc is None or not kps:
        return np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32)
    xy = np.array([k.pt for k in kps], np.float32)
    if upscale != 1.0:
        xy = (xy + 0.5) / upscale - 0.5
    return xy, desc.astype(np.float32)


def ratio_matches(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = RATIO
                  ) -> np.ndarray:
    """Lowe's ratio test: (M, 2) index pairs (i in a, j in b) whose best match in b is clearly
    better than the second best."""
    if len(desc_a) == 0 or len(desc_b) < 2:
        return np.zeros((0, 2), int)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    knn = matcher.knnMatch(desc_a, desc_b, k=2)
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn
             if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    return np.array(pairs, int).reshape(-1, 2)


# --------------------------------------------------------------------------- models
@dataclass
class ObjectInfo:
    """What the 3D location needs to know about an object besides its looks.

    shape/size: "cylinder" (radius, height) or "box" (sx, sy, sz), metres: the located
    surface points are then fitted with this shape standing upright (`fit_shape_pose`) and
    the pose is the centre of its base. Without a shape: depth_m, how far the reference point
    lies behind the visible surface, measured horizontally, is added along the viewing
    direction. z_m: the base's (reference point's) height in the robot frame, or None to
    estimate it."""

    shape: str = ""
    size: tuple[float, ...] = ()
    depth_m: float = 0.0
    z_m: float | None = None

    @classmethod
    def default_for(cls, name: str) -> "ObjectInfo":
        """From the shared scene when it knows the object, else zero offsets."""
        from demograsp import scene

        spec = scene.OBJECTS.get(name)
        if spec is None:
            return cls()
        depth = spec.size[0] if spec.shape == "cylinder" else 0.5 * min(spec.size[0],
                                                                       spec.size[1])
        return cls(spec.shape, tuple(spec.size), float(depth), float(scene.TABLE_TOP_Z))

    def to_json(self) -> dict:
        return {"shape": self.shape, "size": list(self.size), "depth_m": self.depth_m,
                "z_m": self.z_m}

    @classmethod
    def from_json(cls, d: dict, path: Path) -> "ObjectInfo":
        try:
            z = d.get("z_m")
            return cls(str(d.get("shape", "")), tuple(float(v) for v in d.get("size", ())),
                       float(d.get("depth_m", 0.0)), None if z is None else float(z))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"malformed object info ({exc})", path) from None


@dataclass
class ObjectModel:
    """SIFT model of one object: per training view its keypoints, descriptors and size."""

    name: str
    views: list[str]                       # image file names
    view_sizes: np.ndarray                 # (V, 2) width, height
    keypoints: list[np.ndarray]            # per view (N_v, 2) float32
    descriptors: list[np.ndarray]          # per view (N_v, 128) float32
    info: ObjectInfo = field(default_factory=ObjectInfo)

    @classmethod
    def from_images(cls, name: str, images: Sequence[np.ndarray], view_names: Sequence[str],
                    n_features: int = 0, info: ObjectInfo | None = None) -> "ObjectModel":
        kps, descs, sizes = [], [], []
        for img in images:
            xy, d = sift_features(img, n_features)
            kps.append(xy)
            descs.append(d)
            sizes.append((img.shape[1], img.shape[0]))
        return cls(name, list(view_names), np.array(sizes, int).reshape(-1, 2), kps, descs,
                   info or ObjectInfo.default_for(name))

    @property
    def n_keypoints(self) -> int:
        return int(sum(len(k) for k in self.keypoints))


@dataclass
class Detection:
    """One object found in one image."""

    name: str
    view: str                    # training view that matched best
    inliers: int
    matches: int                 # ratio-test matches before RANSAC
    homography: np.ndarray       # 3x3, training view -> scene pixels
    corners: np.ndarray          # (4, 2) training view outline in the scene
    points: np.ndarray           # (M, 2) scene pixels of the inlier keypoints
    model_points: np.ndarray     # (M, 2) the same keypoints in the training view
    descriptors: np.ndarray      # (M, 128) scene descriptors of the inlier keypoints

    @property
    def center(self) -> np.ndarray:
        return np.median(self.points, axis=0)


@dataclass
class ObjectLocation:
    """An object located in 3D: robot-frame pose (x, y, z, yaw) and the evidence."""

    name: str
    x: float
    y: float
    z: float
    yaw: float
    n_points: int                # triangulated keypoints used
    spread_m: float              # median distance of the points from their centre
    detection: Detection
    points_robot: np.ndarray     # (K, 3) triangulated surface points

    height_m: float = 0.0        # the object's height when its shape is known (else 0)
    info: ObjectInfo | None = None

    @property
    def position(self) -> np.ndarray:
        """The pose's position: the base centre for known shapes."""
        return np.array([self.x, self.y, self.z])

    @property
    def centroid(self) -> np.ndarray:
        """The middle of the object (base centre + half its height): what a hand grasps."""
        return np.array([self.x, self.y, self.z + 0.5 * self.height_m])

    def distance(self, p_robot: np.ndarray) -> float:
        """Distance (m) of a point from the object: from its fitted surface when its shape is
        known (0 inside), else from its located position."""
        p = np.asarray(p_robot, float).reshape(1, 3)
        if self.info is not None and self.height_m > 0:
            c, s_ = np.cos(self.yaw), np.sin(self.yaw)
            d = p - self.position
            q = np.stack([c * d[:, 0] + s_ * d[:, 1], -s_ * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
            return max(float(shape_sdf(q, self.info.shape, self.info.size)[0]), 0.0)
        return float(np.linalg.norm(p[0] - self.position))

    def pose(self) -> dict:
        return {"x": self.x, "y": self.y, "z": self.z, "yaw": self.yaw}


# --------------------------------------------------------------------------- database
class ObjectDatabase:
    """A folder of object models, one subfolder per object (module docstring)."""

    def __init__(self, folder: str | Path, n_features: int = 0) -> None:
        self.folder = Path(folder)
        self.n_features = int(n_features)
        self._models: dict[str, ObjectModel] = {}

    @classmethod
    def open(cls, folder: str | Path, n_features: int = 0) -> "ObjectDatabase":
        """Open an existing database; every object subfolder must hold at least one image."""
        db = cls(folder, n_features)
        if not db.folder.is_dir():
            raise ConfigError("object database folder not found", db.folder)
        if not db.names:
            raise ConfigError("object database holds no objects (one subfolder per object, "
                              "with images; `demograsp objects add NAME IMAGE... --db DIR`)",
                              db.folder)
        return db

    @property
    def names(self) -> list[str]:
        if not self.folder.is_dir():
            return []
        return sorted(p.name for p in self.folder.iterdir()
                      if p.is_dir() and not p.name.startswith(".") and _images_in(p))

    def add(self, name: str, images: Iterable[str | Path], info: ObjectInfo | None = None,
            replace: bool = False) -> ObjectModel:
        """Copy training images into DB/<name>/ and (re)build its descriptor cache."""
        name = str(name).strip()
        if not name or "/" in name or name.startswith("."):
            raise DemograspError(f"invalid object name {name!r}")
        paths = [Path(p) for p in images]
        if not paths:
            raise DemograspError(f"no images given for object {name!r}")
        for p in paths:
            if not p.is_file():
                raise DemograspError("image not found", p)
            if cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) is None:
                raise DemograspError("OpenCV cannot read this image", p)
        d = self.folder / name
        if replace and d.exists():
            for old in _images_in(d):
                old.unlink()
        d.mkdir(parents=True, exist_ok=True)
        for p in paths:
            target = d / p.name
            k = 1
            while target.exists() and not _same_file(target, p):
                target = d / f"{p.stem}_{k}{p.suffix}"
                k += 1
            if not target.exists():
                with atomic_path(target) as tmp:
                    shutil.copyfile(p, tmp)
        if info is not None:
            write_json(d / INFO_NAME, info.to_json())
        self._models.pop(name, None)
        return self.model(name)

    def model(self, name: str) -> ObjectModel:
        """The model of one object, from the cache when it is current."""
        if name in self._models:
            return self._models[name]
        d = self.folder / name
        files = _images_in(d)
        if not files:
            raise ConfigError(f"object {name!r} has no images", d)
        info_path = d / INFO_NAME
        info = (ObjectInfo.from_json(read_json(info_path), info_path) if info_path.is_file()
                else ObjectInfo.default_for(name))
        stamp = [f"{f.name}:{f.stat().st_size}:{int(f.stat().st_mtime_ns)}" for f in files]
        model = self._load_cache(d / CACHE_NAME, name, stamp, info)
        if model is None:
            imgs = []
            for f in files:
                img = cv2.imread(str(f), cv2.IMREAD_COLOR)
                if img is None:
                    raise ConfigError("OpenCV cannot read this training image", f)
                imgs.append(img)
            model = ObjectModel.from_images(name, imgs, [f.name for f in files],
                                            self.n_features, info)
            self._save_cache(d / CACHE_NAME, model, stamp)
        self._models[name] = model
        return model

    def models(self) -> list[ObjectModel]:
        return [self.model(n) for n in self.names]

    def _load_cache(self, path: Path, name: str, stamp: list[str], info: ObjectInfo
                    ) -> ObjectModel | None:
        if not path.is_file():
            return None
        try:
            z = np.load(path, allow_pickle=False)
            if int(z["version"]) != CACHE_VERSION or list(z["stamp"]) != stamp \
                    or int(z["n_features"]) != self.n_features:
                return None
            counts = z["counts"]
            splits = np.cumsum(counts)[:-1]
            return ObjectModel(name, [str(s) for s in z["views"]], z["sizes"],
                               np.split(z["keypoints"], splits), np.split(z["descriptors"],
                                                                         splits), info)
        except (OSError, KeyError, ValueError):
            return None                      # a broken cache is rebuilt, not fatal

    def _save_cache(self, path: Path, model: ObjectModel, stamp: list[str]) -> None:
        counts = np.array([len(k) for k in model.keypoints], int)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, version=CACHE_VERSION, stamp=np.array(stamp),
                         n_features=self.n_features, views=np.array(model.views),
                         sizes=model.view_sizes, counts=counts,
                         keypoints=np.concatenate(model.keypoints + [np.zeros((0, 2),
                                                                              np.float32)]),
                         descriptors=np.concatenate(model.descriptors +
                                                    [np.zeros((0, 128), np.float32)]))


def _images_in(d: Path) -> list[Path]:
    if not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_EXTS
                  and not p.name.startswith("."))


def _same_file(a: Path, b: Path) -> bool:
    return a.stat().st_size == b.stat().st_size and a.read_bytes() == b.read_bytes()


# --------------------------------------------------------------------------- recognition
def match_model(model: ObjectModel, scene_xy: np.ndarray, scene_desc: np.ndarray,
                ratio: float = RATIO, min_inliers: int = MIN_INLIERS,
                ransac_px: float = RANSAC_PX, seed: int = 0) -> Detection | None:
    """Best training view of `model` in the scene, or None when no view reaches
    `min_inliers` RANSAC-homography inliers."""
    best: Detection | None = None
    for v, (kp, desc) in enumerate(zip(model.keypoints, model.descriptors)):
        pairs = ratio_matches(desc, scene_desc, ratio)
        if len(pairs) < max(4, min_inliers):
            continue
        src = kp[pairs[:, 0]].reshape(-1, 1, 2)
        dst = scene_xy[pairs[:, 1]].reshape(-1, 1, 2)
        cv2.setRNGSeed(int(seed))
        H, inl = cv2.findHomography(src, dst, cv2.RANSAC, ransac_px, maxIters=2000,
                                    confidence=0.995)
        if H is None or inl is None:
            continue
        ok = inl.ravel().astype(bool)
        n = int(ok.sum())
        if n < min_inliers or not _plausible_homography(H, kp[pairs[ok, 0]]):
            continue
        if best is None or n > best.inliers:
            w, h = model.view_sizes[v]
            box = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32).reshape(-1, 1, 2)
            corners = cv2.perspectiveTransform(box, H).reshape(4, 2)
            # keep one scene keypoint per inlier (several model points may hit the same one)
            sel = pairs[ok]
            _, first = np.unique(sel[:, 1], return_index=True)
            sel = sel[np.sort(first)]
            best = Detection(model.name, model.views[v], n, len(pairs), H, corners,
                             scene_xy[sel[:, 1]].copy(), kp[sel[:, 0]].copy(),
                             scene_desc[sel[:, 1]].copy())
    return best


def _plausible_homography(H: np.ndarray, model_points: np.ndarray) -> bool:
    """Reject degenerate fits: the box around the inlier keypoints in the training view must
    map to a convex, non-tiny quadrilateral with the same orientation (a mirrored outline is
    a reflection, which no view of a real object produces)."""
    x0, y0 = model_points.min(axis=0)
    x1, y1 = model_points.max(axis=0)
    w, h = max(float(x1 - x0), 1.0), max(float(y1 - y0), 1.0)
    box = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64).reshape(-1, 1, 2)
    c = cv2.perspectiveTransform(box, H).reshape(4, 2)
    if not np.all(np.isfinite(c)):
        return False
    if not cv2.isContourConvex(c.astype(np.float32).reshape(-1, 1, 2)):
        return False
    x, y = c[:, 0], c[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return area > 1e-3 * w * h


def find_objects(image: np.ndarray, db: ObjectDatabase | Sequence[ObjectModel],
                 ratio: float = RATIO, min_inliers: int = MIN_INLIERS,
                 n_features: int = 0, seed: int = 0, upscale: float = SCENE_UPSCALE,
                 features: tuple[np.ndarray, np.ndarray] | None = None) -> list[Detection]:
    """Every known object found in `image` (BGR or gray), best first (most inliers).
    `features`: the image's precomputed `sift_features`."""
    models = db.models() if isinstance(db, ObjectDatabase) else list(db)
    xy, desc = features if features is not None else sift_features(image, n_features,
                                                                    upscale=upscale)
    found = [d for m in models
             if (d := match_model(m, xy, desc, ratio, min_inliers, seed=seed)) is not None]
    return sorted(found, key=lambda d: -d.inliers)


# --------------------------------------------------------------------------- 3D location
def fundamental_matrix(camera: StereoCamera) -> np.ndarray:
    """F with x_right^T F x_left = 0 for undistorted pixel coordinates."""
    t = camera.T
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ camera.R
    return np.linalg.inv(camera.K2).T @ E @ np.linalg.inv(camera.K1)


def stereo_points(detection: Detection, right: np.ndarray, camera: StereoCamera,
                  ratio: float = 0.8, epipolar_px: float = 2.0,
                  right_features: tuple[np.ndarray, np.ndarray] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Match the detection's left inlier keypoints into the right image (ratio test plus the
    epipolar constraint) -> (K, 2) left pixels, (K, 2) right pixels."""
    rxy, rdesc = right_features if right_features is not None else \
        sift_features(right, upscale=SCENE_UPSCALE)
    pairs = ratio_matches(detection.descriptors, rdesc, ratio)
    if not len(pairs):
        return np.zeros((0, 2)), np.zeros((0, 2))
    uvl = detection.points[pairs[:, 0]].astype(float)
    uvr = rxy[pairs[:, 1]].astype(float)
    a = camera.undistort(uvl, "left")
    b = camera.undistort(uvr, "right")
    F = fundamental_matrix(camera)
    lines = np.c_[a, np.ones(len(a))] @ F.T                 # epipolar lines in the right image
    dist = np.abs(np.sum(lines * np.c_[b, np.ones(len(b))], axis=1)) \
        / np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)
    ok = dist < epipolar_px
    return uvl[ok], uvr[ok]


def shape_sdf(q: np.ndarray, shape: str, size: Sequence[float]) -> np.ndarray:
    """Signed distance (m) of points q (N, 3) in the object frame (origin at the base centre,
    z up) to an upright cylinder (radius, height) or box (sx, sy, sz)."""
    if shape == "cylinder":
        r, h = float(size[0]), float(size[1])
        d = np.stack([np.hypot(q[:, 0], q[:, 1]) - r, np.abs(q[:, 2] - h / 2) - h / 2], 1)
    elif shape == "box":
        half = np.asarray(size, float) / 2
        c = np.array([0.0, 0.0, half[2]])
        d = np.abs(q - c) - half
    else:
        raise ValueError(f"unknown shape {shape!r}")
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    inside = np.minimum(d.max(axis=1), 0.0)
    return outside + inside


def fit_shape_pose(points_robot: np.ndarray, info: ObjectInfo, init_xy: np.ndarray,
                   z: float | None = None, eye: np.ndarray | None = None
                   ) -> tuple[np.ndarray, float, float]:
    """Pose of an upright cylinder/box whose surface best explains the triangulated surface
    points (robust least squares on the signed distance). Returns (base centre (3,), yaw,
    median |distance| of the points to the fitted surface). Boxes: yaw modulo their symmetry
    (pi/2 for a square footprint, else pi). `eye`: the camera's position (robot frame); the
    seen points face it, so a cylinder's axis lies behind them, never in front (a strip of
    points fits a circle centred on either side)."""
    from scipy.optimize import least_squares

    P = np.asarray(points_robot, float)
    # one point per surface spot: SIFT gives several keypoints (orientations) at one place
    P = P[np.sort(np.unique(np.round(P / 1e-4), axis=0, return_index=True)[1])]
    fit_z = z is None
    z0 = float(np.min(P[:, 2])) if fit_z else float(z)
    # a weak pull toward the points' footprint centroid: when only the top face is seen
    # (a book lying flat) the surface distance alone leaves the position free inside it
    # (the centre of the points' minimum-area rectangle: midrange, not the keypoints' median,
    # which follows where the texture happens to have keypoints)
    (rx, ry), (rw, rh), rang = cv2.minAreaRect(P[:, :2].astype(np.float32))
    if (rw < rh) == (info.size[0] >= info.size[1] if len(info.size) > 1 else True):
        rang += 90.0                      # align the rectangle's long side with the object's
    prior_xy = np.array([rx, ry], float)
    prior_w = 0.15
    if info.shape == "box" and not fit_z:
        top = np.abs(P[:, 2] - (z0 + float(info.size[2]))) < 0.008
        if top.mean() > 0.7:
            # the points cover the top face (a lying book): its rectangle is the footprint
            period = np.pi / 2 if abs(info.size[0] - info.size[1]) < 1e-6 else np.pi
            yaw = float((np.radians(rang) + period / 2) % period - period / 2)
            err = float(np.median(np.abs(P[top, 2] - (z0 + float(info.size[2])))))
            return np.array([rx, ry, z0]), yaw, err

    def residual(v):
        x, y, yaw = v[0], v[1], (v[2] if info.shape == "box" else 0.0)
        zz = v[-1] if fit_z else z0
        c, s_ = np.cos(yaw), np.sin(yaw)
        d = P - [x, y, zz]
        q = np.stack([c * d[:, 0] + s_ * d[:, 1], -s_ * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
        return np.r_[shape_sdf(q, info.shape, info.size), prior_w * (np.array([x, y]) - prior_xy)]

    best = None
    yaws = np.radians([0.0, 30.0, 60.0, 90.0, 120.0, 150.0]) if info.shape == "box" else [None]
    starts = [np.asarray(init_xy, float)[:2]]
    if info.shape == "cylinder":
        # a narrow visible strip leaves the axis free along a circle: start round it too
        a = np.radians(np.arange(0, 360, 60))
        starts += list(starts[0] + 0.5 * float(info.size[0]) * np.c_[np.cos(a), np.sin(a)])
    for y0, xy0 in ((y, c) for y in yaws for c in starts):
        v0 = [xy0[0], xy0[1]] + ([y0] if y0 is not None else []) + \
            ([z0] if fit_z else [])
        r = least_squares(residual, v0, loss="soft_l1", f_scale=0.004, x_scale=0.05,
                          max_nfev=200)
        if eye is not None and info.shape == "cylinder" and not _behind(r.x[:2], P, eye):
            continue
        if best is None or r.cost < best.cost:
            best = r
    if best is None:                      # every start ended in front: keep the given centre
        best = least_squares(residual, [init_xy[0], init_xy[1]] + ([z0] if fit_z else []),
                             loss="soft_l1", f_scale=0.004, x_scale=0.05, max_nfev=1)
    # a redescending loss from there: a few points off the ideal shape (a bottle's shoulder
    # and neck are narrower than its body) otherwise pull a fit from 6-10 points by cm
    r = least_squares(residual, best.x, loss="cauchy", f_scale=0.004, x_scale=0.05,
                      max_nfev=200)
    if r.success and (eye is None or info.shape != "cylinder" or _behind(r.x[:2], P, eye)):
        best = r
    v = best.x
    yaw = float(v[2]) if info.shape == "box" else 0.0
    if info.shape == "box":
        period = np.pi / 2 if abs(info.size[0] - info.size[1]) < 1e-6 else np.pi
        yaw = float((yaw + period / 2) % period - period / 2)
    zz = float(v[-1]) if fit_z else z0
    err = float(np.median(np.abs(residual(v)[:-2])))
    return np.array([v[0], v[1], zz]), yaw, err


def _behind(c_xy: np.ndarray, P: np.ndarray, eye: np.ndarray) -> bool:
    """Is the axis c_xy farther from the eye (horizontally) than the median seen point?"""
    e = np.asarray(eye, float)[:2]
    return bool(np.hypot(*(np.asarray(c_xy)[:2] - e)) >
                np.median(np.hypot(P[:, 0] - e[0], P[:, 1] - e[1])))


def locate_detection(detection: Detection, right: np.ndarray, camera: StereoCamera,
                     robot_T_left: np.ndarray, model: ObjectModel,
                     right_features: tuple[np.ndarray, np.ndarray] | None = None,
                     min_points: int = 4, ratio: float = RATIO,
                     min_inliers: int = MIN_INLIERS) -> ObjectLocation | None:
    """3D pose (robot frame) of a detected object, or None when it cannot be triangulated.

    The centre of the matched training view is mapped into both images by the left and right
    homographies and triangulated (exact for a planar face, and independent of where the
    keypoints happen to lie); without a right-image detection, the robust median of the
    stereo-matched keypoints stands in. Then the reference point is pushed back by the
    object's `depth_m` along the horizontal viewing direction (and set to `z_m` if given).
    Yaw: the direction of the view's horizontal axis on the table (a face's orientation)."""
    info = model.info
    rf = right_features if right_features is not None else \
        sift_features(right, upscale=SCENE_UPSCALE)
    uvl, uvr = stereo_points(detection, right, camera, right_features=rf)
    p_robot = np.zeros((0, 3))
    if len(uvl):
        p_left = camera.triangulate(uvl, uvr)
        ok = (p_left[:, 2] > 0.05) & (camera.left_to_right(p_left)[:, 2] > 0.05)
        p_left = p_left[ok]
        if len(p_left):
            med = np.median(p_left, axis=0)
            d = np.linalg.norm(p_left - med, axis=1)
            p_left = p_left[d <= max(3.0 * np.median(d), 0.01)]
        p_robot = apply_transform(robot_T_left, p_left)
    v = model.views.index(detection.view)
    one = ObjectModel(model.name, [model.views[v]], model.view_sizes[v:v + 1],
                      [model.keypoints[v]], [model.descriptors[v]], info)
    det_r = match_model(one, rf[0], rf[1], ratio, min_inliers)
    yaw = _yaw_from_points(p_robot)
    if det_r is not None:
        w, h = model.view_sizes[v]
        ref = np.array([[w / 2, h / 2], [0, h / 2], [w, h / 2]], np.float64).reshape(-1, 1, 2)
        al = cv2.perspectiveTransform(ref, detection.homography).reshape(-1, 2)
        ar = cv2.perspectiveTransform(ref, det_r.homography).reshape(-1, 2)
        P = apply_transform(robot_T_left, camera.triangulate(al, ar))
        centre = P[0]
        axis = P[2] - P[1]
        if np.hypot(axis[0], axis[1]) > 1e-6:
            yaw = float(np.arctan2(axis[1], axis[0]))
        if camera.triangulate(al[:1], ar[:1])[0, 2] <= 0.05:
            return None
    elif len(p_robot) >= min_points:
        centre = np.median(p_robot, axis=0)
    else:
        return None
    spread = (float(np.median(np.linalg.norm(p_robot - centre, axis=1))) if len(p_robot)
              else float("nan"))
    eye = robot_T_left[:3, 3]
    view = centre - eye
    view[2] = 0.0
    nrm = np.linalg.norm(view)
    centre = centre.copy()
    if nrm > 1e-9 and info.depth_m:
        centre = centre + info.depth_m * view / nrm
    if info.shape in ("cylinder", "box") and len(p_robot) >= 6:
        centre, yaw, spread = fit_shape_pose(p_robot, info, centre[:2], info.z_m, eye=eye)
    elif info.z_m is not None:
        centre[2] = info.z_m
    height = 0.0
    if info.shape in ("cylinder", "box") and len(p_robot) >= 6:
        height = float(info.size[1] if info.shape == "cylinder" else info.size[2])
    return ObjectLocation(detection.name, float(centre[0]), float(centre[1]), float(centre[2]),
                          yaw, int(len(p_robot)), spread, detection, p_robot, height,
                          info if height > 0 else None)


def _yaw_from_points(p_robot: np.ndarray) -> float:
    """Yaw of the dominant horizontal direction of the surface points (the long side of the
    visible face), in (-pi/2, pi/2]; 0 when the points give no clear direction."""
    if len(p_robot) < 6:
        return 0.0
    xy = p_robot[:, :2] - p_robot[:, :2].mean(axis=0)
    evals, evecs = np.linalg.eigh(xy.T @ xy / len(xy))
    if evals[1] < 4.0 * max(evals[0], 1e-12):
        return 0.0
    v = evecs[:, 1]
    yaw = float(np.arctan2(v[1], v[0]))
    if yaw <= -np.pi / 2:
        yaw += np.pi
    elif yaw > np.pi / 2:
        yaw -= np.pi
    return yaw


def _verified_3d(loc: ObjectLocation, min_points: int = MIN_POINTS_3D) -> bool:
    """Stereo evidence for a weak (few-inlier) detection: at least `min_points` inlier
    keypoints triangulate, lie on the fitted upright shape (median surface distance under
    1 cm) and between the table and the object's top. Random matches triangulate to
    scattered depths and fail this; needs the object's shape (`ObjectInfo.shape`)."""
    info = loc.info
    if info is None or loc.height_m <= 0 or loc.n_points < min_points:
        return False
    if not np.isfinite(loc.spread_m) or loc.spread_m > 0.01:
        return False
    z = loc.points_robot[:, 2] - loc.z
    inside = (z > -0.02) & (z < loc.height_m + 0.02)
    return bool(inside.mean() >= 0.8)


def _footprint_radius(loc: ObjectLocation) -> float:
    info = loc.info
    if info is None or not info.size:
        return 0.0
    if info.shape == "cylinder":
        return float(info.size[0])
    return 0.5 * float(min(info.size[0], info.size[1]))


def locate_objects(left: np.ndarray, right: np.ndarray, camera: StereoCamera,
                   robot_T_left: np.ndarray, db: ObjectDatabase | Sequence[ObjectModel],
                   ratio: float = RATIO, min_inliers: int = MIN_INLIERS, seed: int = 0,
                   upscale: float = SCENE_UPSCALE, min_inliers_3d: int | None = MIN_INLIERS_3D
                   ) -> list[ObjectLocation]:
    """Find the known objects in the left image and locate each in the robot frame.

    Detections with `min_inliers_3d` <= inliers < `min_inliers` are kept only when their
    stereo points fit the object's shape (`_verified_3d`); None disables that. Two located
    objects whose footprints overlap on the table cannot both be there: the one with fewer
    inliers is dropped."""
    models = db.models() if isinstance(db, ObjectDatabase) else list(db)
    by_name = {m.name: m for m in models}
    low = min_inliers if min_inliers_3d is None else min(int(min_inliers_3d), min_inliers)
    dets = find_objects(left, models, ratio, low, seed=seed, upscale=upscale)
    if not dets:
        return []
    rf = sift_features(right, upscale=upscale)
    out: list[ObjectLocation] = []
    for det in dets:                                   # best (most inliers) first
        loc = locate_detection(det, right, camera, robot_T_left, by_name[det.name], rf,
                               ratio=ratio, min_inliers=low)
        if loc is None:
            continue
        if det.inliers < min_inliers and not _verified_3d(loc):
            continue
        if any(np.hypot(loc.x - o.x, loc.y - o.y) < _footprint_radius(loc)
               + _footprint_radius(o) - 0.005 for o in out):
            continue
        out.append(loc)
    return out


def rest_frames(recording, seconds: float = REST_S, step: int = REST_STEP) -> list[int]:
    """The recording's first frames, before the hand comes in: every `step`-th frame of the
    first `seconds` (at least frame 0)."""
    n = max(1, min(int(recording.n_frames), int(round(seconds * float(recording.fps))) + 1))
    return list(range(0, n, max(1, int(step))))


def locate_in_recording(recording, db: ObjectDatabase | Sequence[ObjectModel],
                        frames: Sequence[int] | None = None, **kw) -> list[ObjectLocation]:
    """Locate the objects in a `Recording` from its first frames (the table before the hand
    comes in; default `rest_frames`: several frames, as each frame's noise gives a small
    object's few keypoints another chance): for each object, the location seen with the
    most inliers."""
    frames = rest_frames(recording) if frames is None else list(frames)
    L, R = recording.read_frames(list(frames))
    seen: dict[str, list[ObjectLocation]] = {}
    for left, right in zip(L, R):
        for loc in locate_objects(left, right, recording.camera, recording.robot_T_left, db,
                                  **kw):
            seen.setdefault(loc.name, []).append(loc)
    return sorted((_consensus(v) for v in seen.values()), key=lambda l: l.name)


def _consensus(locs: Sequence[ObjectLocation], tol_m: float = 0.015) -> ObjectLocation:
    """Of one object's locations in several frames, the one with the most inliers among those
    near the median position: one frame's bad fit is outvoted by the others."""
    xy = np.array([[l.x, l.y] for l in locs])
    d = np.linalg.norm(xy - np.median(xy, axis=0), axis=1)
    near = [l for l, di in zip(locs, d) if di <= max(tol_m, float(np.min(d)))]
    return max(near, key=lambda l: l.detection.inliers)


def nearest_object(locations: Sequence[ObjectLocation], p_robot: np.ndarray
                   ) -> tuple[ObjectLocation | None, float]:
    """The located object nearest a 3D point (robot frame) and that distance (m), measured to
    the object's fitted surface where its shape is known (`ObjectLocation.distance`): a hand
    pinching a box from above is near the box even when its palm is near another object's
    centre."""
    if not locations:
        return None, float("inf")
    p = np.asarray(p_robot, float).reshape(3)
    d = [l.distance(p) for l in locations]
    k = int(np.argmin(d))
    return locations[k], d[k]
