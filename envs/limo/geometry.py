"""Vectorized 2-D geometry for the Limo map: ray casting, segment crossing, point in polygon.

Every function broadcasts over segments (and rays) with array ops only, so `vmap` over
environments turns each into one fused rays x segments computation.
"""

import functools

import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.limo import masked

_PARALLEL_EPS = 1e-9


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def _pair_hits(origin, directions, segments, max_range):
    """(S, R) distance along each ray to each segment, max_range where it misses.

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
    return jnp.where(hit, t, max_range)


def ray_distances(origin, directions, segments, max_range):
    """Distance along each ray to the nearest segment, or max_range where none is hit.

    origin (2,), directions (R, 2) unit vectors, segments (S, 4) as (x0, y0, x1, y1).
    Returns (R,) distances in [0, max_range]; never NaN (parallel rays count as misses).
    The general case; `lidar_distances` on a `SegmentSet` is the fast path for maps.
    """
    return jnp.min(_pair_hits(origin, directions, segments, max_range), axis=0, initial=max_range).clip(0.0, max_range)


@struct.dataclass
class LineFamily:
    """Parallel segments, grouped by the line each lies on.

    A ray meets every line of a family with one multiply by its precomputed 1 / (n . d), instead
    of a division per ray-segment pair, and collinear segments share that t: the map's 28 segments
    lie on 20 lines in 4 directions.
    """

    normal: tuple = struct.field(pytree_node=False)  # unit n (static floats); a line is n . p = offset
    tangent: tuple = struct.field(pytree_node=False)  # unit e, along the lines
    offset: jnp.ndarray  # (L, 1)
    lo: jnp.ndarray  # (K, L, 1) the segments' spans along e; lines with fewer than K segments are
    hi: jnp.ndarray  # padded with empty spans (lo = inf, hi = -inf)


@struct.dataclass
class SegmentSet:
    """The lidar's view of a segment list: line families, plus the segments that share no
    direction with another (tested pair by pair)."""

    families: tuple  # of LineFamily
    general: jnp.ndarray  # (G, 4): x0, y0, x1, y1

    @classmethod
    def from_segments(cls, segments) -> "SegmentSet":
        seg = np.asarray(segments, np.float32).reshape(-1, 4).astype(np.float64)
        length, unit = _unit_directions(seg)
        # Directions within 1e-6 share a family (the map's are exact; float32 endpoints make
        # others differ by ~1e-8, and 1e-6 rad moves a 3 m segment's end by 3e-6 m); a
        # zero-length segment has none and goes to the general pairs, where it never hits.
        groups: list = []
        for i in range(len(seg)):
            if length[i] == 0:
                groups.append([i])
                continue
            group = next((g for g in groups if length[g[0]] > 0 and np.abs(unit[g[0]] - unit[i]).max() < 1e-6), None)
            if group is None:
                groups.append([i])
            else:
                group.append(i)
        families, general = [], []
        for members in groups:
            if len(members) < 2:
                general.extend(members)
                continue
            families.append(_line_family(seg[members], unit[members[0]]))
        return cls(tuple(families), jnp.asarray(seg[sorted(general)].reshape(-1, 4), jnp.float32))


def _unit_directions(seg):
    """(length (S,), unit direction (S, 2)) of segments (S, 4), each direction with one sign
    (x > 0, or y > 0 along the y axis) so that parallel segments share it; zero-length ones get 0."""
    d = seg[:, 2:4] - seg[:, 0:2]
    length = np.linalg.norm(d, axis=1)
    unit = d / np.where(length > 0, length, 1.0)[:, None]
    unit[(unit[:, 0] < 0) | ((unit[:, 0] == 0) & (unit[:, 1] < 0))] *= -1.0
    return length, unit


def stack_segment_sets(segment_lists) -> SegmentSet:
    """One SegmentSet for many maps: each array leaf gains a leading map axis, so
    `jax.tree.map(lambda a: a[i], stacked)` is map i's set and a traced index picks one per env.
    The families are the directions shared by two or more segments over all maps (their static
    normals are then the same for every map); a map's lines are padded with empty spans and its
    general segments with zero-length ones, which no ray hits."""
    lists = [np.asarray(s, np.float32).reshape(-1, 4).astype(np.float64) for s in segment_lists]
    if not lists:
        raise ValueError("stack_segment_sets needs at least one segment list")
    directions: list = []  # (unit, [(map, row), ...])
    for k, seg in enumerate(lists):
        length, unit = _unit_directions(seg)
        for i in range(len(seg)):
            if length[i] == 0:
                continue
            match = next((g for g in directions if np.abs(g[0] - unit[i]).max() < 1e-6), None)
            if match is None:
                directions.append((unit[i], [(k, i)]))
            else:
                match[1].append((k, i))
    shared = [(u, members) for u, members in directions if len(members) >= 2]
    in_family = {member for _, members in shared for member in members}
    families = []
    for unit, members in shared:
        per_map = [
            _line_family(lists[k][[i for m, i in members if m == k]], unit) if any(m == k for m, _ in members) else None
            for k in range(len(lists))
        ]
        lines = max(f.offset.shape[0] for f in per_map if f is not None)
        width = max(f.lo.shape[0] for f in per_map if f is not None)
        offset = np.zeros((len(lists), lines, 1), np.float32)
        lo = np.full((len(lists), width, lines, 1), np.inf, np.float32)
        hi = np.full((len(lists), width, lines, 1), -np.inf, np.float32)
        for k, f in enumerate(per_map):
            if f is None:
                continue
            n_lines, n_slots = f.offset.shape[0], f.lo.shape[0]
            offset[k, :n_lines] = np.asarray(f.offset)
            lo[k, :n_slots, :n_lines] = np.asarray(f.lo)
            hi[k, :n_slots, :n_lines] = np.asarray(f.hi)
        static = per_map[next(k for k, f in enumerate(per_map) if f is not None)]
        families.append(
            LineFamily(static.normal, static.tangent, jnp.asarray(offset), jnp.asarray(lo), jnp.asarray(hi))
        )
    general = [seg[[i for i in range(len(seg)) if (k, i) not in in_family]] for k, seg in enumerate(lists)]
    count = max(len(g) for g in general)
    padded = np.zeros((len(lists), count, 4), np.float32)  # zero-length segments at the origin: never hit
    for k, g in enumerate(general):
        padded[k, : len(g)] = g
    return SegmentSet(tuple(families), jnp.asarray(padded))


def _line_family(seg, tangent) -> LineFamily:
    normal = np.array([-tangent[1], tangent[0]])
    offsets = np.float32(seg[:, 0:2] @ normal)
    a, b = seg[:, 0:2] @ tangent, seg[:, 2:4] @ tangent
    lines: dict = {}
    for offset, lo, hi in zip(offsets, np.minimum(a, b), np.maximum(a, b)):
        lines.setdefault(float(offset), []).append((lo, hi))
    width = max(len(spans) for spans in lines.values())
    lo = np.full((width, len(lines), 1), np.inf, np.float32)
    hi = np.full((width, len(lines), 1), -np.inf, np.float32)
    for j, spans in enumerate(lines.values()):
        for k, (low, high) in enumerate(spans):
            lo[k, j, 0], hi[k, j, 0] = low, high
    static = lambda v: tuple(float(np.float32(c)) for c in v)  # noqa: E731
    return LineFamily(
        static(normal),
        static(tangent),
        jnp.asarray(list(lines), jnp.float32).reshape(-1, 1),
        jnp.asarray(lo),
        jnp.asarray(hi),
    )


def _project(x, y, unit):
    """unit . (x, y) with the static unit vector's zero and +-1 components folded away, so an
    axis-aligned family costs what the old per-axis code did."""
    terms = []
    for c, v in zip(unit, (x, y)):
        if c != 0.0:
            terms.append(v if c == 1.0 else -v if c == -1.0 else c * v)
    return terms[0] + terms[1] if len(terms) == 2 else terms[0]


def _family_hits(origin, dx, dy, family: LineFamily, max_range):
    """(L, R) distance along each ray to each line's nearest span, max_range where it misses."""
    along = _project(dx, dy, family.normal)  # (R,)
    # A ray parallel to the lines divides by NaN, so every comparison below fails: a miss.
    inv = 1.0 / jnp.where(jnp.abs(along) < _PARALLEL_EPS, jnp.nan, along)
    t = (family.offset - _project(origin[0], origin[1], family.normal)) * inv  # (L, R)
    across = _project(origin[0], origin[1], family.tangent) + t * _project(dx, dy, family.tangent)
    inside = None  # over the K span slots of a line (at most 3 on the map), not over segments
    for lo, hi in zip(family.lo, family.hi):
        slot = (across >= lo) & (across <= hi)
        inside = slot if inside is None else inside | slot
    return jnp.where((t >= 0.0) & inside, t, max_range)


