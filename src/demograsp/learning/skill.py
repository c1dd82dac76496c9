"""A learned grasp skill and the skill library that stores skills with their objects.

Paper §IV/§V and SPEC §8: a skill is the object, the grasp type, the Barrett hand configuration
and the learned trajectory — in the robot frame and relative to the object, so it still serves
when the object stands elsewhere — plus how it was learned. Skill JSON (SPEC "Interfaces"):
`object`, `grasp_type`, `barrett` {spread_rad, fingers_rad[3]}, `trajectory` (N x 3 robot
frame), `trajectory_object` (N x 3 object frame), `object_pose` {x, y, z, yaw}, `stats`
{demonstrations, points, states, iterations, seconds, ...}, `version`; extra keys: `approach`,
`approach_object`, `fit`, `learning`, `demonstrations` (the input points, for the figures).

`SkillLibrary(dir)`: one `<object>.json` skill file per object (each a plain skill JSON that
`demograsp execute` reads) and `library.json`, an index rebuilt on every write. Writes go to a
temporary file renamed into place (io.atomic_path) under a file lock (filelock), so two
processes writing at once lose nothing and a crash before the rename leaves the old library.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from demograsp.errors import DemograspError
from demograsp.geometry.transforms import apply_transform, invert_transform, yaw_transform
from demograsp.io import write_json

SKILL_VERSION = 1
LIBRARY_VERSION = 1
LIBRARY_FORMAT = "demograsp-skill-library"

# used only when demograsp.posture.barrett is absent (same values as its barrett.toml)
FALLBACK_BARRETT: dict[str, dict] = {
    "cylindrical": {"spread_rad": 0.0, "fingers_rad": [1.45, 1.45, 1.45]},
    "spherical": {"spread_rad": 1.047, "fingers_rad": [1.30, 1.30, 1.30]},
    "pinch": {"spread_rad": 3.1416, "fingers_rad": [1.25, 1.25, 0.0]},
    "lateral": {"spread_rad": 0.0, "fingers_rad": [1.05, 1.05, 1.20]},
}


def barrett_for_grasp(grasp_type: str) -> dict:
    """Barrett configuration dict of a grasp type: the posture stage's mapping if present."""
    try:
        from demograsp.posture import barrett as _barrett
    except ImportError:
        _barrett = None
    if _barrett is not None:
        fn = getattr(_barrett, "barrett_config", None) or getattr(_barrett, "barrett_for", None)
        if fn is not None:
            cfg = fn(grasp_type)
            return cfg.to_json() if hasattr(cfg, "to_json") else dict(cfg)
    if grasp_type not in FALLBACK_BARRETT:
        raise DemograspError(f"grasp type {grasp_type!r} has no Barrett configuration "
                             f"(known: {', '.join(FALLBACK_BARRETT)})")
    return json.loads(json.dumps(FALLBACK_BARRETT[grasp_type]))


def object_transform(pose: dict) -> np.ndarray:
    """robot_T_object of an object pose {x, y, z, yaw} (yaw about the table normal)."""
    try:
        return yaw_transform(float(pose["x"]), float(pose["y"]), float(pose["z"]),
                             float(pose.get("yaw", 0.0)))
    except (KeyError, TypeError, ValueError) as exc:
        raise DemograspError(f"object_pose must have numeric x, y, z, yaw ({exc})") from None


def approach_direction(traj: np.ndarray, distance: float = 0.05) -> np.ndarray:
    """Unit direction of the last `distance` metres of a trajectory (how the hand comes in)."""
    p = np.asarray(traj, float)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    back = np.concatenate([[0.0], np.cumsum(seg[::-1])])     # distance from the end
    k = int(np.searchsorted(back, distance))
    k = min(max(k, 1), len(p) - 1)
    v = p[-1] - p[len(p) - 1 - k]
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.zeros(3)


def _array(value, name: str, path: Path | None) -> np.ndarray:
    try:
        a = np.asarray(value, float)
    except (TypeError, ValueError):
        raise DemograspError(f"skill field {name!r} is not numeric", path) from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise DemograspError(f"skill field {name!r} must be N x 3, got shape {a.shape}", path)
    return a


