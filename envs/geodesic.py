"""Shortest-path ("geodesic") distances in a 2-D maze goal space, as a lookup table.

Eq. 11 of the paper picks the visited state closest to g* in the goal space's Euclidean
metric. In a maze that can be a dead end: the closest state through a wall may be 20 or more
away along the corridors (docs/ALGORITHM.md §17, issue 13). `rerl.goal_distance = geodesic`
measures that term along the free space instead; this module builds the metric from the env's
own wall boxes (`base.wall_boxes`, the geometry the physics collides with).

The free space [lo, hi]² is cut into square cells of side `cell`. A cell is free when its
centre is not inside any wall box grown by `clearance` (the body's radius: a centre that
cannot be reached is no waypoint). Free cells are joined to their 8 neighbours, a diagonal
only when both cells beside it are free (no corner cutting), with lengths 1 and √2 cells;
`scipy.sparse.csgraph.shortest_path` gives every pair's path length once, at build time.
A cell that is not free takes the distances of its nearest free cell, so a point pressed
against a wall still has a finite distance.

distance(a, b) = max(‖a − b‖, D[cell(a), cell(b)]): never below the straight line (in one
cell or an open room it is the straight line, up to the 8-neighbour grid's ≤ 8.2% excess over
a straight path), and around a wall it is the way round. Pairs with no path get
`unreachable` (finite, larger than any path), so a min over them stays well defined.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

# 8 neighbours (di, dj) and their lengths in cells; a diagonal also needs (di, 0) and (0, dj).
_STEPS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


@dataclasses.dataclass(frozen=True)
class GeodesicTable:
    """A maze's path lengths between grid cells.

    lo: (2,) corner of the grid; cell: side of a cell; shape: (nx, ny) cells;
    table: (nx·ny, nx·ny) float32 path length between cells (row-major cell index i·ny + j,
    i along x), already mapped to the nearest free cell for cells inside walls;
    free: (nx, ny) bool the cells that are waypoints. unreachable: the value of pairs with no
    path (in both directions).
    """

    lo: np.ndarray
    cell: float
    shape: tuple[int, int]
    table: np.ndarray
    free: np.ndarray
    unreachable: float

    def cell_index(self, points):
        """(...,) int32 row-major cell index of xy points (..., 2), clipped into the grid."""
        ij = jnp.floor((points - jnp.asarray(self.lo)) / self.cell).astype(jnp.int32)
        i = jnp.clip(ij[..., 0], 0, self.shape[0] - 1)
        j = jnp.clip(ij[..., 1], 0, self.shape[1] - 1)
        return i * self.shape[1] + j

    def distance(self, a, b):
        """(...) path length between xy points a and b (broadcast against each other, (..., 2))
        = max(‖a − b‖, D[cell(a), cell(b)]). Pure jnp; jit- and vmap-safe."""
        straight = jnp.sqrt(jnp.sum(jnp.square(a - b), axis=-1))
        path = jnp.asarray(self.table)[self.cell_index(a), self.cell_index(b)]
        return jnp.maximum(straight, path)


def free_cells(lo, hi, cell: float, wall_centres, wall_halves, clearance: float = 0.0):
    """(nx, ny) bool: cells of side `cell` over [lo, hi] whose centre is at least `clearance`
    from every wall box (strictly outside it for clearance 0), and the (nx, ny, 2) centres."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    shape = tuple(int(n) for n in np.ceil((hi - lo) / cell - 1e-9))
    axes = [lo[d] + cell * (np.arange(shape[d]) + 0.5) for d in range(2)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)  # (nx, ny, 2)
    free = np.ones(shape, bool)
    for c, h in zip(np.asarray(wall_centres, np.float64), np.asarray(wall_halves, np.float64),
                    strict=True):
        outside = np.maximum(np.abs(centres - c) - h, 0.0)
        gap = np.linalg.norm(outside, axis=-1)
        blocked = gap < clearance if clearance > 0 else np.all(np.abs(centres - c) < h, axis=-1)
        free &= ~blocked
    return free, centres


def build(lo, hi, cell: float, wall_centres, wall_halves, clearance: float = 0.0
          ) -> GeodesicTable:
    """The table of a maze: free space [lo, hi]² (2,) each, walls as box centres / half sizes
    (W, 2), grid cell side `cell`, waypoint clearance `clearance` (module docstring)."""
    if cell <= 0:
        raise ValueError(f"geodesic cell must be > 0, got {cell}")
    free, centres = free_cells(lo, hi, cell, wall_centres, wall_halves, clearance)
    nx, ny = free.shape
    if not free.any():
        raise ValueError("geodesic table: no free cell (walls cover the whole space)")
    index = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, lengths = [], [], []
    for di, dj in _STEPS:
        # Cells (i, j) and (i + di, j + dj) both inside the grid.
        i0, i1 = max(0, -di), nx - max(0, di)
        j0, j1 = max(0, -dj), ny - max(0, dj)
        ok = free[i0:i1, j0:j1] & free[i0 + di:i1 + di, j0 + dj:j1 + dj]
        if di and dj:  # no corner cutting: both cells beside the diagonal are free
            ok &= free[i0 + di:i1 + di, j0:j1] & free[i0:i1, j0 + dj:j1 + dj]
        rows.append(index[i0:i1, j0:j1][ok])
        cols.append(index[i0 + di:i1 + di, j0 + dj:j1 + dj][ok])
        lengths.append(np.full(int(ok.sum()), cell * np.hypot(di, dj)))
    graph = csr_matrix((np.concatenate(lengths), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(nx * ny, nx * ny))
    paths = shortest_path(graph, method="D", directed=False)  # (K, K), inf if no path
    # Cells inside walls borrow the row / column of their nearest free cell.
    flat_free = free.ravel()
    free_centres = centres.reshape(-1, 2)[flat_free]
    nearest = np.flatnonzero(flat_free)[np.argmin(np.linalg.norm(
        centres.reshape(-1, 1, 2) - free_centres[None], axis=-1), axis=1)]
    paths = paths[np.ix_(nearest, nearest)]
    extent = float(np.linalg.norm(np.asarray(hi, np.float64) - np.asarray(lo, np.float64)))
    unreachable = 10.0 * nx * ny * cell + extent  # longer than any path through the grid
    table = np.where(np.isfinite(paths), paths, unreachable).astype(np.float32)
    return GeodesicTable(lo=np.asarray(lo, np.float32), cell=float(cell), shape=(nx, ny),
                         table=table, free=free, unreachable=unreachable)
