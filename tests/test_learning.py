"""Skill learning: 3D SOM, state quality, grid world + Env, Q-learning, learned trajectory."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from demograsp.errors import DemograspError
from demograsp.learning import (GridSOM3D, GridWorld, GridWorldEnv, greedy_path, learn_trajectory,
                                q_iteration, q_learning, state_quality)
from demograsp.learning.metrics import (demo_spread, dtw_distance, dtw_path, fit_report,
                                        max_nearest_distance, mean_dtw_to_demos, path_length,
                                        resample_time)
from demograsp.learning.reaches import mocap_reaches, minimum_jerk_reaches, segment_reaches
from demograsp.learning.som import MOVES, grid_shape_for, neighbour_table

DATA = Path(__file__).parent / "data" / "dfki_hand_mocap" / "recording.tsv"


def line_demos(rng, n_demos=8, n=80, noise=0.006):
    """Noisy demonstrations of a straight 40 cm reach along a random direction."""
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    a = rng.uniform(-0.2, 0.2, 3)
    b = a + 0.4 * d
    demos = []
    for _ in range(n_demos):
        u = np.linspace(0, 1, n)[:, None]
        demos.append(a + u * (b - a) + rng.normal(0, noise, (n, 3)))
    return demos, a, b


@pytest.fixture(scope="module")
def mocap():
    demos, grasp = mocap_reaches(DATA)
    return demos, grasp


# ------------------------------------------------------------------ SOM
def test_neighbour_table_is_the_6_connected_grid():
    shape = (4, 3, 5)
    nb = neighbour_table(shape)
    ijk = np.stack(np.unravel_index(np.arange(60), shape), axis=1)
    for s in range(60):
        for a, mv in enumerate(MOVES):
            t = ijk[s] + mv
            inside = np.all((t >= 0) & (t < shape))
            assert (nb[s, a] >= 0) == inside
            if inside:
                assert np.array_equal(ijk[nb[s, a]], t)


def test_grid_shape_gives_about_the_requested_states_with_cubic_cells():
    shape = grid_shape_for(np.array([0.4, 0.2, 0.3]), 18 ** 3)
    assert 0.87 * 5832 <= np.prod(shape) <= 1.15 * 5832
    cells = np.array([0.4, 0.2, 0.3]) / (np.array(shape) - 1)
    assert cells.max() / cells.min() < 1.25


def test_som_default_grid_is_about_6000_states(mocap):
    som = GridSOM3D().fit(np.concatenate(mocap[0][:10]))
    assert 5000 <= len(som.nodes_) <= 6800
    assert som.initial_nodes_.shape == som.nodes_.shape
    # the box covers the data with a margin
    pts = np.concatenate(mocap[0][:10])
    assert np.all(som.lower_ < pts.min(0)) and np.all(som.upper_ > pts.max(0))


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_som_crowds_nodes_where_the_data_are(seed):
    """Node density after training correlates with data density (fresh random data)."""
    from scipy.spatial import cKDTree
    from scipy.stats import spearmanr

    rng = np.random.default_rng(seed)
    # a dense cluster, a sparse cluster and a thin uniform background in a 30 cm box
    dense = rng.normal(rng.uniform(0.08, 0.12, 3), 0.012, (900, 3))
    sparse = rng.normal(rng.uniform(0.18, 0.22, 3), 0.02, (250, 3))
    back = rng.uniform(0, 0.3, (150, 3))
    pts = np.concatenate([dense, sparse, back])
    som = GridSOM3D(12, seed=int(rng.integers(1000))).fit(pts)
    probes = rng.uniform(0.02, 0.28, (400, 3))
    r = 0.03
    data_density = cKDTree(pts).query_ball_point(probes, r, return_length=True)
    node_density = som.node_density(probes, r)
    rho = spearmanr(data_density, node_density).statistic
    assert rho > 0.5
    # nodes near the dense cluster are crowded: high quality there
    q = state_quality(som)
    near_dense = np.linalg.norm(som.nodes_ - dense.mean(0), axis=1) < 0.02
    far = cKDTree(pts).query(som.nodes_)[0] > 0.04
    assert q[near_dense].mean() > q[far].mean() + 0.2


def test_som_rejects_bad_input():
    with pytest.raises(DemograspError):
        GridSOM3D().fit(np.zeros((5, 2)))
    with pytest.raises(DemograspError):
        GridSOM3D().fit(np.array([[0, 0, 0], [np.nan, 1, 1.0]]))
    with pytest.raises(DemograspError):
        GridSOM3D().predict(np.zeros((1, 3)))


def test_som_is_deterministic_for_a_seed():
    rng = np.random.default_rng(5)
    pts = rng.normal(0, 0.05, (400, 3))
    a = GridSOM3D(8, seed=3).fit(pts).nodes_
    b = GridSOM3D(8, seed=3).fit(pts).nodes_
    c = GridSOM3D(8, seed=4).fit(pts).nodes_
    assert np.array_equal(a, b) and not np.array_equal(a, c)


# ------------------------------------------------------------------ Q update
def _naive_q(world, iterations, gamma=1.0, slip=0.0):
    """Reference: the paper's update written as plain loops over states and actions."""
    n, m = world.next_state.shape
    floor = -world.blocked_penalty * 4.0 * n - 1.0 - abs(world.goal_reward)
    q = np.full((n, m), floor)
    q[world.goal] = 0.0
    for _ in range(iterations):
        v = q.max(axis=1)
        new = np.empty_like(q)
        for s in range(n):
            for a in range(m):
                tot = 0.0
                for b in range(m):
                    p = (1 - slip) if b == a else slip / (m - 1)
                    if p == 0:
                        continue
                    s2 = world.next_state[s, b]
                    tot += p * (world.reward[s, b] + gamma * v[s2])
                new[s, a] = max(tot, floor)
        new[world.goal] = 0.0
        q = new
    return q