@dataclass
class GraspSkill:
    """One learned grasp skill (see module docstring for the JSON fields)."""

    object: str
    grasp_type: str
    barrett: dict
    trajectory: np.ndarray                  # (N, 3) robot frame
    object_pose: dict                       # {x, y, z, yaw}
    trajectory_object: np.ndarray | None = None
    approach: np.ndarray | None = None      # unit (3,) robot frame
    stats: dict = field(default_factory=dict)
    fit: dict = field(default_factory=dict)
    learning: dict = field(default_factory=dict)
    demonstrations: list[np.ndarray] | None = None
    version: int = SKILL_VERSION

    def __post_init__(self) -> None:
        self.trajectory = np.asarray(self.trajectory, float)
        T = object_transform(self.object_pose)
        if self.trajectory_object is None:
            self.trajectory_object = apply_transform(invert_transform(T), self.trajectory)
        self.trajectory_object = np.asarray(self.trajectory_object, float)
        if self.approach is None:
            self.approach = approach_direction(self.trajectory)
        self.approach = np.asarray(self.approach, float)

    @property
    def robot_T_object(self) -> np.ndarray:
        return object_transform(self.object_pose)

    def trajectory_for_pose(self, pose: dict) -> np.ndarray:
        """The trajectory moved with the object to another pose {x, y, z, yaw} (robot frame)."""
        return apply_transform(object_transform(pose), self.trajectory_object)

    def to_dict(self) -> dict:
        """JSON-ready dict (SPEC skill format plus extras)."""
        T = self.robot_T_object
        d = {
            "version": int(self.version),
            "object": self.object,
            "grasp_type": self.grasp_type,
            "barrett": self.barrett,
            "object_pose": {k: float(self.object_pose.get(k, 0.0))
                            for k in ("x", "y", "z", "yaw")},
            "trajectory": np.round(self.trajectory, 6).tolist(),
            "trajectory_object": np.round(self.trajectory_object, 6).tolist(),
            "approach": np.round(self.approach, 6).tolist(),
            "approach_object": np.round(T[:3, :3].T @ self.approach, 6).tolist(),
            "stats": self.stats,
            "fit": self.fit,
            "learning": self.learning,
        }
        if self.demonstrations is not None:
            d["demonstrations"] = [np.round(np.asarray(p, float), 5).tolist()
                                   for p in self.demonstrations]
        return d

    @classmethod
    def from_dict(cls, d: dict, path: str | Path | None = None) -> "GraspSkill":
        """Parse a skill dict; errors name the file and field."""
        p = None if path is None else Path(path)
        if not isinstance(d, dict):
            raise DemograspError("a skill must be a JSON object", p)
        missing = [k for k in ("object", "grasp_type", "barrett", "trajectory", "object_pose")
                   if k not in d]
        if missing:
            raise DemograspError(f"skill is missing field(s) {', '.join(missing)}", p)
        version = int(d.get("version", SKILL_VERSION))
        if version > SKILL_VERSION:
            raise DemograspError(f"skill format version {version} is newer than this "
                                 f"demograsp reads ({SKILL_VERSION}); upgrade demograsp", p)
        b = d["barrett"]
        if not isinstance(b, dict) or "spread_rad" not in b or len(b.get("fingers_rad", [])) != 3:
            raise DemograspError("skill field 'barrett' needs spread_rad and 3 fingers_rad", p)
        traj = _array(d["trajectory"], "trajectory", p)
        tobj = d.get("trajectory_object")
        demos = d.get("demonstrations")
        try:
            return cls(object=str(d["object"]), grasp_type=str(d["grasp_type"]), barrett=b,
                       trajectory=traj, object_pose=dict(d["object_pose"]),
                       trajectory_object=None if tobj is None else _array(
                           tobj, "trajectory_object", p),
                       approach=None if d.get("approach") is None else np.asarray(
                           d["approach"], float),
                       stats=dict(d.get("stats", {})), fit=dict(d.get("fit", {})),
                       learning=dict(d.get("learning", {})),
                       demonstrations=None if demos is None else [
                           _array(x, "demonstrations", p) for x in demos],
                       version=version)
        except DemograspError as exc:
            if exc.path is None and p is not None:
                raise DemograspError(str(exc), p) from None
            raise

    def save(self, path: str | Path) -> None:
        """Write the skill JSON atomically."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> "GraspSkill":
        from demograsp.io import read_json

        return cls.from_dict(read_json(path), path)


def _safe_name(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._")
    if not s:
        raise DemograspError(f"object name {name!r} cannot be used as a file name")
    return s


class SkillLibrary:
    """Skills stored per object in a folder; atomic, locked, versioned (see module docstring)."""

    INDEX = "library.json"
    LOCK = ".library.lock"

    def __init__(self, root: str | Path, timeout: float = 60.0) -> None:
        self.root = Path(root)
        self.timeout = timeout
        if self.root.exists() and not self.root.is_dir():
            raise DemograspError("skill library must be a folder", self.root)
        idx = self.root / self.INDEX
        if idx.is_file():
            from demograsp.io import read_json

            meta = read_json(idx)
            if meta.get("format") != LIBRARY_FORMAT:
                raise DemograspError(f"not a demograsp skill library index (format "
                                     f"{meta.get('format')!r})", idx)
            if int(meta.get("version", 0)) > LIBRARY_VERSION:
                raise DemograspError(f"library version {meta.get('version')} is newer than "
                                     f"this demograsp reads ({LIBRARY_VERSION})", idx)

    def _lock(self):
        from filelock import FileLock, Timeout

        self.root.mkdir(parents=True, exist_ok=True)
        lock = FileLock(str(self.root / self.LOCK), timeout=self.timeout)
        try:
            lock.acquire()
        except Timeout:
            raise DemograspError(f"skill library is locked by another process for more "
                                 f"than {self.timeout:.0f} s", self.root) from None
        return lock

    def path_for(self, object_name: str) -> Path:
        return self.root / f"{_safe_name(object_name)}.json"

    def objects(self) -> list[str]:
        """Objects that have a skill (from the skill files themselves, not the index)."""
        if not self.root.is_dir():
            return []
        out = []
        for p in sorted(self.root.glob("*.json")):
            if p.name == self.INDEX or p.name.startswith("."):
                continue
            try:
                out.append(str(json.loads(p.read_text())["object"]))
            except (OSError, ValueError, KeyError, TypeError):
                continue
        return out

    def __contains__(self, object_name: str) -> bool:
        return self.path_for(object_name).is_file()

    def __len__(self) -> int:
        return len(self.objects())

    def get(self, object_name: str) -> GraspSkill:
        p = self.path_for(object_name)
        if not p.is_file():
            raise DemograspError(f"no skill for object {object_name!r} in the library "
                                 f"(has: {', '.join(self.objects()) or 'none'})", self.root)
        return GraspSkill.load(p)

    def put(self, skill: GraspSkill) -> Path:
        """Store (or replace) the object's skill; bumps its revision; returns the file."""
        with self._lock():
            p = self.path_for(skill.object)
            revision = 1
            if p.is_file():
                try:
                    revision = int(json.loads(p.read_text()).get("revision", 0)) + 1
                except (OSError, ValueError, AttributeError):
                    revision = 1
            d = skill.to_dict()
            d["revision"] = revision
            d["stored_at"] = time.time()
            write_json(p, d)
            self._write_index()
        return p

    def remove(self, object_name: str) -> None:
        with self._lock():
            p = self.path_for(object_name)
            if p.is_file():
                p.unlink()
            self._write_index()

    def _write_index(self) -> None:
        entries = {}
        for p in sorted(self.root.glob("*.json")):
            if p.name == self.INDEX or p.name.startswith("."):
                continue
            try:
                d = json.loads(p.read_text())
                entries[str(d["object"])] = {
                    "file": p.name, "grasp_type": d.get("grasp_type"),
                    "revision": d.get("revision", 1), "version": d.get("version"),
                    "stored_at": d.get("stored_at")}
            except (OSError, ValueError, KeyError, TypeError):
                continue
        write_json(self.root / self.INDEX, {"format": LIBRARY_FORMAT,
                                            "version": LIBRARY_VERSION, "skills": entries})


