"""The grid world of the RL agent: SOM nodes as states, state quality, rewards, a Gymnasium Env.

Paper §IV-C: each node of the 3D SOM is one state; moves go to one of the six grid
neighbours; the quality of a state is high where the trained nodes are crowded (small distances
to their neighbours), i.e. where many demonstrations pass. The start region is given by the
demonstrations' first points and the goal (the grasp point) by their mean last point.

`GridWorld` holds the tabular model (next state and reward of every (state, action)) that the
model-based Q update in `qlearning.py` sweeps at once; `GridWorldEnv` wraps the same model as a
`gymnasium.Env` (Discrete observation and action spaces) so any RL algorithm can be plugged in.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from demograsp.errors import DemograspError
from demograsp.learning.rewards import (CostFn, Reachable, get_cost, reachable_mask,
                                        shaped_reward)
from demograsp.learning.som import MOVES, GridSOM3D

ACTION_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")


def state_quality(som: GridSOM3D, smoothing: int = 0, power: float = 1.0) -> np.ndarray:
    """Quality in [0, 1] of each node from 1 - (mean distance to its neighbours) / (initial cell).

    An untouched node keeps its neighbour distance (quality 0); a node pulled together with its
    neighbours into a bundle of trajectories gets quality toward 1; stretched nodes clip to 0.
    `smoothing` passes average each node's value with its grid neighbours' (so the middle of a
    bundle scores above its rim); the result is rescaled to a maximum of 1 and raised to `power`.
    """
    d = som.mean_neighbour_distance()
    q = np.clip(1.0 - d / float(np.mean(som.cell_)), 0.0, 1.0)
    nb = som.neighbours_
    valid = nb >= 0
    for _ in range(int(smoothing)):
        tot = q + np.where(valid, q[np.where(valid, nb, 0)], 0.0).sum(axis=1)
        q = tot / (1.0 + valid.sum(axis=1))
    if smoothing and q.max() > 0:
        q = q / q.max()
    return q ** power if power != 1.0 else q


@dataclass
class GridWorld:
    """Tabular model: `next_state[s, a]`, `reward[s, a]`, terminal `goal`, `start_states`."""

    nodes: np.ndarray            # (n, 3) trained node positions (metres)
    neighbours: np.ndarray       # (n, 6) neighbour along each move, -1 off the grid
    quality: np.ndarray          # (n,) in [0, 1]
    allowed: np.ndarray          # (n,) bool: states the agent may enter (reachability)
    next_state: np.ndarray       # (n, 6) int: blocked moves stay in place
    reward: np.ndarray           # (n, 6) float
    start: int                   # the start state (nearest the demonstrations' mean start)
    start_states: np.ndarray     # the start region (nearest node of each demonstration start)
    goal: int                    # the grasp point's state
    cell: float                  # initial grid spacing (metres)
    blocked_penalty: float = 0.0
    goal_reward: float = 0.0

    @property
    def n_states(self) -> int:
        return len(self.nodes)

    @classmethod
    def from_som(cls, som: GridSOM3D, demos: list[np.ndarray], *,
                 cost: str | CostFn = "length", quality_weight: float = 3.0,
                 quality_smoothing: int = 0, quality_power: float = 1.0,
                 goal_reward: float = 100.0, reachable: Reachable | None = None,
                 goal_point: np.ndarray | None = None,
                 start_point: np.ndarray | None = None) -> "GridWorld":
        """Build states, quality and rewards from a trained SOM and its demonstrations."""
        nodes = som.nodes_
        nb = som.neighbours_
        cell = float(np.mean(som.cell_))
        quality = state_quality(som, quality_smoothing, quality_power)
        allowed = np.ones(len(nodes), bool)
        if reachable is not None:
            allowed = reachable_mask(reachable, nodes)
        starts = np.array([d[0] for d in demos])
        ends = np.array([d[-1] for d in demos])
        start_point = starts.mean(axis=0) if start_point is None else np.asarray(start_point)
        goal_point = ends.mean(axis=0) if goal_point is None else np.asarray(goal_point)
        cand = np.flatnonzero(allowed)
        if len(cand) == 0:
            raise DemograspError("no grid state is reachable by the robot")
        sub = nodes[cand]
        start = int(cand[np.argmin(np.linalg.norm(sub - start_point, axis=1))])
        goal = int(cand[np.argmin(np.linalg.norm(sub - goal_point, axis=1))])
        start_states = np.unique(
            cand[np.argmin(np.linalg.norm(sub[None] - starts[:, None], axis=2), axis=1)])
        start_states = start_states[start_states != goal]
        if start == goal:
            raise DemograspError("the demonstrations' start and end fall on the same grid "
                                 "state; use a finer grid")

        c = np.asarray(get_cost(cost)(nodes, nb, cell), float)
        if c.shape != nb.shape:
            raise DemograspError(f"cost function returned shape {c.shape}, expected {nb.shape}")
        ok = (nb >= 0) & allowed[np.where(nb >= 0, nb, 0)] & np.isfinite(c)
        nxt = np.where(ok, nb, np.arange(len(nodes))[:, None])
        r = shaped_reward(np.where(ok, c, 0.0), quality[nxt], quality_weight)
        # a blocked move wastes a step at the worst cost seen, so it is never preferred
        penalty = float(np.max(-r[ok])) if ok.any() else 1.0
        r = np.where(ok, r, -penalty)
        # entering the goal pays `goal_reward`: every path ends with exactly one such move, so
        # with gamma = 1 the best path is unchanged, but sample-based learners find it sooner
        r = np.where(ok & (nxt == goal) & (np.arange(len(nodes))[:, None] != goal),
                     r + goal_reward, r)
        return cls(nodes=nodes, neighbours=nb, quality=quality, allowed=allowed,
                   next_state=nxt.astype(np.int64), reward=r, start=start,
                   start_states=start_states if len(start_states) else np.array([start]),
                   goal=goal, cell=cell, blocked_penalty=penalty,
                   goal_reward=float(goal_reward))


class GridWorldEnv(gym.Env):
    """The grid world as a Gymnasium environment.

    Observation: the state index (Discrete(n_states)); action: one of six moves (Discrete(6),
    order `ACTION_NAMES`). `reset(seed=...)` starts at a random state of the start region (or
    always at `world.start` with `random_start=False`); an episode terminates at the goal and
    is truncated after `max_steps`. With `slip > 0` a move goes to a random other neighbour with
    that probability (the stochastic P(s'|s,a) of the paper's update).
    """

    metadata = {"render_modes": []}

    def __init__(self, world: GridWorld, *, max_steps: int | None = None, slip: float = 0.0,
                 random_start: bool = True) -> None:
        super().__init__()
        self.world = world
        self.observation_space = gym.spaces.Discrete(world.n_states)
        self.action_space = gym.spaces.Discrete(len(MOVES))
        self.max_steps = int(max_steps or 4 * int(round(world.n_states ** (1 / 3))) * 3)
        self.slip = float(slip)
        self.random_start = random_start
        self._state = int(world.start)
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self.random_start:
            self._state = int(self.np_random.choice(self.world.start_states))
        else:
            self._state = int(self.world.start)
        self._steps = 0
        return self._state, {"position": self.world.nodes[self._state].copy()}

    def step(self, action):
        a = int(action)
        if not self.action_space.contains(a):
            raise DemograspError(f"action {action!r} is not in 0..5")
        if self.slip > 0 and self.np_random.random() < self.slip:
            others = [b for b in range(len(MOVES)) if b != a]
            a = int(self.np_random.choice(others))
        s = self._state
        s2 = int(self.world.next_state[s, a])
        reward = float(self.world.reward[s, a])
        self._state = s2
        self._steps += 1
        terminated = s2 == self.world.goal
        truncated = (not terminated) and self._steps >= self.max_steps
        return s2, reward, terminated, truncated, {"position": self.world.nodes[s2].copy()}
