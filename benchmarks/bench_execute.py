"""Benchmark: learned grasp skills executed by the simulated PA10-6C + BH8 (issue 7).

For each object (bottle, box, book) a skill is learned from 10 demonstrations (by default the
learner's studio-like minimum-jerk reaches, `demograsp.learning.reaches`; with `--skills DIR`
the skill JSONs in DIR, e.g. learned from `demograsp synth` recordings). Each skill runs on N
object poses moved uniformly within +-10 cm in x and y and +-30 deg yaw (seeded), twice:
object-relative (trajectory_object re-targeted to the new pose) and replayed in absolute robot
coordinates (the recorded trajectory, planned for the recorded pose). Reports success rate,
lift, IK failures and wall time per trial; a MuJoCo step-rate anchor is measured in the same
run so timings can be compared across loaded machines.

    python benchmarks/bench_execute.py [--quick] [--trials 20] [--skills DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from demograsp import scene  # noqa: E402
from demograsp.io import write_json  # noqa: E402
from demograsp.robot.arm import load_model  # noqa: E402
from demograsp.robot.execute import execute, read_skill  # noqa: E402

KIND = {"bottle": "ascending", "box": "descending", "book": "curved"}


def learned_skill(obj: str, seed: int) -> dict:
    """A skill learned (SOM + Q-learning) from 10 studio-like reaches to the object."""
    from demograsp.learning.reaches import minimum_jerk_reaches
    from demograsp.learning.skill import learn_skill

    spec = scene.OBJECTS[obj]
    demos = minimum_jerk_reaches(KIND[obj], 10, goal=(*spec.default_xy, spec.grasp_height),
                                 seed=seed)
    pose = {"x": spec.default_xy[0], "y": spec.default_xy[1], "z": 0.0, "yaw": 0.0}
    return learn_skill(demos, obj, object_pose=pose, keep_demonstrations=False).to_dict()


def studio_skill(obj: str, seed: int, work: Path, demos: int = 10) -> tuple[dict, dict]:
    """A skill learned from a studio recording (`demograsp synth`): the rendered recording's
    ground-truth palm path from each reach's start to its grasp, the object's true pose.
    Returns (skill dict, info)."""
    from demograsp.io import read_csv
    from demograsp.learning.skill import learn_skill
    from demograsp.synth.studio import render_recording

    rec = work / f"studio_{obj}_{seed}"
    t0 = time.perf_counter()
    if not (rec / "truth" / "demos.csv").is_file():
        render_recording(rec, object=obj, demos=demos, seed=seed, size=(320, 240),
                         progress=False)
    synth_s = time.perf_counter() - t0
    fr = read_csv(rec / "truth" / "frames.csv", ("t", "x", "y", "z"))
    dm = read_csv(rec / "truth" / "demos.csv", ("reach_start_s", "grasp_s", "object"))
    ob = read_csv(rec / "truth" / "objects.csv", ("object", "x", "y", "z", "yaw"))
    k = list(ob["object"]).index(obj)
    pose = {c: float(ob[c][k]) for c in ("x", "y", "z", "yaw")}
    xyz = np.stack([fr["x"], fr["y"], fr["z"]], axis=1)
    paths = [xyz[(fr["t"] >= a) & (fr["t"] <= b)] for a, b, o in
             zip(dm["reach_start_s"], dm["grasp_s"], dm["object"]) if o == obj]
    skill = learn_skill([p for p in paths if len(p) > 5], obj, object_pose=pose,
                        keep_demonstrations=False).to_dict()
    return skill, {"recording": str(rec), "demos": len(paths), "synth_s": synth_s}


def anchor_steps_per_s(seconds: float = 1.0) -> float:
    """MuJoCo steps/s of the arm + hand + bottle scene, idle controls (the timing anchor)."""
    m = load_model(("bottle",))
    d = mujoco.MjData(m)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            mujoco.mj_step(m, d)
        n += 200
    return n / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 poses per object")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--skills", type=Path, help="folder with <object>.json skills")
    ap.add_argument("--objects", default="bottle,box,book")
    ap.add_argument("--studio", action="store_true",
                    help="learn from studio recordings (demograsp synth, truth palm paths)")
    ap.add_argument("--work", type=Path, default=Path("bench-out/execute"),
                    help="folder for the studio recordings (kept for reuse)")
    ap.add_argument("--noise", default="0.003,1.0", metavar="SXY,SYAW_DEG",
                    help="perception noise: the object stands off its perceived pose by "
                         "N(0, SXY) m and N(0, SYAW) deg (default 0.003,1.0)")
    ap.add_argument("--no-centering", action="store_true",
                    help="turn off the tactile centring of the final approach")
    ap.add_argument("--modes", default="object-relative,absolute")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    n = 5 if args.quick else args.trials
    noise = tuple(float(v) for v in args.noise.split(","))
    modes = [m for m in (("object-relative", True), ("absolute", False))
             if m[0] in args.modes.split(",")]
    anchor = anchor_steps_per_s()
    rows, details = [], {}
    for oi, obj in enumerate(args.objects.split(",")):
        t0 = time.perf_counter()
        if args.skills is not None:
            skill = read_skill(args.skills / f"{obj}.json")
            source = str(args.skills / f"{obj}.json")
        elif args.studio:
            d, info = studio_skill(obj, args.seed + oi, args.work)
            write_json(args.work / f"skill_{obj}.json", d)
            skill = read_skill(d)
            source = f"learned from {info['demos']} studio demonstrations ({info['recording']})"
        else:
            skill = read_skill(learned_skill(obj, args.seed + oi))
            source = "learned from 10 minimum-jerk studio-like reaches"
        learn_s = time.perf_counter() - t0
        rng = np.random.default_rng(args.seed * 100 + oi)
        poses = np.tile(skill.object_pose, (n, 1))
        poses[:, :2] += rng.uniform(-0.10, 0.10, (n, 2))
        poses[:, 3] += rng.uniform(-np.pi / 6, np.pi / 6, n)
        seeds = rng.integers(2 ** 31, size=n)
        for mode, retarget in modes:
            res = [execute(skill, p, seed=int(sd), retarget=retarget, perception_noise=noise,
                           centering=not args.no_centering) for p, sd in zip(poses, seeds)]
            row = {"object": obj, "mode": mode, "trials": n,
                   "success_rate": float(np.mean([r.success for r in res])),
                   "lift_m": float(np.mean([r.lift_m for r in res])),
                   "ik_failures": float(np.mean([r.ik_failures for r in res])),
                   "ik_points": float(np.mean([r.ik_points for r in res])),
                   "wall_s_per_trial": float(np.mean([r.wall_time_s for r in res])),
                   "sim_s_per_trial": float(np.mean([r.sim_time_s for r in res])),
                   "learn_s": learn_s, "skill": source}
            rows.append(row)
            details[f"{obj}/{mode}"] = [dict(r.to_dict(), pose=p.tolist())
                                        for r, p in zip(res, poses)]
            print(f"  {obj:6s} {mode:15s} {row['success_rate']:.2f}", file=sys.stderr)
    hdr = (f"{'object':7s} {'mode':16s} {'trials':>6s} {'success':>8s} {'lift m':>7s} "
           f"{'IK fail':>8s} {'s/trial':>8s} {'sim s':>6s}")
    print(f"anchor: MuJoCo arm+hand scene {anchor:.0f} steps/s "
          f"({anchor * 0.002:.1f}x real time at 2 ms)")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r['object']:7s} {r['mode']:16s} {r['trials']:6d} {r['success_rate']:8.2f} "
              f"{r['lift_m']:7.3f} {r['ik_failures']:5.1f}/{r['ik_points']:<3.0f}"
              f"{r['wall_s_per_trial']:7.2f} {r['sim_s_per_trial']:6.1f}")
    rel = [r for r in rows if r["mode"] == "object-relative"]
    ab = [r for r in rows if r["mode"] == "absolute"]
    tot_rel = float(np.mean([r["success_rate"] for r in rel])) if rel else float("nan")
    tot_abs = float(np.mean([r["success_rate"] for r in ab])) if ab else float("nan")
    print(f"perception noise {noise[0] * 1000:.1f} mm / {noise[1]:.1f} deg, tactile centring "
          f"{'off' if args.no_centering else 'on'}")
    print(f"overall: object-relative {tot_rel:.3f}, absolute replay {tot_abs:.3f}")
    if args.json:
        write_json(args.json, {"anchor_steps_per_s": anchor, "rows": rows,
                               "noise": noise, "centering": not args.no_centering,
                               "overall": {"object-relative": tot_rel, "absolute": tot_abs},
                               "trials": details})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