def default_object_pose(demos: list[np.ndarray]) -> dict:
    """The demonstrations' mean end point dropped onto the table (z = 0), yaw 0."""
    end = np.mean([np.asarray(d, float)[-1] for d in demos], axis=0)
    return {"x": float(end[0]), "y": float(end[1]), "z": 0.0, "yaw": 0.0}


def learn_skill(demos: list[np.ndarray], object_name: str, *, grasp_type: str | None = None,
                object_pose: dict | None = None, barrett: dict | None = None,
                keep_demonstrations: bool = True, **params) -> GraspSkill:
    """Learn a trajectory from demonstrations (robot frame) and wrap it as a GraspSkill.

    grasp_type defaults to the scene object's default; barrett to the posture stage's mapping
    for that grasp type; object_pose to `default_object_pose(demos)`. `params` go to
    `learn_trajectory`.
    """
    from demograsp import scene
    from demograsp.learning.metrics import fit_report
    from demograsp.learning.trajectory import learn_trajectory

    if grasp_type is None:
        if object_name not in scene.OBJECTS:
            raise DemograspError(f"object {object_name!r} is not a known scene object; give "
                                 f"its grasp type (known objects: {', '.join(scene.OBJECTS)})")
        grasp_type = scene.OBJECTS[object_name].grasp_type
    if grasp_type not in scene.GRASP_TYPES:
        raise DemograspError(f"unknown grasp type {grasp_type!r}; known: "
                             f"{', '.join(scene.GRASP_TYPES)}")
    pose = default_object_pose(demos) if object_pose is None else dict(object_pose)
    result = learn_trajectory(demos, **params)
    fit = fit_report(result.trajectory, [np.asarray(d, float) for d in demos])
    return GraspSkill(object=object_name, grasp_type=grasp_type,
                      barrett=barrett or barrett_for_grasp(grasp_type),
                      trajectory=result.trajectory, object_pose=pose,
                      stats=result.stats, fit=fit,
                      learning={**result.params, "timings": result.timings},
                      demonstrations=[np.asarray(d, float) for d in demos]
                      if keep_demonstrations else None)
