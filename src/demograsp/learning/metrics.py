"""How well a trajectory represents a set of demonstrations (issue 6's yardsticks).

- `dtw_distance`: dynamic-time-warping distance, the mean point distance along the optimal
  warping path (metres), computed by anti-diagonal wavefronts (vectorised per diagonal);
  `dtw_path` gives the alignment itself.
- `max_nearest_distance`: the largest distance from a trajectory point to the nearest point of
  any demonstration — "does it lie within the demonstrations".
- `demo_spread`: mean distance of each demonstration's points to the nearest point of each other
  demonstration — how far the demonstrations are from one another.
- `path_length`, `resample_arclength`, `resample_time`.
"""

from __future__ import annotations

import numpy as np


def path_length(p: np.ndarray) -> float:
    """Sum of segment lengths of a polyline (n, 3)."""
    p = np.asarray(p, float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def resample_arclength(p: np.ndarray, n: int) -> np.ndarray:
    """n points evenly spaced along the polyline's arc length (end points kept)."""
    p = np.asarray(p, float)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(p[:1], n, axis=0)
    keep = np.concatenate([[True], seg > 0])
    s, p = s[keep], p[keep]
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, p[:, d]) for d in range(p.shape[1])], axis=1)


def resample_time(p: np.ndarray, n: int) -> np.ndarray:
    """n points at evenly spaced normalised times (sample index), linear interpolation."""
    p = np.asarray(p, float)
    src = np.linspace(0.0, 1.0, len(p))
    dst = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(dst, src, p[:, d]) for d in range(p.shape[1])], axis=1)


def _dtw_tables(a: np.ndarray, bs: list[np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """DTW of `a` (n, d) against each of `bs` at once (padded to the longest): accumulated
    cost, step count and best predecessor (0 diagonal, 1 up, 2 left), each (D, n+1, M+1).

    The dynamic programme only looks back, so padding beyond a sequence's end never changes
    its cells; sequence k's result sits at [k, n, len(bs[k])].
    """
    a = np.asarray(a, float)
    n = len(a)
    lens = [len(b) for b in bs]
    M = max(lens)
    B = np.zeros((len(bs), M, a.shape[1]))
    for k, b in enumerate(bs):
        B[k, :len(b)] = b
    d2 = (a * a).sum(1)[None, :, None] - 2.0 * np.einsum("nd,kmd->knm", a, B) \
        + (B * B).sum(2)[:, None, :]
    c = np.sqrt(np.maximum(d2, 0.0))
    D = len(bs)
    acc = np.full((D, n + 1, M + 1), np.inf)
    steps = np.zeros((D, n + 1, M + 1))
    move = np.zeros((D, n + 1, M + 1), np.int8)
    acc[:, 0, 0] = 0.0
    for k in range(2, n + M + 1):            # anti-diagonal i + j = k (1-based)
        i = np.arange(max(1, k - M), min(n, k - 1) + 1)
        j = k - i
        cand = np.stack([acc[:, i - 1, j - 1], acc[:, i - 1, j], acc[:, i, j - 1]])
        cnt = np.stack([steps[:, i - 1, j - 1], steps[:, i - 1, j], steps[:, i, j - 1]])
        best = np.argmin(cand, axis=0)                       # (D, len(i))
        acc[:, i, j] = np.take_along_axis(cand, best[None], 0)[0] + c[:, i - 1, j - 1]
        steps[:, i, j] = np.take_along_axis(cnt, best[None], 0)[0] + 1
        move[:, i, j] = best
    return acc, steps, move


def dtw_distances(a: np.ndarray, bs: list[np.ndarray]) -> np.ndarray:
    """DTW distance (mean cost along the warping path, metres) of `a` to each of `bs`."""
    acc, steps, _ = _dtw_tables(a, bs)
    n = len(a)
    return np.array([acc[k, n, len(b)] / steps[k, n, len(b)] for k, b in enumerate(bs)])


def dtw_distance(a: np.ndarray, b: np.ndarray) -> float:
    """DTW distance between polylines a (n, d) and b (m, d): mean cost along the warping path."""
    return float(dtw_distances(a, [b])[0])


def dtw_paths(a: np.ndarray, bs: list[np.ndarray]) -> list[np.ndarray]:
    """The optimal warping path of `a` against each of `bs`: (k, 2) index pairs, in order."""
    _, _, move = _dtw_tables(a, bs)
    out = []
    for k, b in enumerate(bs):
        mv_k = move[k]
        i, j = len(a), len(b)
        pairs = []
        while i > 0 and j > 0:
            pairs.append((i - 1, j - 1))
            mv = mv_k[i, j]
            if mv == 0:
                i, j = i - 1, j - 1
            elif mv == 1:
                i -= 1
            else:
                j -= 1
        out.append(np.array(pairs[::-1], dtype=np.int64))
    return out


def dtw_path(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The optimal warping path of a against b as (k, 2) index pairs."""
    return dtw_paths(a, [b])[0]


def mean_dtw_to_demos(traj: np.ndarray, demos: list[np.ndarray]) -> float:
    """Mean DTW distance of a trajectory to each demonstration."""
    return float(np.mean(dtw_distances(traj, demos)))


def demo_dtw_spread(demos: list[np.ndarray]) -> float:
    """Mean pairwise DTW distance among the demonstrations."""
    vals = [v for i in range(len(demos) - 1)
            for v in dtw_distances(demos[i], demos[i + 1:])]
    return float(np.mean(vals)) if vals else 0.0


def max_nearest_distance(traj: np.ndarray, demos: list[np.ndarray]) -> float:
    """Largest distance from a trajectory point to the nearest demonstration point."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(np.concatenate(demos)).query(np.asarray(traj, float))
    return float(np.max(d))


def demo_spread(demos: list[np.ndarray]) -> float:
    """Mean distance of each demonstration's points to the nearest point of each other one."""
    from scipy.spatial import cKDTree

    trees = [cKDTree(d) for d in demos]
    vals = [float(np.mean(trees[j].query(demos[i])[0]))
            for i in range(len(demos)) for j in range(len(demos)) if i != j]
    return float(np.mean(vals)) if vals else 0.0


def fit_report(traj: np.ndarray, demos: list[np.ndarray]) -> dict[str, float]:
    """All yardsticks for one trajectory against its demonstrations (metres / ratios)."""
    ends = np.array([d[-1] for d in demos])
    mean_len = float(np.mean([path_length(d) for d in demos]))
    return {
        "dtw_mean_m": mean_dtw_to_demos(traj, demos),
        "max_nearest_m": max_nearest_distance(traj, demos),
        "demo_spread_m": demo_spread(demos),
        "path_length_m": path_length(traj),
        "mean_demo_length_m": mean_len,
        "length_ratio": path_length(traj) / mean_len if mean_len > 0 else float("nan"),
        "end_error_m": float(np.linalg.norm(np.asarray(traj)[-1] - ends.mean(axis=0))),
    }