@pytest.fixture(scope="module")
def small_world():
    rng = np.random.default_rng(11)
    demos, _, _ = line_demos(rng, n_demos=6, n=40)
    som = GridSOM3D(6, seed=0).fit(np.concatenate(demos))
    return GridWorld.from_som(som, demos), demos


@pytest.mark.parametrize("gamma,slip", [(1.0, 0.0), (0.9, 0.0), (0.95, 0.2)])
def test_vectorised_q_equals_the_loop_definition(small_world, gamma, slip):
    world, _ = small_world
    fast = q_iteration(world, iterations=25, gamma=gamma, slip=slip, tol=None)
    ref = _naive_q(world, 25, gamma=gamma, slip=slip)
    assert fast.iterations == 25
    np.testing.assert_allclose(fast.q, ref, rtol=1e-10, atol=1e-8)


def test_q_converges_and_greedy_path_reaches_goal(small_world):
    world, _ = small_world
    res = q_iteration(world)
    assert res.converged and res.iterations < 1000
    path = greedy_path(world, res.q)
    assert path[0] == world.start and path[-1] == world.goal
    # consecutive states are grid neighbours
    for s, s2 in zip(path[:-1], path[1:]):
        assert s2 in world.neighbours[s]
    # it is the cheapest path: compare with Dijkstra on the same costs
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    ok = world.next_state != np.arange(world.n_states)[:, None]
    rows = np.repeat(np.arange(world.n_states), 6)[ok.ravel()]
    cols = world.next_state.ravel()[ok.ravel()]
    cost = -world.reward.ravel()[ok.ravel()] + np.where(cols == world.goal,
                                                        world.goal_reward, 0.0)
    g = csr_matrix((cost, (rows, cols)), shape=(world.n_states,) * 2)
    best = dijkstra(g, indices=world.start)[world.goal]
    ours = -res.q[world.start].max() + world.goal_reward
    assert ours == pytest.approx(best, rel=1e-9)


def test_q_iteration_rejects_bad_parameters(small_world):
    world, _ = small_world
    with pytest.raises(DemograspError):
        q_iteration(world, gamma=1.5)
    with pytest.raises(DemograspError):
        q_iteration(world, slip=1.0)


