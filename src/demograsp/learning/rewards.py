"""Pluggable movement costs and the state-quality reward shaping of the grid world.

Paper §IV-C: "only the reward function is modified to get different results" — it can
optimise path length or time, or exclude impossible arm movements by inverse kinematics.
Here a *cost* function gives the cost of each of the 6 moves from each state,
`cost(nodes (n, 3), neighbours (n, 6), cell) -> (n, 6)`, in units of one untrained grid
cell; `shaped_reward` combines it with the quality of the state moved into, so that moves
through crowded (high-quality, many trajectories) states are cheap:

    R(s, a, s') = -cost(s, a) * exp(quality_weight * (1 - quality(s')))

(multiplicative, so that the ratio between the cost of a crowded and of a sparse state grows
with the weight — an additive bonus could make loops pay and Q diverge).

Reachability is not a cost but a mask: `reachable_mask` asks a robot-supplied callable
`reachable(points_robot (N, 3)) -> bool (N,)` which trained node positions the arm can reach;
the grid world blocks moves into the others.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from demograsp.errors import DemograspError

CostFn = Callable[[np.ndarray, np.ndarray, float], np.ndarray]
Reachable = Callable[[np.ndarray], np.ndarray]


def length_cost(nodes: np.ndarray, neighbours: np.ndarray, cell: float) -> np.ndarray:
    """Path length: distance between the trained positions of the two nodes, in cells."""
    d = np.linalg.norm(nodes[np.where(neighbours >= 0, neighbours, 0)] - nodes[:, None, :],
                       axis=2)
    return np.where(neighbours >= 0, d / cell, np.inf)


def time_cost(nodes: np.ndarray, neighbours: np.ndarray, cell: float) -> np.ndarray:
    """Time: every move is one step, whatever its length."""
    return np.where(neighbours >= 0, 1.0, np.inf)


COSTS: dict[str, CostFn] = {"length": length_cost, "time": time_cost}


def get_cost(name_or_fn: str | CostFn) -> CostFn:
    """A cost function by name ("length", "time") or the callable itself."""
    if callable(name_or_fn):
        return name_or_fn
    try:
        return COSTS[name_or_fn]
    except KeyError:
        raise DemograspError(f"unknown reward {name_or_fn!r}; known: "
                             f"{', '.join(list(COSTS) + ['reach'])}") from None


def shaped_reward(cost: np.ndarray, quality_next: np.ndarray,
                  quality_weight: float) -> np.ndarray:
    """-cost scaled up where the next state has low quality (see module docstring)."""
    return -cost * np.exp(quality_weight * (1.0 - quality_next))


def reachable_mask(reachable: Reachable, points: np.ndarray) -> np.ndarray:
    """Call the robot's reachability test on node positions and check what it returns."""
    mask = np.asarray(reachable(np.asarray(points, float)))
    if mask.shape != (len(points),):
        raise DemograspError(f"reachable() returned shape {mask.shape}, expected "
                             f"({len(points)},)")
    return mask.astype(bool)


def robot_reachable() -> Reachable:
    """The robot stage's reachability test (`demograsp.robot.arm.reachable`), imported lazily."""
    import importlib

    try:       # import_module, not `from demograsp.robot import arm`: honours sys.modules
        arm = importlib.import_module("demograsp.robot.arm")
    except ImportError as exc:
        raise DemograspError(f"--reward reach needs the robot stage (demograsp.robot.arm), "
                             f"which is not available ({exc})") from None
    fn = getattr(arm, "reachable", None)
    if not callable(fn):
        raise DemograspError("--reward reach needs demograsp.robot.arm.reachable(points) -> "
                             "bool array; the robot module does not define it")
    return fn
