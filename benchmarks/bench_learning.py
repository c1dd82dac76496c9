"""Benchmark skill learning (issue 6): our SOM + Q-learning trajectory against the point-wise
mean, GMR (`gmr`) and the ProMP mean (`movement_primitives`), all in the same run, on real
motion-capture reaches (tests/data/dfki_hand_mocap, segmented by hand-to-object distance) and
on studio demonstrations (demograsp.synth.motion's planned palm paths for book, box, bottle,
from "start" to "stop" at 25 fps, plus 3 mm tracking noise).

Metrics per method: mean DTW distance to the demonstrations, maximum distance to the nearest
demonstration point, path length / mean demonstration length, end-point error to the mean
grasp point, wall time. Also: SOM + quality + 1000 Q iterations (no early stop) against
MiniSom's 2D SOM of about as many nodes on the same points, and sample-based Q-learning
through the Gymnasium env against the model-based sweep.

    python benchmarks/bench_learning.py [--quick] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from demograsp.learning.metrics import fit_report, resample_time  # noqa: E402
from demograsp.learning.reaches import mocap_reaches, minimum_jerk_reaches  # noqa: E402
from demograsp.learning.trajectory import learn_trajectory  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MOCAP = ROOT / "tests" / "data" / "dfki_hand_mocap" / "recording.tsv"


# ---------------------------------------------------------------- datasets
def studio_demos(obj: str, n: int = 10, seed: int = 0, fps: float = 25.0,
                 noise: float = 0.003) -> tuple[list[np.ndarray], str]:
    """Palm paths from "start" to "stop" of the studio's planned demonstrations (+ noise)."""
    rng = np.random.default_rng(seed)
    try:
        from demograsp import scene
        from demograsp.synth.motion import plan_timeline
    except ImportError:                               # studio not available: our own reaches
        kind = {"book": "curved", "box": "descending", "bottle": "ascending"}[obj]
        return minimum_jerk_reaches(kind, n, seed=seed), "minimum-jerk (studio missing)"
    spec = scene.OBJECTS[obj]
    pose = (spec.default_xy[0], spec.default_xy[1], 0.0, 0.0)
    tl = plan_timeline(obj, pose, n, rng)
    demos = []
    for r in tl.reaches:
        t = np.arange(r.start_word_s, r.stop_word_s, 1.0 / fps)
        p = tl.evaluate(t)["pos"]
        demos.append(p + rng.normal(0, noise, p.shape))
    return demos, "demograsp.synth.motion"


def datasets(quick: bool) -> dict[str, tuple[list[np.ndarray], str]]:
    reaches, _ = mocap_reaches(MOCAP)
    out = {"mocap-a": (reaches[:10], "DFKI Qualisys hand_top, reaches 1-10")}
    if not quick:
        out["mocap-b"] = (reaches[10:20], f"DFKI reaches 11-{min(len(reaches), 20)}")
    for obj in (("book",) if quick else ("book", "box", "bottle")):
        demos, src = studio_demos(obj, seed={"book": 1, "box": 2, "bottle": 3}[obj])
        out[f"studio-{obj}"] = (demos, src)
    return out


# ---------------------------------------------------------------- baselines
def common_length(demos: list[np.ndarray]) -> int:
    return int(round(np.mean([len(d) for d in demos])))


def pointwise_mean(demos):
    n = common_length(demos)
    return np.mean([resample_time(d, n) for d in demos], axis=0)


def gmr_mean(demos, n_components: int = 8, seed: int = 0):
    from gmr import GMM

    n = common_length(demos)
    X = np.concatenate([np.column_stack([np.linspace(0, 1, len(d)), d]) for d in demos])
    gmm = GMM(n_components=n_components, random_state=seed).from_samples(X)
    return gmm.predict(np.array([0]), np.linspace(0, 1, n)[:, None])


def promp_mean(demos, n_weights: int = 10):
    from movement_primitives.promp import ProMP

    n = common_length(demos)
    T = np.linspace(0, 1, n)
    Ys = np.stack([resample_time(d, n) for d in demos])
    Ts = np.tile(T, (len(demos), 1))
    pm = ProMP(n_dims=3, n_weights_per_dim=n_weights)
    pm.imitate(Ts, Ys)
    return pm.mean_trajectory(T)


METHODS = {
    "ours": lambda d: learn_trajectory(d).trajectory,
    "ours-pinned": lambda d: learn_trajectory(d, pin_goal=True).trajectory,
    "ours-near": lambda d: learn_trajectory(d, center="nearest").trajectory,
    "ours-raw": lambda d: learn_trajectory(d, center=False).trajectory,
    "mean": pointwise_mean,
    "gmr": gmr_mean,
    "promp": promp_mean,
}


def run_methods(demos):
    rows = {}
    for name, fn in METHODS.items():
        t0 = time.perf_counter()
        traj = fn(demos)
        wall = time.perf_counter() - t0
        rep = fit_report(traj, demos)
        rep["wall_s"] = wall
        rows[name] = rep
    return rows