# ------------------------------------------------------------------ Env
def test_env_passes_gymnasium_check_env(small_world):
    from gymnasium.utils.env_checker import check_env

    world, _ = small_world
    env = GridWorldEnv(world)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and obs in world.start_states
    obs2, _ = env.reset(seed=3)
    assert obs == obs2
    s, r, term, trunc, _ = env.step(0)
    assert isinstance(r, float) and isinstance(term, bool) and isinstance(trunc, bool)


def test_env_truncates_and_terminates(small_world):
    world, _ = small_world
    env = GridWorldEnv(world, max_steps=3, random_start=False)
    env.reset(seed=0)
    done = [env.step(1)[3] for _ in range(3)]
    assert done[-1] is True
    # following the optimal policy terminates at the goal
    q = q_iteration(world).q
    s, _ = env.reset(seed=0)
    env.max_steps = 10 ** 6
    term = False
    for _ in range(world.n_states):
        s, _, term, trunc, _ = env.step(int(np.argmax(q[s])))
        if term:
            break
    assert term and s == world.goal


def test_sample_based_q_learning_reaches_the_goal(small_world):
    world, _ = small_world
    env = GridWorldEnv(world, random_start=False)
    res = q_learning(env, episodes=300, alpha=1.0, epsilon=0.1, seed=1)
    assert res.reached[-50:].mean() > 0.8
    path = greedy_path(world, res.q)
    assert path[-1] == world.goal


# ------------------------------------------------------------------ rewards
def test_time_and_length_rewards_differ_and_reach_mask_is_respected():
    demos = minimum_jerk_reaches("curved", 8, 80, seed=4)
    res_len = learn_trajectory(demos, grid=10)
    res_time = learn_trajectory(demos, grid=10, reward="time")
    assert not np.allclose(res_len.world.reward, res_time.world.reward)
    # time: every allowed move into a perfect-quality state costs 1 step
    ok = res_time.world.next_state != np.arange(res_time.world.n_states)[:, None]
    q_next = res_time.world.quality[res_time.world.next_state]
    r = res_time.world.reward - np.where(res_time.world.next_state == res_time.world.goal,
                                         res_time.world.goal_reward, 0)
    np.testing.assert_allclose(-r[ok], np.exp(3.0 * (1 - q_next[ok])))
    # a reachability mask: states above 12 cm are out of reach
    res_reach = learn_trajectory(demos, grid=10, reachable=lambda p: p[:, 2] < 0.12)
    assert res_reach.world.allowed.sum() < res_reach.world.n_states
    assert np.all(res_reach.world.nodes[res_reach.path_states, 2] < 0.12)
    assert np.all(res_reach.world.allowed[res_reach.path_states])
    # the output itself stays below the limit (centred, or the Q path when centring leaves it)
    assert np.all(res_reach.trajectory[:, 2] < 0.12 + 0.5 * res_reach.world.cell)


def test_reach_reward_without_robot_module_is_a_clear_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "demograsp.robot.arm", None)
    demos = minimum_jerk_reaches("ascending", 4, 40, seed=0)
    with pytest.raises(DemograspError, match="robot"):
        learn_trajectory(demos, grid=6, reward="reach")


def test_unknown_reward_is_an_error():
    with pytest.raises(DemograspError, match="unknown reward"):
        learn_trajectory(minimum_jerk_reaches("ascending", 3, 30), grid=6, reward="fast")


# ------------------------------------------------------------------ trajectories
@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_straight_noisy_demonstrations_give_a_straight_path(seed):
    rng = np.random.default_rng(seed)
    demos, a, b = line_demos(rng)
    for center in ("dtw", False):
        res = learn_trajectory(demos, grid=12, center=center)
        traj = res.trajectory
        d = (b - a) / np.linalg.norm(b - a)
        rel = traj - a
        off = np.linalg.norm(rel - (rel @ d)[:, None] * d, axis=1)
        assert off.max() < 0.012                       # within ~2 noise sigmas of the line
        assert path_length(traj) < 1.05 * 0.4          # no detours
        assert np.all(np.diff(rel @ d) > -1e-3)        # moves steadily toward the goal


