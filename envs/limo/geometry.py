"""Vectorized 2-D geometry for the Limo map: ray casting, segment crossing, point in polygon.

Every function broadcasts over segments (and rays) with array ops only, so `vmap` over
environments turns each into one fused rays x segments computation.
"""

import jax.numpy as jnp
import numpy as np
from flax import struct

_PARALLEL_EPS = 1e-9


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def ray_distances(origin, directions, segments, max_range):
    """Distance along each ray to the nearest segment, or max_range where none is hit.

    origin (2,), directions (R, 2) unit vectors, segments (S, 4) as (x0, y0, x1, y1).
    Returns (R,) distances in [0, max_range]; never NaN (parallel rays count as misses).
    Pairs are laid out (S, R), rays on the minor axis, so the min over segments vectorizes
    across rays (1.6x faster on CPU than rays-major).
    """
    dx, dy = directions[None, :, 0], directions[None, :, 1]  # (1, R)
    ax, ay = segments[:, 0:1], segments[:, 1:2]  # (S, 1)
    ex, ey = segments[:, 2:3] - ax, segments[:, 3:4] - ay
    wx, wy = ax - origin[0], ay - origin[1]
    denom = _cross(dx, dy, ex, ey)  # (S, R)
    parallel = jnp.abs(denom) < _PARALLEL_EPS
    inv = 1.0 / jnp.where(parallel, 1.0, denom)
    t = _cross(wx, wy, ex, ey) * inv  # distance along the ray (unit directions)
    u = _cross(wx, wy, dx, dy) * inv  # position along the segment, 0..1
    hit = (~parallel) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
    return jnp.min(jnp.where(hit, t, max_range), axis=0).clip(0.0, max_range)


@struct.dataclass
class SegmentSet:
    """Segments split by orientation, because a ray meets an axis-aligned segment with one multiply
    by the ray's precomputed 1/dx or 1/dy instead of a division per ray-segment pair."""

    vertical: jnp.ndarray  # (V, 3): x, y_low, y_high
    horizontal: jnp.ndarray  # (H, 3): y, x_low, x_high
    general: jnp.ndarray  # (G, 4): x0, y0, x1, y1

    @classmethod
    def from_segments(cls, segments) -> "SegmentSet":
        seg = np.asarray(segments, np.float32)
        is_vertical = seg[:, 0] == seg[:, 2]
        is_horizontal = (seg[:, 1] == seg[:, 3]) & ~is_vertical
        v, h = seg[is_vertical], seg[is_horizontal]
        vertical = np.stack([v[:, 0], np.minimum(v[:, 1], v[:, 3]), np.maximum(v[:, 1], v[:, 3])], axis=1)
        horizontal = np.stack([h[:, 1], np.minimum(h[:, 0], h[:, 2]), np.maximum(h[:, 0], h[:, 2])], axis=1)
        general = seg[~is_vertical & ~is_horizontal]
        return cls(jnp.asarray(vertical.reshape(-1, 3)), jnp.asarray(horizontal.reshape(-1, 3)),
                   jnp.asarray(general.reshape(-1, 4)))


def _axis_aligned_hits(origin_along, origin_across, inv_along, d_across, lines, max_range):
    """Nearest t per ray against segments at along-coordinate lines[:, 0], spanning lines[:, 1:3]
    in the across-coordinate. inv_along (1, R) is 1/d_along, 0 where the ray runs parallel."""
    t = (lines[:, 0:1] - origin_along) * inv_along  # (n, R): rays on the minor axis, as above
    across = origin_across + t * d_across
    hit = (inv_along != 0.0) & (t >= 0.0) & (across >= lines[:, 1:2]) & (across <= lines[:, 2:3])
    return jnp.min(jnp.where(hit, t, max_range), axis=0, initial=max_range)


def lidar_distances(origin, directions, segment_set: SegmentSet, max_range):
    """(R,) distance to the nearest hit of each unit-direction ray, max_range where none is hit."""
    dx, dy = directions[None, :, 0], directions[None, :, 1]  # (1, R)
    inv_dx = jnp.where(jnp.abs(dx) < _PARALLEL_EPS, 0.0, 1.0 / jnp.where(dx == 0.0, 1.0, dx))
    inv_dy = jnp.where(jnp.abs(dy) < _PARALLEL_EPS, 0.0, 1.0 / jnp.where(dy == 0.0, 1.0, dy))
    t_vertical = _axis_aligned_hits(origin[0], origin[1], inv_dx, dy, segment_set.vertical, max_range)
    t_horizontal = _axis_aligned_hits(origin[1], origin[0], inv_dy, dx, segment_set.horizontal, max_range)
    t = jnp.minimum(t_vertical, t_horizontal)
    if segment_set.general.shape[0]:
        t = jnp.minimum(t, ray_distances(origin, directions, segment_set.general, max_range))
    return jnp.clip(t, 0.0, max_range)


def ray_directions(heading, num_rays):
    """(num_rays, 2) unit vectors, ray 0 along `heading`, the rest evenly spaced counter-clockwise.

    One cos/sin of the heading rotates precomputed ray angles (cheaper than num_rays of each)."""
    base = np.arange(num_rays) * (2.0 * np.pi / num_rays)
    cos_b, sin_b = jnp.asarray(np.cos(base), jnp.float32), jnp.asarray(np.sin(base), jnp.float32)
    c, s = jnp.cos(heading), jnp.sin(heading)
    return jnp.stack([c * cos_b - s * sin_b, s * cos_b + c * sin_b], axis=1)


def lidar_points(origin, heading, num_rays, segment_set: SegmentSet, max_range):
    """World-frame hit points (num_rays, 2) of rays from `origin`; ray 0 along `heading`."""
    directions = ray_directions(heading, num_rays)
    distances = lidar_distances(origin, directions, segment_set, max_range)
    return origin[None, :] + distances[:, None] * directions


def segment_crossings(p0, p1, segments):
    """(S,) bool: does the move p0 -> p1 intersect each segment (endpoints included)?"""
    rx, ry = p1[0] - p0[0], p1[1] - p0[1]
    ax, ay = segments[:, 0], segments[:, 1]
    ex, ey = segments[:, 2] - ax, segments[:, 3] - ay
    wx, wy = ax - p0[0], ay - p0[1]
    denom = _cross(rx, ry, ex, ey)
    parallel = jnp.abs(denom) < _PARALLEL_EPS
    safe = jnp.where(parallel, 1.0, denom)
    t = _cross(wx, wy, ex, ey) / safe
    u = _cross(wx, wy, rx, ry) / safe
    return (~parallel) & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)


def edge_parity_crossings(point, edges):
    """(E,) bool: does a ray from `point` toward +x cross each edge (even-odd rule)?"""
    px, py = point[0], point[1]
    ax, ay, bx, by = edges[:, 0], edges[:, 1], edges[:, 2], edges[:, 3]
    straddles = (ay > py) != (by > py)
    dy = jnp.where(straddles, by - ay, 1.0)
    x_at_py = ax + (py - ay) * (bx - ax) / dy
    return straddles & (px < x_at_py)


def inside_polygons(point, edges, polygon_of_edge_onehot):
    """(P,) bool: is `point` inside each polygon? polygon_of_edge_onehot is (P, E) of 0/1."""
    crossings = edge_parity_crossings(point, edges).astype(jnp.float32)
    counts = polygon_of_edge_onehot @ crossings
    return jnp.mod(counts, 2.0) > 0.5
