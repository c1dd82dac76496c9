"""A self-organizing map whose nodes sit on a regular 3D grid, each linked to its 6 neighbours.

Paper §IV-C (Fig. 6): every 3D point of every demonstration is an input vector; its best
matching node and that node's six grid neighbours are shifted toward it, "the smaller a node's
distance to the input vector, the more it is shifted". After training, nodes crowd where many
trajectories pass, and the grid topology (node index -> state) is kept, so the crowding becomes
a state-quality function for reinforcement learning (see `gridworld.py`).

No SOM library here supports a 3D grid (MiniSom, somoclu are 2D), so this is our own. It is
vectorised as a mini-batch SOM: the input vectors are shuffled (seeded) and taken in batches;
within a batch all best matching nodes are found at once (a k-d tree query) and the shifts
of all (point, node) pairs are accumulated with `np.bincount`, each node moving by the learning
rate times the weighted mean of its pulls — for one point per node this is exactly the online
rule; the rate decays geometrically from `learning_rate` to `final_learning_rate`.
"""

from __future__ import annotations

import numpy as np

from demograsp.errors import DemograspError

# the six grid moves (+x, -x, +y, -y, +z, -z); gridworld actions use the same order
MOVES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                 dtype=np.int64)


def grid_shape_for(extent: np.ndarray, n_nodes: int) -> tuple[int, int, int]:
    """Grid shape with (nearly) cubic cells and about `n_nodes` nodes over a box `extent` (3,)."""
    ext = np.maximum(np.asarray(extent, float), 1e-9)
    spacing = (np.prod(ext) / n_nodes) ** (1.0 / 3.0)
    shape = np.maximum(np.rint(ext / spacing).astype(int) + 1, 2)
    # fix rounding so the count stays close to the target
    for _ in range(50):
        count = int(np.prod(shape))
        if count > 1.15 * n_nodes:
            shape[np.argmax(shape / ext)] -= 1
        elif count < 0.87 * n_nodes:
            shape[np.argmin(shape / ext)] += 1
        else:
            break
    return tuple(int(s) for s in np.maximum(shape, 2))


def neighbour_table(shape: tuple[int, int, int]) -> np.ndarray:
    """(n_nodes, 6) flat index of each node's neighbour along MOVES, -1 where off the grid."""
    nx, ny, nz = shape
    ijk = np.stack(np.unravel_index(np.arange(nx * ny * nz), shape), axis=1)
    nb = ijk[:, None, :] + MOVES[None, :, :]
    inside = np.all((nb >= 0) & (nb < np.array(shape)), axis=2)
    flat = np.ravel_multi_index(tuple(np.clip(nb, 0, np.array(shape) - 1).transpose(2, 0, 1)),
                                shape)
    return np.where(inside, flat, -1)


