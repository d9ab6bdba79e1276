"""Geodesic distance to each goal around the enclosed regions, inside the boundary.

Built once per env on a grid, then read in JAX by bilinear interpolation. A shortest path around
polygonal regions bends only at their corners, so each free cell's value is exact: Dijkstra (scipy)
over the corners and the goal, joined where they see each other, then for each cell the best of the
goal seen directly and "straight to a visible corner + that corner's distance". (Dijkstra over
8-connected cells, used before, overestimated straight free paths by up to 8 % and bent the
gradient toward the 8 grid directions.) Cells inside a region or outside the boundary get the
distance of their nearest free cell plus the straight distance to it, so the field is finite and
continuous enough to give a gradient back toward free space.
"""

import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from envs.limo import map_data
from envs.limo.arena import Arena, points_in_polygon


def free_mask(xs, ys, regions=map_data.REGION_POLYGONS, boundary=map_data.OUTER_POLYGON):
    free = points_in_polygon(xs, ys, boundary)
    for polygon in regions:
        free &= ~points_in_polygon(xs, ys, polygon)
    return free


@struct.dataclass
class GeodesicField:
    distances: jnp.ndarray  # (num_goals, rows, columns), row index = y, column index = x
    origin: tuple = struct.field(pytree_node=False)  # (x, y) of cell [0, 0]
    spacing: float = struct.field(pytree_node=False)


@struct.dataclass
class StackedGeodesicField:
    """The goals of many maps in one array: goal g's grid is distances[g] on its own map's origin and
    spacing. Smaller grids are padded by repeating their last row and column, which reads as the
    clamp at the grid's edge does."""

    distances: jnp.ndarray  # (num_goals, rows, columns) over every map's goals
    origin: jnp.ndarray  # (num_goals, 2)
    spacing: jnp.ndarray  # (num_goals,)


def stack_geodesic_fields(fields) -> StackedGeodesicField:
    """One field over the goals of several maps' fields, in their order."""
    rows = max(f.distances.shape[1] for f in fields)
    columns = max(f.distances.shape[2] for f in fields)
    grids, origins, spacings = [], [], []
    for f in fields:
        d = np.asarray(f.distances)
        grids.append(np.pad(d, ((0, 0), (0, rows - d.shape[1]), (0, columns - d.shape[2])), mode="edge"))
        origins += [f.origin] * d.shape[0]
        spacings += [f.spacing] * d.shape[0]
    return StackedGeodesicField(
        distances=jnp.asarray(np.concatenate(grids), jnp.float32),
        origin=jnp.asarray(origins, jnp.float32),
        spacing=jnp.asarray(spacings, jnp.float32),
    )


def grid_axes(arena: Arena, cells: int) -> tuple:
    """(x coordinates, y coordinates) of the field's grid over the arena's bounds: `cells` points
    along the longer side, the same spacing along the other (which ends at or just past its
    bound)."""
    (x0, y0), (x1, y1) = arena.bounds
    longer = max(x1 - x0, y1 - y0)
    spacing = longer / (cells - 1)

    def axis(lo, hi):
        if hi - lo == longer:
            return np.linspace(lo, hi, cells)
        n = int(np.ceil((hi - lo) / spacing - 1e-9)) + 1
        return np.linspace(lo, lo + (n - 1) * spacing, n)

    return axis(x0, x1), axis(y0, y1)


_INSET = 1e-6  # m: far above float64 rounding on a 3 m map, far below anything physical


def offset_polygon(polygon, inward: float) -> np.ndarray:
    """Every edge moved `inward` along its normal (negative: outward, a grown region), corners
    mitred; exact for the map's right-angled regions while the offset stays below their features."""
    v = np.asarray(polygon, np.float64)
    edge = np.roll(v, -1, axis=0) - v
    twice_area = np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    normal = np.sign(twice_area) * np.stack([-edge[:, 1], edge[:, 0]], 1) / np.linalg.norm(edge, axis=1)[:, None]
    n_in, n_out = np.roll(normal, 1, axis=0), normal  # normals of the edges into and out of each vertex
    return v + inward * (n_in + n_out) / (1.0 + np.sum(n_in * n_out, axis=1, keepdims=True))


def _inset_edges(polygon):
    """(n, 4) edges of `polygon` moved inward by _INSET. A segment between points outside the
    polygon that touches one of them passes through the interior; one that only runs along an edge
    or through a corner (a shortest path hugging a region) touches none."""
    moved = offset_polygon(polygon, _INSET)
    return np.concatenate([moved, np.roll(moved, -1, axis=0)], axis=1)


def _sees(starts, end, edges):
    """(N,) bool: does the segment from each of starts (N, 2) to end (2,) touch none of edges (E, 4)?"""
    r = np.asarray(end, np.float64)[None, :] - starts  # (N, 2)
    a, e = edges[None, :, :2], edges[None, :, 2:] - edges[None, :, :2]  # (1, E, 2)
    w = a - starts[:, None, :]  # (N, E, 2)
    denom = r[:, None, 0] * e[..., 1] - r[:, None, 1] * e[..., 0]
    parallel = np.abs(denom) < 1e-15  # a collinear overlap must also touch a neighbouring edge
    safe = np.where(parallel, 1.0, denom)
    t = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / safe
    u = (w[..., 0] * r[:, None, 1] - w[..., 1] * r[:, None, 0]) / safe
    return ~np.any(~parallel & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1), axis=1)


