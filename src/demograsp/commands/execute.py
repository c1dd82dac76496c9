"""`demograsp execute SKILL.json`: run a grasp skill on the simulated PA10-6C + Barrett BH8.

Prints one line per trial and the success rate; `--json OUT` writes `trials` (each with
`success`, `lift_m`, ...) and `success_rate` (SPEC Interfaces).
"""

from __future__ import annotations

import argparse

import numpy as np


def _floats(text: str, n: tuple[int, ...], what: str) -> list[float]:
    from demograsp.errors import DemograspError

    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise DemograspError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if len(vals) not in n:
        raise DemograspError(f"{what} needs {' or '.join(map(str, n))} numbers, got {text!r}")
    return vals


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "execute", help="run a grasp skill on the simulated PA10-6C + Barrett hand",
        description="Run a skill JSON on the simulated robot: re-target to the object pose, "
                    "pre-shape, follow with IK, close, lift 10 cm, hold 2 s.")
    p.add_argument("skill", help="skill JSON (demograsp learn --out)")
    p.add_argument("--object-pose", metavar="X,Y,Z,YAW",
                   help="where the object stands now (robot frame, m, yaw in rad; X,Y,YAW "
                        "also accepted); default: the skill's own pose")
    p.add_argument("--trials", type=int, default=1, help="number of trials (default 1)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed: each trial gets a Generator from it (perception noise, pose)")
    p.add_argument("--randomize", metavar="DXY,DYAW_DEG", default=None,
                   help="move the object per trial uniformly within +-DXY m and +-DYAW deg "
                        "(e.g. 0.10,30)")
    p.add_argument("--absolute", action="store_true",
                   help="replay the absolute robot-frame trajectory (no re-targeting)")
    p.add_argument("--json", metavar="OUT", help="write the results as JSON")
    p.add_argument("--video", metavar="OUT.mp4", help="video of the first trial")
    p.add_argument("--frame", metavar="OUT.png", help="PNG of the first trial, 0.5 s into the hold")
    p.add_argument("--camera", default="overview", choices=("overview", "side"),
                   help="camera for --video / --frame")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from demograsp.errors import DemograspError
    from demograsp.io import write_json
    from demograsp.robot.execute import _pose4, execute, read_skill

    sk = read_skill(args.skill)
    base = sk.object_pose if args.object_pose is None else _pose4(
        _floats(args.object_pose, (3, 4), "--object-pose"), "--object-pose")
    if args.trials < 1:
        raise DemograspError("--trials must be >= 1")
    spread = None
    if args.randomize:
        dxy, dyaw = _floats(args.randomize, (2,), "--randomize")
        spread = (dxy, np.deg2rad(dyaw))
    seeds = np.random.SeedSequence(args.seed).spawn(args.trials) if args.seed is not None \
        else [None] * args.trials
    trials = []
    for i in range(args.trials):
        pose = base.copy()
        tseed = None
        if seeds[i] is not None:
            rng = np.random.default_rng(seeds[i])
            tseed = int(rng.integers(2 ** 31))
            if spread is not None:
                pose[:2] += rng.uniform(-spread[0], spread[0], 2)
                pose[3] += rng.uniform(-spread[1], spread[1])
        elif spread is not None:
            raise DemograspError("--randomize needs --seed")
        r = execute(sk,
                    pose, seed=tseed, retarget=not args.absolute,
                    video=args.video if i == 0 else None,
                    frame_png=args.frame if i == 0 else None, camera=args.camera)
        d = r.to_dict()
        d["trial"] = i
        d["requested_pose"] = pose.tolist()
        trials.append(d)
        print(f"trial {i}: {'success' if r.success else 'FAIL   '}  lift {r.lift_m:+.3f} m  "
              f"ik_failures {r.ik_failures}/{r.ik_points}  contacts {len(r.contacts)}  "
              f"pose ({pose[0]:.3f}, {pose[1]:.3f}, {np.rad2deg(pose[3]):+.1f} deg)  "
              f"{r.wall_time_s:.1f} s  {r.reason}")
    rate = float(np.mean([t["success"] for t in trials]))
    print(f"success rate {rate:.2f} ({sum(t['success'] for t in trials)}/{len(trials)}) "
          f"{sk.object} {sk.grasp_type}")
    if args.json:
        write_json(args.json, {"skill": str(args.skill), "object": sk.object,
                               "grasp_type": sk.grasp_type, "retarget": not args.absolute,
                               "trials": trials, "success_rate": rate})
    return 0
