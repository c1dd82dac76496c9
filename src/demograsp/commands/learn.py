"""`demograsp learn`: learn grasp skills from demonstrations (demograsp.learning).

Two forms:
  demograsp learn DEMO.csv... --object NAME [--grasp TYPE] [--object-pose X,Y,Z,YAW]
                  --out skill.json [--reward length|time|reach] [--grid 18]
  demograsp learn --demos demos.json --library DIR [--out-dir DIR2]
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from demograsp.errors import DemograspError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "learn", help="learn grasp skills (3D SOM + Q-learning) from demonstrations",
        description="Learn the intended hand trajectory from demonstrations (paper §IV-C): a 3D "
                    "self-organizing map over all demonstration points gives each grid state "
                    "a quality, model-based Q-learning finds the best path from the start "
                    "region to the grasp point. Either give one CSV per demonstration "
                    "(columns t,x,y,z or x,y,z, metres, robot frame) with --object and --out, "
                    "or a demonstrations file (demograsp demos) with --demos and --library: "
                    "one skill per object.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("csv", nargs="*", metavar="DEMO.csv", help="one demonstration per file")
    p.add_argument("--object", help="object name (scene objects: bottle, box, book)")
    p.add_argument("--grasp", help="grasp type (default: the object's default grasp type)")
    p.add_argument("--object-pose", metavar="X,Y,Z,YAW",
                   help="object pose in the robot frame (m, rad); default: the "
                        "demonstrations' mean end point on the table (z = 0), yaw 0")
    p.add_argument("--out", help="skill JSON to write (CSV form)")
    p.add_argument("--demos", metavar="DEMOS.json", help="demonstrations file (demograsp demos)")
    p.add_argument("--library", metavar="DIR", help="skill library folder (with --demos, or "
                                                    "to also store a CSV-learned skill)")
    p.add_argument("--reward", default="length", choices=["length", "time", "reach"],
                   help="movement cost: path length (default), time (steps), or length with "
                        "the robot's reachable states only (needs demograsp.robot.arm)")
    p.add_argument("--grid", type=int, default=18,
                   help="SOM size: about GRID^3 states (default 18 -> ~5832)")
    p.add_argument("--iterations", type=int, default=1000,
                   help="maximum Q iterations (default 1000; stops once converged)")
    p.add_argument("--quality-weight", type=float, default=3.0,
                   help="how strongly low-quality (sparse) states are avoided (default 3)")
    p.add_argument("--no-center", action="store_true",
                   help="keep the Q path as it is (no centring on the demonstrations)")
    p.add_argument("--pin-goal", action="store_true",
                   help="end exactly at the demonstrations' mean end point (default: where "
                        "the DTW-aligned demonstrations end, usually a few mm from it)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--no-demos", action="store_true",
                   help="do not store the demonstration points in the skill (smaller file; "
                        "show-skill then cannot redraw the SOM)")
    p.set_defaults(func=run)


def parse_pose(text: str) -> dict:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 4:
        raise DemograspError(f"--object-pose must be X,Y,Z,YAW (4 numbers), got {text!r}")
    return dict(zip(("x", "y", "z", "yaw"), vals))


def read_demo_csv(path: str | Path) -> np.ndarray:
    """One demonstration from a CSV with columns x,y,z (and optionally t), metres."""
    from demograsp.io import read_csv

    cols = read_csv(path, required=("x", "y", "z"))
    try:
        pts = np.stack([np.asarray(cols[c], float) for c in ("x", "y", "z")], axis=1)
    except (TypeError, ValueError):
        raise DemograspError("columns x, y, z must be numeric", path) from None
    if "t" in cols:
        order = np.argsort(np.asarray(cols["t"], float), kind="stable")
        pts = pts[order]
    if len(pts) < 2:
        raise DemograspError(f"a demonstration needs at least 2 points, has {len(pts)}", path)
    if not np.all(np.isfinite(pts)):
        raise DemograspError("x, y, z contain NaN or infinite values", path)
    return pts


def read_demos_json(path: str | Path) -> list[dict]:
    """Demonstration records: a list, or an object with a `demonstrations`/`demos` list."""
    from demograsp.io import read_json

    data = read_json(path)
    if isinstance(data, dict):
        data = data.get("demonstrations", data.get("demos"))
    if not isinstance(data, list):
        raise DemograspError("expected a list of demonstration records (or an object with "
                             "'demonstrations')", path)
    out = []
    for k, rec in enumerate(data):
        if not isinstance(rec, dict) or "object" not in rec or "trajectory" not in rec:
            raise DemograspError(f"demonstration {k} needs 'object' and 'trajectory'", path)
        if rec["object"] is None:
            print(f"{path}: demonstration {k} has no object; not learned from",
                  file=sys.stderr)
            continue
        traj = np.asarray(rec["trajectory"], float)
        if traj.ndim != 2 or traj.shape[1] != 3 or len(traj) < 2:
            raise DemograspError(f"demonstration {k}: trajectory must be N x 3 (N >= 2), got "
                                 f"{traj.shape}", path)
        out.append({**rec, "trajectory": traj})
    if not out:
        raise DemograspError("no demonstrations with an object in the file", path)
    return out


def _mean_pose(poses: list[dict]) -> dict:
    arr = np.array([[float(p.get(k, 0.0)) for k in ("x", "y", "z")] for p in poses])
    yaw = np.array([float(p.get("yaw", 0.0)) for p in poses])
    m = arr.mean(axis=0)
    return {"x": float(m[0]), "y": float(m[1]), "z": float(m[2]),
            "yaw": float(np.arctan2(np.sin(yaw).mean(), np.cos(yaw).mean()))}


def skills_from_records(records: list[dict], params: dict, grasp: str | None = None,
                        keep_demos: bool = True) -> list:
    """One GraspSkill per object. Demonstrations with different object poses are first moved
    (with their object) to the object's mean pose, so the skill is learned relative to it."""
    from demograsp.geometry.transforms import apply_transform, invert_transform
    from demograsp.learning.skill import learn_skill, object_transform

    by_obj: dict[str, list[dict]] = {}
    for rec in records:
        by_obj.setdefault(str(rec["object"]), []).append(rec)
    skills = []
    for name, recs in sorted(by_obj.items()):
        poses = [r.get("object_pose") for r in recs]
        demos = [r["trajectory"] for r in recs]
        pose = None
        if all(isinstance(p, dict) and {"x", "y", "z"} <= set(p) for p in poses):
            pose = _mean_pose(poses)
            ref = object_transform(pose)
            demos = [apply_transform(ref @ invert_transform(object_transform(p)), d)
                     for p, d in zip(poses, demos)]
        g = grasp
        barrett = None
        types = [r.get("grasp_type") for r in recs if r.get("grasp_type")]
        if g is None and types:
            g = Counter(types).most_common(1)[0][0]
        if g is not None:
            for r in recs:
                b = r.get("barrett")
                if r.get("grasp_type") == g and isinstance(b, dict) and "spread_rad" in b:
                    barrett = b
                    break
        skills.append(learn_skill(demos, name, grasp_type=g, object_pose=pose,
                                  barrett=barrett, keep_demonstrations=keep_demos, **params))
    return skills