def lidar_distances(origin, directions, segment_set: SegmentSet, max_range):
    """(R,) distance to the nearest hit of each unit-direction ray, max_range where none is hit."""
    dx, dy = directions[:, 0], directions[:, 1]
    hits = [_family_hits(origin, dx, dy, family, max_range) for family in segment_set.families]
    if segment_set.general.shape[0]:
        hits.append(_pair_hits(origin, directions, segment_set.general, max_range))
    if not hits:
        return jnp.full(dx.shape, max_range, dx.dtype)
    # One min over every line at once: XLA CPU reduces the concatenation in a single pass.
    return jnp.clip(jnp.min(jnp.concatenate(hits, axis=0), axis=0), 0.0, max_range)


def ray_directions(heading, num_rays):
    """(num_rays, 2) unit vectors, ray 0 along `heading`, the rest evenly spaced counter-clockwise.

    One cos/sin of the heading rotates precomputed ray angles (cheaper than num_rays of each)."""
    base = np.arange(num_rays) * (2.0 * np.pi / num_rays)
    cos_b, sin_b = jnp.asarray(np.cos(base), jnp.float32), jnp.asarray(np.sin(base), jnp.float32)
    c, s = _materialized(jnp.cos(heading), jnp.sin(heading))
    return jnp.stack([c * cos_b - s * sin_b, s * cos_b + c * sin_b], axis=1)