# ---------------------------------------------------------------- speed
def speed(demos, repeats: int = 5) -> dict:
    """SOM + quality + 1000 Q iterations (no early stop) vs MiniSom on the same points."""
    from minisom import MiniSom

    from demograsp.learning.gridworld import GridWorld
    from demograsp.learning.qlearning import q_iteration
    from demograsp.learning.som import GridSOM3D

    pts = np.concatenate(demos)
    ours = []
    cpu = []
    parts = []
    for _ in range(repeats):
        c0 = time.process_time()
        t0 = time.perf_counter()
        som = GridSOM3D(18).fit(pts)
        t1 = time.perf_counter()
        world = GridWorld.from_som(som, demos)
        t2 = time.perf_counter()
        q = q_iteration(world, iterations=1000, tol=None)
        t3 = time.perf_counter()
        cpu.append(time.process_time() - c0)
        ours.append(t3 - t0)
        parts.append((t1 - t0, t2 - t1, t3 - t2))
    side = int(round(np.sqrt(len(som.nodes_))))
    mini = []
    mini_cpu = []
    presentations = som.epochs * len(pts)
    for _ in range(max(1, repeats // 2)):
        ms = MiniSom(side, side, 3, sigma=1.0, learning_rate=0.5, random_seed=0)
        c0 = time.process_time()
        t0 = time.perf_counter()
        ms.train(pts, presentations, random_order=True)
        mini.append(time.perf_counter() - t0)
        mini_cpu.append(time.process_time() - c0)
    med = float(np.median(ours))
    p = np.median(np.array(parts), axis=0)
    return {"points": int(len(pts)), "states": int(len(som.nodes_)), "q_iterations": q.iterations,
            "ours_s": med, "ours_cpu_s": float(np.median(cpu)), "som_s": float(p[0]),
            "quality_s": float(p[1]), "q_s": float(p[2]),
            "minisom_nodes": side * side, "minisom_presentations": presentations,
            "minisom_s": float(np.median(mini)), "minisom_cpu_s": float(np.median(mini_cpu)),
            "ratio_minisom_over_ours": float(np.median(mini)) / med}


def sampled_vs_model(demos, episodes: int) -> dict:
    """Sample-based Q-learning through the Gymnasium env vs the model-based sweep."""
    from demograsp.learning.gridworld import GridWorldEnv
    from demograsp.learning.qlearning import greedy_path, q_learning

    res = learn_trajectory(demos)
    world = res.world
    env = GridWorldEnv(world, random_start=False)

    def cost(path):
        return float(-sum(world.reward[s, np.flatnonzero(world.next_state[s] == s2)[0]]
                          for s, s2 in zip(path[:-1], path[1:])))

    t0 = time.perf_counter()
    sq = q_learning(env, episodes=episodes, alpha=1.0, epsilon=0.1, seed=0)
    wall = time.perf_counter() - t0
    try:
        path = greedy_path(world, sq.q)
        ratio = cost(path) / cost(res.path_states)
        reached = True
    except Exception:                                  # noqa: BLE001 - report, don't fail
        ratio, reached = float("nan"), False
    return {"episodes": episodes, "env_steps": sq.steps, "sampled_s": wall,
            "model_based_q_s": res.timings["q_s"], "model_iterations": res.q.iterations,
            "greedy_reaches_goal": reached, "path_return_ratio": ratio,
            "last100_goal_rate": float(sq.reached[-100:].mean())}


# ---------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer data sets, shorter runs")
    ap.add_argument("--json", metavar="OUT", help="write the results as JSON")
    args = ap.parse_args(argv)

    out: dict = {"datasets": {}, "criteria": {}}
    for name, (demos, src) in datasets(args.quick).items():
        rows = run_methods(demos)
        out["datasets"][name] = {"source": src, "demonstrations": len(demos),
                                 "points": int(sum(len(d) for d in demos)), "methods": rows}
        o, pm = rows["ours"], rows["promp"]
        out["criteria"][name] = {
            "within_spread": o["max_nearest_m"] <= o["demo_spread_m"],
            "dtw_le_promp": o["dtw_mean_m"] <= pm["dtw_mean_m"],
            "length_le_mean_demo": o["length_ratio"] <= 1.0,
        }
        print(f"\n== {name}: {len(demos)} demos, {out['datasets'][name]['points']} points "
              f"({src}); spread {o['demo_spread_m'] * 100:.2f} cm")
        print(f"{'method':10s} {'DTW cm':>8s} {'maxNN cm':>9s} {'len ratio':>9s} "
              f"{'end cm':>7s} {'wall s':>7s}")
        for m, r in rows.items():
            print(f"{m:10s} {r['dtw_mean_m'] * 100:8.2f} {r['max_nearest_m'] * 100:9.2f} "
                  f"{r['length_ratio']:9.3f} {r['end_error_m'] * 100:7.2f} {r['wall_s']:7.3f}")
        print("criteria:", out["criteria"][name])

    reaches, _ = mocap_reaches(MOCAP)
    sp = speed(reaches[:10], repeats=3 if args.quick else 7)
    out["speed"] = sp
    print(f"\n== speed ({sp['points']} points, {sp['states']} states, {sp['q_iterations']} Q "
          f"iterations, one core)")
    print(f"ours SOM+quality+Q {sp['ours_s']:.3f} s wall, {sp['ours_cpu_s']:.3f} s CPU "
          f"(SOM {sp['som_s']:.3f}, quality {sp['quality_s']:.3f}, Q {sp['q_s']:.3f}); "
          f"MiniSom {int(np.sqrt(sp['minisom_nodes']))}^2 "
          f"SOM alone, {sp['minisom_presentations']} presentations: {sp['minisom_s']:.3f} s "
          f"({sp['minisom_cpu_s']:.3f} s CPU); "
          f"ratio MiniSom/ours {sp['ratio_minisom_over_ours']:.1f}")
    sq = sampled_vs_model(reaches[:10], episodes=200 if args.quick else 1000)
    out["sampled_q"] = sq
    print(f"\n== sample-based Q-learning through the env: {sq['episodes']} episodes, "
          f"{sq['env_steps']} steps, {sq['sampled_s']:.2f} s; model-based sweep "
          f"{sq['model_based_q_s']:.3f} s ({sq['model_iterations']} iterations); greedy path "
          f"reaches goal: {sq['greedy_reaches_goal']}, return ratio {sq['path_return_ratio']:.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