def test_learned_trajectory_lies_within_real_mocap_demonstrations(mocap):
    demos = mocap[0][:10]
    res = learn_trajectory(demos)
    rep = fit_report(res.trajectory, demos)
    assert rep["max_nearest_m"] <= rep["demo_spread_m"]
    assert rep["length_ratio"] <= 1.0
    assert rep["end_error_m"] < 0.015
    pinned = learn_trajectory(demos, pin_goal=True)
    assert fit_report(pinned.trajectory, demos)["end_error_m"] < 1e-9
    mean = np.mean([resample_time(d, len(res.trajectory)) for d in demos], axis=0)
    # at least as close to the demonstrations as the point-wise mean (1 % tolerance)
    assert rep["dtw_mean_m"] <= 1.01 * mean_dtw_to_demos(mean, demos)
    st_ = res.stats
    assert st_["demonstrations"] == 10 and st_["points"] == sum(len(d) for d in demos)
    assert 5000 <= st_["states"] <= 6800 and 1 <= st_["iterations"] <= 1000


def test_learned_trajectory_follows_the_curved_studio_like_reach():
    demos = minimum_jerk_reaches("curved", 10, 120, seed=9)
    res = learn_trajectory(demos)
    # the book reach is curved: it rises above its start, as high as the demonstrations do
    z = res.trajectory[:, 2]
    peaks = [d[:, 2].max() for d in demos]
    assert z.max() > z[0] + 0.02 and z.max() > z[-1] + 0.08
    assert abs(z.max() - np.mean(peaks)) < 0.02
    assert max_nearest_distance(res.trajectory, demos) <= demo_spread(demos)


def test_learn_trajectory_input_errors():
    with pytest.raises(DemograspError):
        learn_trajectory([])
    with pytest.raises(DemograspError, match="demonstration 1"):
        learn_trajectory([np.zeros((5, 3)), np.zeros((5, 2))])


# ------------------------------------------------------------------ metrics and data
def test_dtw_matches_the_textbook_recursion():
    rng = np.random.default_rng()
    a, b = rng.random((17, 3)), rng.random((23, 3))
    n, m = len(a), len(b)
    c = np.linalg.norm(a[:, None] - b[None], axis=2)
    acc = np.full((n + 1, m + 1), np.inf)
    cnt = np.zeros((n + 1, m + 1))
    acc[0, 0] = 0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            opts = [(acc[i - 1, j - 1], cnt[i - 1, j - 1]), (acc[i - 1, j], cnt[i - 1, j]),
                    (acc[i, j - 1], cnt[i, j - 1])]
            k = int(np.argmin([o[0] for o in opts]))
            acc[i, j] = opts[k][0] + c[i - 1, j - 1]
            cnt[i, j] = opts[k][1] + 1
    assert dtw_distance(a, b) == pytest.approx(acc[n, m] / cnt[n, m])
    p = dtw_path(a, b)
    assert tuple(p[0]) == (0, 0) and tuple(p[-1]) == (n - 1, m - 1)
    assert np.all(np.diff(p, axis=0) >= 0) and len(p) == cnt[n, m]
    assert c[p[:, 0], p[:, 1]].sum() == pytest.approx(acc[n, m])


def test_mocap_segmentation_finds_the_reaches(mocap):
    demos, grasp = mocap
    assert 10 <= len(demos) <= 25
    for d in demos:
        # each reach ends closer to the object than it starts, in metres
        assert np.linalg.norm(d[-1] - grasp) < np.linalg.norm(d[0] - grasp) - 0.05
        assert 0.05 < path_length(d) < 1.0
    assert sum(len(d) for d in demos[:10]) > 1000


def test_segment_reaches_on_synthetic_distance():
    fps = 100.0
    t = np.arange(0, 12, 1 / fps)
    dist = 0.2 + 0.1 * np.cos(2 * np.pi * t / 3.0)     # 4 cycles: far at t = 0, 3, 6, 9
    hand = np.stack([dist, np.zeros_like(t), np.zeros_like(t)], axis=1)
    segs = segment_reaches(hand, np.zeros(3), fps)
    assert len(segs) == 4
    for a, b in segs:
        assert dist[a] > 0.28 and dist[b - 1] < 0.12
