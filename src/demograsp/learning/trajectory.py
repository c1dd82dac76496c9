"""From demonstrations to the intended trajectory: SOM -> state quality -> Q -> greedy path.

Paper §IV-C/§V: one 3D SOM per object trained on all demonstration points; its nodes become
the RL states with a quality from their crowding; the model-based Q update (1000 iterations)
gives a policy whose greedy path from the start region to the grasp point, mapped to the
trained node positions, is the learned trajectory. Here that path, from the demonstrations'
mean start to the grasp point (their mean end), is smoothed (a Gaussian along arc length, end
points held), timed like the demonstrations, and then centred on them (default "dtw": a few
rounds of DTW barycentre averaging started from the Q path, which keeps the route the agent
chose but moves it to the middle of the demonstrations and gives it their timing).
Benchmarks (benchmarks/bench_learning.py): the raw Q path is 5-10 % farther (DTW) from the
demonstrations than their point-wise mean; centred, it is as close or closer.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from demograsp.errors import DemograspError
from demograsp.learning.gridworld import GridWorld
from demograsp.learning.metrics import resample_arclength
from demograsp.learning.qlearning import QResult, greedy_path, q_iteration
from demograsp.learning.rewards import CostFn, Reachable, reachable_mask, robot_reachable
from demograsp.learning.som import GridSOM3D


@dataclass
class LearningResult:
    """What learning produced: the trajectory and everything the figures and stats need."""

    trajectory: np.ndarray              # (N, 3) learned trajectory (metres, demos' frame)
    path_states: np.ndarray             # greedy path through the grid (state indices)
    path_nodes: np.ndarray              # (k, 3) trained positions of those states (unsmoothed)
    som: GridSOM3D
    world: GridWorld
    q: QResult
    quality: np.ndarray                 # (n_states,)
    start_point: np.ndarray
    goal_point: np.ndarray
    stats: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)


def smooth_path(points: np.ndarray, sigma: float, n_out: int) -> np.ndarray:
    """Gaussian smoothing along arc length (width `sigma` metres), ends fixed, resampled."""
    from scipy.ndimage import gaussian_filter1d

    p = np.asarray(points, float)
    if len(p) < 2:
        return np.repeat(p[:1], n_out, axis=0)
    total = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    m = int(np.clip(total / max(sigma, 1e-6) * 8, 32, 2000))
    dense = resample_arclength(p, m)
    if sigma > 0 and total > 0:
        line = np.linspace(dense[0], dense[-1], m)
        r = dense - line                      # zero at both ends
        # odd reflection about both ends keeps the ends at zero after filtering
        padded = np.concatenate([-r[1:][::-1], r, -r[:-1][::-1]])
        sm = gaussian_filter1d(padded, sigma / (total / (m - 1)), axis=0, mode="nearest")
        dense = line + sm[m - 1:2 * m - 1]
    return resample_arclength(dense, n_out)


def progress_profile(demos: list[np.ndarray], n: int) -> np.ndarray:
    """Mean fraction of path length covered at n evenly spaced normalised times (0 ... 1).

    Used to time the learned path like the demonstrations (slow start and end of a human
    reach) instead of at constant speed.
    """
    fr = []
    for d in demos:
        seg = np.linalg.norm(np.diff(d, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        if s[-1] <= 0:
            continue
        fr.append(np.interp(np.linspace(0, 1, n), np.linspace(0, 1, len(d)), s / s[-1]))
    if not fr:
        return np.linspace(0.0, 1.0, n)
    prof = np.maximum.accumulate(np.mean(fr, axis=0))
    return (prof - prof[0]) / max(prof[-1] - prof[0], 1e-12)


def retime(path: np.ndarray, profile: np.ndarray) -> np.ndarray:
    """Points of a polyline at the given arc-length fractions (profile in [0, 1])."""
    dense = resample_arclength(path, max(len(path), 4 * len(profile)))
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = profile * s[-1]
    return np.stack([np.interp(u, s, dense[:, d]) for d in range(3)], axis=1)


def center_on_demos(path: np.ndarray, demos: list[np.ndarray], radius: float,
                    iterations: int = 3) -> np.ndarray:
    """Move each path point to the mean of each demonstration's nearest point (within radius).

    A cross-sectional centring in the spirit of principal curves: the Q path chooses the route
    through the crowded states, this puts it in the middle of the demonstrations passing
    there. Demonstrations farther than `radius` from a point (another route) do not pull it;
    the two ends stay where they are.
    """
    from scipy.spatial import cKDTree

    trees = [cKDTree(d) for d in demos]
    p = np.asarray(path, float).copy()
    for _ in range(int(iterations)):
        acc = np.zeros_like(p)
        cnt = np.zeros(len(p))
        for d, tree in zip(demos, trees):
            dist, idx = tree.query(p)
            ok = dist <= radius
            acc[ok] += d[idx[ok]]
            cnt[ok] += 1
        new = np.where(cnt[:, None] > 0, acc / np.maximum(cnt, 1)[:, None], p)
        new[0], new[-1] = path[0], path[-1]
        p = new
    return p


def center_dtw(path: np.ndarray, demos: list[np.ndarray], iterations: int = 4,
               smooth_samples: float = 4.0, goal: np.ndarray | None = None) -> np.ndarray:
    """Move each path point to the mean of the demonstration points DTW aligns with it.

    DTW barycentre averaging (Petitjean et al. 2011) started from the Q path: unlike nearest
    points, the alignment keeps the order along the movement, so a path point is pulled only
    by the part of each demonstration at the same stage of the reach, and the points end up
    timed like the demonstrations. Each iteration is followed by a Gaussian of
    `smooth_samples` samples (the averages jitter where alignments switch); with `goal` the
    last point is pulled onto it by a correction that fades in toward the end (u^3 ramp).
    """
    from scipy.ndimage import gaussian_filter1d

    from demograsp.learning.metrics import dtw_paths

    p = np.asarray(path, float).copy()
    ramp = np.linspace(0.0, 1.0, len(p))[:, None] ** 3
    for _ in range(int(iterations)):
        acc = np.zeros_like(p)
        cnt = np.zeros(len(p))
        for d, ij in zip(demos, dtw_paths(p, demos)):
            np.add.at(acc, ij[:, 0], d[ij[:, 1]])
            np.add.at(cnt, ij[:, 0], 1.0)
        p = acc / np.maximum(cnt, 1.0)[:, None]
        if smooth_samples > 0:
            p = gaussian_filter1d(p, smooth_samples, axis=0, mode="reflect")
        if goal is not None:
            p = p + ramp * (np.asarray(goal, float) - p[-1])
    return p


def learn_trajectory(demos: list[np.ndarray], *, grid: int | tuple[int, int, int] = 18,
                     reward: str | CostFn = "length", quality_weight: float = 3.0,
                     quality_smoothing: int = 0, quality_power: float = 1.0,
                     reachable: Reachable | None = None, iterations: int = 1000,
                     gamma: float = 1.0, slip: float = 0.0, tol: float | None = 0.0,
                     smooth: float | None = None, n_points: int | None = None,
                     timing: str = "demos", center: bool | str = "dtw",
                     center_radius: float | None = None, pin_goal: bool = False,
                     goal_point: np.ndarray | None = None, seed: int | None = 0,
                     som_params: dict | None = None) -> LearningResult:
    """Learn the intended trajectory from demonstrations (list of (n_i, 3) arrays, metres).

    reward: "length" (default), "time", "reach" (length + the robot's reachability mask from
    `demograsp.robot.arm.reachable`), or a cost callable (see `rewards.py`); `reachable` adds a
    reachability mask to any reward. smooth: Gaussian width in metres (default 1.5 cells).
    n_points: samples of the output (default: the demonstrations' mean sample count).
    center: move the smoothed path to the middle of the demonstrations: "dtw" (default; the
    mean of the points each demonstration aligns with it, see `center_dtw`), "nearest" (mean
    of each demonstration's nearest point within `center_radius`, default 4 cells, see
    `center_on_demos`) or False (the paper's path as it is). pin_goal: with "dtw", pull the end onto
    the grasp point exactly; by default it ends where the DTW-aligned demonstrations end (a
    few mm to ~1 cm from the mean end point, and closer to the demonstrations overall).
    timing (center "nearest" or False): "demos" samples the path at the demonstrations' mean
    progress profile (equal time steps, human-like speed); "arclength" evenly along its length.
    goal_point: the grasp point (default: the demonstrations' mean end point).
    """
    demos = [np.asarray(d, float) for d in demos]
    if not demos:
        raise DemograspError("no demonstrations to learn from")
    for k, d in enumerate(demos):
        if d.ndim != 2 or d.shape[1] != 3 or len(d) < 2:
            raise DemograspError(f"demonstration {k} must be an (n >= 2, 3) array, "
                                 f"got {d.shape}")
        if not np.all(np.isfinite(d)):
            raise DemograspError(f"demonstration {k} contains NaN or infinite values")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    points = np.concatenate(demos)
    som = GridSOM3D(grid, seed=seed, **(som_params or {})).fit(points)
    t1 = time.perf_counter()
    timings["som_s"] = t1 - t0

    cost = reward
    if reward == "reach":
        cost = "length"
        reachable = reachable or robot_reachable()
    world = GridWorld.from_som(som, demos, cost=cost, quality_weight=quality_weight,
                               quality_smoothing=quality_smoothing, quality_power=quality_power,
                               reachable=reachable, goal_point=goal_point)
    t2 = time.perf_counter()
    timings["quality_s"] = t2 - t1

    qres = q_iteration(world, iterations=iterations, gamma=gamma, slip=slip, tol=tol)
    t3 = time.perf_counter()
    timings["q_s"] = t3 - t2

    states = greedy_path(world, qres.q)
    nodes = world.nodes[states]
    start_point = np.mean([d[0] for d in demos], axis=0)
    goal = np.mean([d[-1] for d in demos], axis=0) if goal_point is None else np.asarray(
        goal_point, float)
    # pin the ends: the path runs from the demonstrations' mean start to the grasp point
    path = np.concatenate([start_point[None], nodes[1:-1], goal[None]]) if len(nodes) > 2 \
        else np.stack([start_point, goal])
    sigma = 1.5 * world.cell if smooth is None else float(smooth)
    n_out = int(n_points or max(int(round(np.mean([len(d) for d in demos]))), 2))
    traj = smooth_path(path, sigma, max(n_out, 200))
    radius = 4.0 * world.cell if center_radius is None else float(center_radius)
    if timing not in ("demos", "arclength"):
        raise DemograspError(f"timing must be 'demos' or 'arclength', got {timing!r}")
    q_path = retime(traj, progress_profile(demos, n_out))
    reach_fallback = False
    if center == "dtw":
        # start from the path timed like the demonstrations; DBA then refines the timing
        traj = center_dtw(q_path, demos, goal=goal if pin_goal else None)
        if reachable is not None and not reachable_mask(reachable, traj).all():
            # centring left the reachable states: keep the Q path through allowed states
            traj, reach_fallback = q_path, True
    else:
        if center in (True, "nearest"):
            traj = smooth_path(center_on_demos(traj, demos, radius), sigma / 1.5,
                               max(n_out, 200))
        elif center not in (False, None, "none"):
            raise DemograspError(f"center must be 'dtw', 'nearest' or False, got {center!r}")
        traj = (retime(traj, progress_profile(demos, n_out)) if timing == "demos"
                else resample_arclength(traj, n_out))
    t4 = time.perf_counter()
    timings["path_s"] = t4 - t3
    timings["total_s"] = t4 - t0

    stats = {
        "demonstrations": len(demos),
        "points": int(len(points)),
        "states": int(world.n_states),
        "grid_shape": list(som.shape_),
        "iterations": int(qres.iterations),
        "converged": bool(qres.converged),
        "seconds": float(timings["total_s"]),
        "path_states": int(len(states)),
        "quality_on_path_mean": float(np.mean(world.quality[states])),
        "quality_mean": float(np.mean(world.quality)),
        "allowed_states": int(world.allowed.sum()),
        "reach_fallback": reach_fallback,
    }
    params = {"grid": list(grid) if isinstance(grid, (tuple, list)) else int(grid),
              "reward": reward if isinstance(reward, str)
              else getattr(reward, "__name__", "custom"),
              "quality_weight": quality_weight,
              "quality_smoothing": quality_smoothing, "quality_power": quality_power,
              "iterations": iterations, "gamma": gamma,
              "slip": slip, "smooth": sigma, "n_points": n_out, "timing": timing, "center": center,
              "center_radius": radius, "pin_goal": pin_goal, "seed": seed,
              "som_params": dict(som_params or {})}
    return LearningResult(trajectory=traj, path_states=states, path_nodes=nodes, som=som,
                          world=world, q=qres, quality=world.quality, start_point=start_point,
                          goal_point=goal, stats=stats, timings=timings, params=params)