class GridSOM3D:
    """3D grid SOM (6-neighbour topology); `fit(points)` learns `nodes_` (n_nodes, 3).

    Parameters
    ----------
    grid : nodes per axis for a cubic grid (18 -> 18^3 = 5832 nodes, the paper's ~6000 states),
        or an explicit (nx, ny, nz).
    shape_mode : "isotropic" (default) keeps the cells nearly cubic with about grid^3 nodes over
        the box; "cubic" uses grid nodes on every axis whatever the box.
    margin : fraction of the box extent added on each side (at least one cell).
    epochs : passes over the input vectors.
    learning_rate, final_learning_rate : shift of the best matching node at the first / last
        epoch (geometric decay in between).
    sigma : width (in units of the initial cell size) of the Gaussian that makes nearer nodes
        move more: weight = exp(-d^2 / (2 (sigma * cell)^2)), d the node's distance to the input.
    batch_size : input vectors per vectorised step.
    seed : shuffling of the input vectors.
    """

    def __init__(self, grid: int | tuple[int, int, int] = 18, *, shape_mode: str = "isotropic",
                 margin: float = 0.1, epochs: int = 8, learning_rate: float = 0.5,
                 final_learning_rate: float = 0.02, sigma: float = 1.5, batch_size: int = 200,
                 seed: int | None = 0) -> None:
        self.grid = grid
        self.shape_mode = shape_mode
        self.margin = margin
        self.epochs = epochs
        self.learning_rate = learning_rate
        self.final_learning_rate = final_learning_rate
        self.sigma = sigma
        self.batch_size = batch_size
        self.seed = seed

    # -- setup ---------------------------------------------------------------------------
    def _init_grid(self, points: np.ndarray) -> None:
        lo, hi = points.min(axis=0), points.max(axis=0)
        ext = hi - lo
        if isinstance(self.grid, (tuple, list, np.ndarray)):
            shape = tuple(int(g) for g in self.grid)
            if len(shape) != 3 or min(shape) < 2:
                raise DemograspError(f"grid shape must be 3 integers >= 2, got {self.grid!r}")
        else:
            g = int(self.grid)
            if g < 2:
                raise DemograspError(f"grid must be >= 2 nodes per axis, got {g}")
            if self.shape_mode == "cubic":
                shape = (g, g, g)
            elif self.shape_mode == "isotropic":
                # shape for the box with margins; iterate once since the margin depends on cell
                shape = grid_shape_for(ext * (1 + 2 * self.margin) + 1e-6, g ** 3)
            else:
                raise DemograspError(f"shape_mode must be 'isotropic' or 'cubic', "
                                     f"got {self.shape_mode!r}")
        pad = np.maximum(ext * self.margin, 1e-3)
        cell0 = (ext + 2 * pad) / (np.array(shape) - 1)
        pad = np.maximum(pad, cell0)           # at least one cell of margin
        lo, hi = lo - pad, hi + pad
        axes = [np.linspace(lo[d], hi[d], shape[d]) for d in range(3)]
        gx, gy, gz = np.meshgrid(*axes, indexing="ij")
        self.shape_ = shape
        self.lower_, self.upper_ = lo, hi
        self.cell_ = (hi - lo) / (np.array(shape) - 1)
        self.initial_nodes_ = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
        self.neighbours_ = neighbour_table(shape)

    # -- training ------------------------------------------------------------------------
    def fit(self, points: np.ndarray) -> "GridSOM3D":
        """Train on input vectors `points` (n, 3), metres. Returns self."""
        x = np.asarray(points, float)
        if x.ndim != 2 or x.shape[1] != 3 or len(x) < 2:
            raise DemograspError(f"SOM input must be an (n >= 2, 3) array, got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise DemograspError("SOM input contains NaN or infinite values")
        self._init_grid(x)
        rng = np.random.default_rng(self.seed)
        w = self.initial_nodes_.copy()
        n_nodes = len(w)
        nb = self.neighbours_
        two_s2 = 2.0 * (self.sigma * float(np.mean(self.cell_))) ** 2
        epochs = max(int(self.epochs), 1)
        rates = self.learning_rate * (self.final_learning_rate / self.learning_rate) ** (
            np.arange(epochs) / max(epochs - 1, 1))
        bs = max(int(self.batch_size), 1)
        for rate in rates:
            order = rng.permutation(len(x))
            for b0 in range(0, len(x), bs):
                xb = x[order[b0:b0 + bs]]
                bmu = self._bmu(w, xb)
                # BMU plus its 6 neighbours: (m, 7) node ids, -1 for off-grid
                ids = np.concatenate([bmu[:, None], nb[bmu]], axis=1)
                valid = ids >= 0
                ids_v = np.where(valid, ids, 0)
                diff = xb[:, None, :] - w[ids_v]                       # (m, 7, 3)
                h = np.exp(-np.einsum("mkd,mkd->mk", diff, diff) / two_s2) * valid
                flat, hf = ids_v.ravel(), h.ravel()
                pull = (h[..., None] * diff).reshape(-1, 3)
                num = np.stack([np.bincount(flat, pull[:, d], minlength=n_nodes)
                                for d in range(3)], axis=1)
                den = np.bincount(flat, hf, minlength=n_nodes)
                hit = den > 0
                # weighted mean pull, scaled so one point pulling with weight h moves rate*h
                scale = rate * np.minimum(den[hit], 1.0) / den[hit]
                w[hit] += scale[:, None] * num[hit]
        self.nodes_ = w
        self.n_inputs_ = len(x)
        return self

    @staticmethod
    def _bmu(w: np.ndarray, x: np.ndarray) -> np.ndarray:
        # a k-d tree over the current nodes: build + query is ~5x faster than brute force here
        from scipy.spatial import cKDTree

        return cKDTree(w, balanced_tree=False, compact_nodes=False).query(x)[1]

    # -- use -----------------------------------------------------------------------------
    def predict(self, points: np.ndarray) -> np.ndarray:
        """Best matching node (flat index) of each point (n, 3)."""
        self._check_fitted()
        return self._bmu(self.nodes_, np.asarray(points, float).reshape(-1, 3))

    def neighbour_distances(self, nodes: np.ndarray | None = None) -> np.ndarray:
        """(n_nodes, 6) distance from each node to its neighbour along each move, NaN off-grid."""
        self._check_fitted()
        w = self.nodes_ if nodes is None else nodes
        nb = self.neighbours_
        d = np.linalg.norm(w[np.where(nb >= 0, nb, 0)] - w[:, None, :], axis=2)
        return np.where(nb >= 0, d, np.nan)

    def mean_neighbour_distance(self) -> np.ndarray:
        """(n_nodes,) mean distance to existing neighbours: small = crowded = many trajectories."""
        return np.nanmean(self.neighbour_distances(), axis=1)

    def node_density(self, points: np.ndarray, radius: float | None = None) -> np.ndarray:
        """Trained nodes per unit volume around each query point (ball of `radius`)."""
        from scipy.spatial import cKDTree

        self._check_fitted()
        r = float(np.mean(self.cell_)) * 1.5 if radius is None else radius
        counts = cKDTree(self.nodes_).query_ball_point(np.asarray(points, float), r,
                                                       return_length=True)
        return np.asarray(counts, float) / (4.0 / 3.0 * np.pi * r ** 3)

    def _check_fitted(self) -> None:
        if not hasattr(self, "nodes_"):
            raise DemograspError("GridSOM3D is not fitted; call fit(points) first")