def _summary(skill) -> str:
    f, s = skill.fit, skill.stats
    return (f"{skill.object}: {s['demonstrations']} demos, {s['points']} points, "
            f"{s['states']} states, {s['iterations']} iterations, {s['seconds']:.2f} s; "
            f"DTW {f['dtw_mean_m'] * 100:.1f} cm, max to demos {f['max_nearest_m'] * 100:.1f} cm "
            f"(spread {f['demo_spread_m'] * 100:.1f} cm), length x{f['length_ratio']:.2f}")


def run(args: argparse.Namespace) -> int:
    from demograsp.learning.skill import SkillLibrary, learn_skill

    params = {"grid": args.grid, "reward": args.reward, "iterations": args.iterations,
              "quality_weight": args.quality_weight,
              "center": False if args.no_center else "dtw", "pin_goal": args.pin_goal,
              "seed": args.seed}
    if args.demos:
        if args.csv:
            raise DemograspError("give either DEMO.csv files or --demos, not both")
        if not (args.library or args.out):
            raise DemograspError("--demos needs --library DIR (or --out for a single object)")
        skills = skills_from_records(read_demos_json(args.demos), params, grasp=args.grasp,
                                     keep_demos=not args.no_demos)
        if args.out and len(skills) != 1:
            raise DemograspError(f"--out writes one skill but {args.demos} has "
                                 f"{len(skills)} objects; use --library")
    else:
        if not args.csv:
            raise DemograspError("give DEMO.csv files (with --object and --out) or --demos "
                                 "DEMOS.json --library DIR")
        if not args.object:
            raise DemograspError("--object NAME is required with DEMO.csv files")
        if not (args.out or args.library):
            raise DemograspError("--out skill.json (or --library DIR) is required")
        demos = [read_demo_csv(p) for p in args.csv]
        pose = parse_pose(args.object_pose) if args.object_pose else None
        skills = [learn_skill(demos, args.object, grasp_type=args.grasp, object_pose=pose,
                              keep_demonstrations=not args.no_demos, **params)]
    for sk in skills:
        print(_summary(sk))
    if args.out:
        skills[0].save(args.out)
        print(f"wrote {args.out}")
    if args.library:
        lib = SkillLibrary(args.library)
        for sk in skills:
            print(f"stored {lib.put(sk)}")
    return 0