_SELECT = np.eye(2, 8, dtype=np.float32)


def _materialized(c, s):
    """(c, s), unchanged, through a reduce. XLA CPU fuses elementwise producers into every
    consumer, so without it the heading's cos and sin (and the wrap and kinematics before them)
    were recomputed for each of the (lines x rays) elements of the lidar kernels; a reduce's
    output is computed once per env (1.14x on a 4,096-env step). The padded width 8 keeps XLA
    from rewriting the reduce into adds, which it would fuse again."""
    cs = jnp.sum(jnp.stack([c, s])[:, None] * _SELECT, axis=1)  # the only non-zero term is itself
    return cs[0], cs[1]


def lidar_points(origin, heading, num_rays, segment_set: SegmentSet, max_range):
    """World-frame hit points (num_rays, 2) of rays from `origin`; ray 0 along `heading`."""
    directions = ray_directions(heading, num_rays)
    distances = lidar_distances(origin, directions, segment_set, max_range)
    return origin[None, :] + distances[:, None] * directions


def lidar_points_where(mask, origin, heading, num_rays, segment_set: SegmentSet, max_range):
    """`lidar_points` where `mask` is set, zeros elsewhere; under `jax.vmap` only the masked envs
    cast rays (envs/limo/masked.py). Auto-reset uses it for the fresh starts' observations."""
    return _lidar_points_where(num_rays, float(max_range))(mask, origin, heading, segment_set)


@functools.lru_cache(maxsize=None)
def _lidar_points_where(num_rays, max_range):
    return masked.compute_where(
        lambda origin, heading, segment_set: lidar_points(origin, heading, num_rays, segment_set, max_range)
    )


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


def _point_segment_distances(px, py, ax, ay, bx, by):
    """Distances from points (px, py) to the segments a -> b, elementwise (broadcast)."""
    ex, ey = bx - ax, by - ay
    length2 = ex * ex + ey * ey
    t = jnp.clip(((px - ax) * ex + (py - ay) * ey) / jnp.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    return jnp.hypot(px - (ax + t * ex), py - (ay + t * ey))


def segment_distances(p0, p1, segments):
    """(S,) the shortest distance between the move p0 -> p1 and each segment (0 where they cross):
    for two segments that do not cross it is one of the four endpoint-to-segment distances."""
    ax, ay, bx, by = segments[:, 0], segments[:, 1], segments[:, 2], segments[:, 3]
    ends = jnp.minimum(
        jnp.minimum(_point_segment_distances(p0[0], p0[1], ax, ay, bx, by),
                    _point_segment_distances(p1[0], p1[1], ax, ay, bx, by)),
        jnp.minimum(_point_segment_distances(ax, ay, p0[0], p0[1], p1[0], p1[1]),
                    _point_segment_distances(bx, by, p0[0], p0[1], p1[0], p1[1])),
    )  # fmt: skip
    return jnp.where(segment_crossings(p0, p1, segments), 0.0, ends)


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
