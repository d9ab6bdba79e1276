"""Geodesic distance to each goal around the enclosed regions, inside the boundary.

Built once per env on a grid with Dijkstra over 8-connected free cells (scipy), then read in JAX by
bilinear interpolation. Cells inside a region or outside the boundary get the distance of their
nearest free cell plus the straight distance to it, so the field is finite and continuous enough to
give a gradient back toward free space.
"""

import numpy as np
import jax.numpy as jnp
from flax import struct
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from envs.limo import map_data

GRID_MIN = -1.4
GRID_MAX = 1.4


def _points_in_polygon(xs, ys, polygon):
    """NumPy even-odd test for many points against one polygon."""
    inside = np.zeros(xs.shape, bool)
    vertices = np.asarray(polygon)
    for (ax, ay), (bx, by) in zip(vertices, np.roll(vertices, -1, axis=0)):
        straddles = (ay > ys) != (by > ys)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = ax + (ys - ay) * (bx - ax) / (by - ay)
        inside ^= straddles & (xs < x_at)
    return inside


def free_mask(xs, ys):
    free = _points_in_polygon(xs, ys, map_data.OUTER_POLYGON)
    for polygon in map_data.REGION_POLYGONS:
        free &= ~_points_in_polygon(xs, ys, polygon)
    return free


@struct.dataclass
class GeodesicField:
    distances: jnp.ndarray  # (num_goals, n, n), row index = y, column index = x
    origin: float = struct.field(pytree_node=False)
    spacing: float = struct.field(pytree_node=False)


def build_geodesic_field(goals=map_data.GOALS, cells: int = 141) -> GeodesicField:
    coords = np.linspace(GRID_MIN, GRID_MAX, cells)
    spacing = float(coords[1] - coords[0])
    ys, xs = np.meshgrid(coords, coords, indexing="ij")
    free = free_mask(xs, ys)
    index = -np.ones(free.shape, np.int64)
    index[free] = np.arange(free.sum())

    rows, cols, weights = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = index[max(0, -dr): cells - max(0, dr), max(0, -dc): cells - max(0, dc)]
        b = index[max(0, dr): cells - max(0, -dr) or None, max(0, dc): cells - max(0, -dc) or None]
        both = (a >= 0) & (b >= 0)
        rows.append(a[both]), cols.append(b[both])
        weights.append(np.full(both.sum(), spacing * np.hypot(dr, dc)))
    n = int(free.sum())
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))

    # Nearest free cell of every cell, for filling the non-free ones.
    separation, (near_r, near_c) = ndimage.distance_transform_edt(~free, return_indices=True)
    fields = []
    for gx, gy in np.asarray(goals, dtype=np.float64):
        # The goal may sit within a cell of the boundary: start from its nearest free cell.
        gr, gc = int(round((gy - GRID_MIN) / spacing)), int(round((gx - GRID_MIN) / spacing))
        gr, gc = near_r[gr, gc], near_c[gr, gc]
        source_offset = np.hypot(coords[gc] - gx, coords[gr] - gy)
        d_free = dijkstra(graph, directed=False, indices=index[gr, gc]) + source_offset
        field = np.full(free.shape, np.inf)
        field[free] = d_free
        field = field[near_r, near_c] + separation * spacing
        fields.append(field)
    return GeodesicField(distances=jnp.asarray(np.stack(fields), jnp.float32), origin=GRID_MIN, spacing=spacing)


def geodesic_distance(field: GeodesicField, goal_index, point):
    """Bilinear interpolation of the goal's distance field at `point` (clamped to the grid)."""
    grid = field.distances[goal_index]
    n = grid.shape[0]
    fx = jnp.clip((point[0] - field.origin) / field.spacing, 0.0, n - 1.000001)
    fy = jnp.clip((point[1] - field.origin) / field.spacing, 0.0, n - 1.000001)
    c0, r0 = jnp.floor(fx).astype(jnp.int32), jnp.floor(fy).astype(jnp.int32)
    tx, ty = fx - c0, fy - r0
    top = grid[r0, c0] * (1 - tx) + grid[r0, c0 + 1] * tx
    bottom = grid[r0 + 1, c0] * (1 - tx) + grid[r0 + 1, c0 + 1] * tx
    return top * (1 - ty) + bottom * ty