def build_geodesic_field(
    goals=map_data.GOALS, cells: int = 141, clearance: float = 0.0, arena: Arena = map_data.PAPER
) -> GeodesicField:
    """clearance > 0 grows every region by that margin first: the shortest paths then keep that far
    from the lines instead of grazing their corners, and the field rises toward a line inside the
    margin (filled like the regions, see the module docstring)."""
    x_axis, y_axis = grid_axes(arena, cells)
    spacing = float(x_axis[1] - x_axis[0]) if len(x_axis) >= len(y_axis) else float(y_axis[1] - y_axis[0])
    ys, xs = np.meshgrid(y_axis, x_axis, indexing="ij")
    regions = [offset_polygon(p, -clearance) for p in arena.region_polygons]
    free = free_mask(xs, ys, regions, arena.boundary)
    points = np.stack([xs[free], ys[free]], axis=1)

    corners = np.concatenate(regions) if regions else np.zeros((0, 2))
    inset = [_inset_edges(p) for p in regions]
    walls = np.concatenate(inset) if inset else np.zeros((0, 4))
    corner_gap = np.linalg.norm(corners[:, None] - corners[None], axis=2)
    corner_graph = np.where(np.stack([_sees(corners, c, walls) for c in corners], 1), corner_gap, 0.0)
    point_sees_corner = np.stack([_sees(points, c, walls) for c in corners], 1)  # (N, C)
    point_to_corner = np.linalg.norm(points[:, None] - corners[None], axis=2)

    # Nearest free cell of every cell, for filling the non-free ones.
    separation, (near_r, near_c) = ndimage.distance_transform_edt(~free, return_indices=True)
    fields = []
    for goal in np.asarray(goals, dtype=np.float64):
        # A goal inside a region sees out of it: leave that region's walls out of the goal's sight lines.
        goal_walls = np.concatenate(
            [w for p, w in zip(regions, inset) if not points_in_polygon(goal[0], goal[1], p)] or [np.zeros((0, 4))]
        )
        graph = np.zeros((len(corners) + 1,) * 2)
        graph[:-1, :-1] = corner_graph
        graph[:-1, -1] = graph[-1, :-1] = np.where(
            _sees(corners, goal, goal_walls), np.linalg.norm(corners - goal, axis=1), 0.0
        )
        corner_distance = dijkstra(graph, directed=False, indices=len(corners))[:-1]
        via_corner = np.where(point_sees_corner, point_to_corner + corner_distance[None], np.inf).min(axis=1)
        direct = np.where(_sees(points, goal, goal_walls), np.linalg.norm(points - goal, axis=1), np.inf)
        field = np.full(free.shape, np.inf)
        field[free] = np.minimum(direct, via_corner)
        field = field[near_r, near_c] + separation * spacing
        fields.append(field)
    return GeodesicField(
        distances=jnp.asarray(np.stack(fields), jnp.float32),
        origin=(float(x_axis[0]), float(y_axis[0])),
        spacing=spacing,
    )


def geodesic_distance(field: GeodesicField, goal_index, point):
    """Bilinear interpolation of the goal's distance field at `point` (clamped to the grid)."""
    grid = field.distances[goal_index]
    rows, columns = grid.shape
    origin, spacing = field.origin, field.spacing
    if isinstance(field, StackedGeodesicField):
        origin, spacing = origin[goal_index], spacing[goal_index]
    fx = jnp.clip((point[0] - origin[0]) / spacing, 0.0, columns - 1.000001)
    fy = jnp.clip((point[1] - origin[1]) / spacing, 0.0, rows - 1.000001)
    c0, r0 = jnp.floor(fx).astype(jnp.int32), jnp.floor(fy).astype(jnp.int32)
    tx, ty = fx - c0, fy - r0
    top = grid[r0, c0] * (1 - tx) + grid[r0, c0 + 1] * tx
    bottom = grid[r0 + 1, c0] * (1 - tx) + grid[r0 + 1, c0 + 1] * tx
    return top * (1 - ty) + bottom * ty


def free_start_points(
    goals, spacing: float = 0.05, line_margin: float = 0.12, goal_margin: float = 0.35, arena: Arena = map_data.PAPER
):
    """Grid points in free space at least line_margin from every line and goal_margin from every
    goal: the exploring-starts distribution (a start inside a goal circle would end at once)."""
    (x_min, y_min), (x_max, y_max) = arena.bounds
    ys, xs = np.meshgrid(
        np.arange(y_min, y_max + 1e-9, spacing), np.arange(x_min, x_max + 1e-9, spacing), indexing="ij"
    )
    points = np.stack([xs.ravel(), ys.ravel()], axis=1)
    keep = free_mask(points[:, 0], points[:, 1], arena.region_polygons, arena.boundary)
    for x0, y0, x1, y1 in arena.all_segments.astype(np.float64):
        d = np.array([x1 - x0, y1 - y0])
        t = np.clip(((points - [x0, y0]) @ d) / (d @ d), 0.0, 1.0)
        keep &= np.linalg.norm(points - ([x0, y0] + t[:, None] * d), axis=1) >= line_margin
    for g in np.asarray(goals, np.float64):
        keep &= np.linalg.norm(points - g, axis=1) >= goal_margin
    return points[keep].astype(np.float32)
