"""Q-learning on the grid world: the paper's model-based update and classic sample-based Q.

Paper §IV-C: Q_{t+1}(s, a) = sum_{s'} P^a_{ss'} (R^a_{ss'} + gamma * max_{a'} Q_t(s', a')),
applied here to all states and actions at once per iteration (numpy gathers over the
(n_states, 6) tables) — 1000 iterations by default, stopping earlier once Q no longer changes.
The goal is absorbing (Q = 0); Q starts pessimistic elsewhere, so with gamma = 1 iteration t
holds the best return over paths of at most t moves (Bellman-Ford) and converges exactly.
P is deterministic by default; `slip` spreads probability `slip` over the five other moves.

`q_learning` is the textbook sample-based alternative (epsilon-greedy episodes through any
Gymnasium env with discrete spaces), kept for comparison: it needs thousands of environment
steps where the model-based sweep needs none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from demograsp.errors import DemograspError
from demograsp.learning.gridworld import GridWorld


@dataclass
class QResult:
    """Q table (n_states, 6), iterations run, and whether the sweep converged."""

    q: np.ndarray
    iterations: int
    converged: bool
    history: list[float] = field(default_factory=list)   # max |dV| per iteration


def q_iteration(world: GridWorld, *, iterations: int = 1000, gamma: float = 1.0,
                slip: float = 0.0, tol: float | None = 0.0) -> QResult:
    """The paper's update swept over all states; stop early when max |dQ| <= tol (None: never).

    Since max_a' Q_t(s', a') = V_t(s'), the sweep carries V (n,) between iterations and forms
    the (6, n) table R + gamma V[s'] once per iteration, action-major so that the max over
    actions is an element-wise maximum of six contiguous rows; Q is that table at the end.
    """
    if not 0.0 < gamma <= 1.0:
        raise DemograspError(f"gamma must be in (0, 1], got {gamma}")
    if not 0.0 <= slip < 1.0:
        raise DemograspError(f"slip must be in [0, 1), got {slip}")
    n, m = world.next_state.shape
    goal = world.goal
    nxt_t = np.ascontiguousarray(world.next_state.T)          # (6, n)
    rew_t = np.ascontiguousarray(world.reward.T)
    # below any real path's return
    floor = -float(world.blocked_penalty) * 4.0 * n - 1.0 - abs(world.goal_reward)
    v = np.full(n, floor)
    v[goal] = 0.0
    buf = np.empty((m, n))
    v_new = np.empty(n)
    history: list[float] = []
    converged = False
    it = 0

    def table(vv: np.ndarray) -> np.ndarray:
        np.take(vv, nxt_t, out=buf)
        if gamma != 1.0:
            np.multiply(buf, gamma, out=buf)
        np.add(buf, rew_t, out=buf)
        if slip > 0:
            tot = buf.sum(axis=0)
            np.multiply(buf, 1.0 - slip - slip / (m - 1), out=buf)
            np.add(buf, (slip / (m - 1)) * tot, out=buf)
        return buf

    for it in range(1, int(iterations) + 1):
        np.max(table(v), axis=0, out=v_new)
        np.maximum(v_new, floor, out=v_new)
        v_new[goal] = 0.0
        delta = float(np.max(np.abs(v_new - v)))
        v, v_new = v_new, v
        history.append(delta)
        if tol is not None and delta <= tol:
            converged = True
            break
    # Q_T = R + gamma V_{T-1}: the table of the last iteration (v_new holds V_{T-1} now)
    q = np.maximum(table(v_new if it else v).T.copy(), floor)
    q[goal] = 0.0
    return QResult(q=q, iterations=it, converged=converged, history=history)


def greedy_path(world: GridWorld, q: np.ndarray, start: int | None = None,
                max_steps: int | None = None) -> np.ndarray:
    """States visited by following argmax Q from `start` until the goal (error if it loops)."""
    s = int(world.start if start is None else start)
    limit = int(max_steps or world.n_states)
    path = [s]
    seen = {s}
    while s != world.goal:
        s = int(world.next_state[s, int(np.argmax(q[s]))])
        if s in seen or len(path) > limit:
            raise DemograspError("the greedy policy does not reach the goal from the start "
                                 "(no allowed path; too few iterations or all routes blocked)")
        seen.add(s)
        path.append(s)
    return np.array(path, dtype=np.int64)


@dataclass
class SampledQResult:
    q: np.ndarray
    episodes: int
    steps: int
    returns: np.ndarray          # per episode
    reached: np.ndarray          # per episode: terminated at the goal


def q_learning(env, *, episodes: int = 1000, alpha: float = 0.5, gamma: float = 1.0,
               epsilon: float = 0.1, q0: float = 0.0, seed: int | None = 0) -> SampledQResult:
    """Classic tabular Q-learning (Watkins) with epsilon-greedy exploration through `env`.

    `env` is any Gymnasium env with Discrete observation and action spaces. With negative step
    rewards, q0 = 0 is optimistic and drives exploration toward unvisited moves.
    """
    n_s, n_a = int(env.observation_space.n), int(env.action_space.n)
    rng = np.random.default_rng(seed)
    q = np.full((n_s, n_a), float(q0))
    returns = np.zeros(episodes)
    reached = np.zeros(episodes, bool)
    steps = 0
    for ep in range(episodes):
        s, _ = env.reset(seed=int(rng.integers(2 ** 31)) if ep == 0 else None)
        done = False
        total = 0.0
        while not done:
            if rng.random() < epsilon:
                a = int(rng.integers(n_a))
            else:
                row = q[s]
                a = int(rng.choice(np.flatnonzero(row == row.max())))
            s2, r, term, trunc, _ = env.step(a)
            target = r if term else r + gamma * q[s2].max()
            q[s, a] += alpha * (target - q[s, a])
            total += r
            steps += 1
            s = s2
            done = term or trunc
        returns[ep] = total
        reached[ep] = term
    return SampledQResult(q=q, episodes=episodes, steps=steps, returns=returns, reached=reached)
