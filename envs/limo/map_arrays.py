"""The arrays the env reads from its arena (lines, regions, start, exploring starts), for one map, or
for many stacked on a leading map axis so that each env of one compiled program drives its own.

Stacked maps are padded to the largest: extra lines are zero-length segments (no move crosses one,
no ray hits one, no point-in-polygon ray straddles one) and extra regions have no edges (no point
is inside them), so padding needs no mask; a map's exploring starts are padded by repeating its
first and counted, so a draw picks among its own.
"""

from typing import Optional, Union

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.limo import geometry
from envs.limo.arena import Arena
from envs.limo.geodesic import free_start_points


@struct.dataclass
class MapArrays:
    inner: jnp.ndarray  # (E, 4) the regions' edges
    outer: jnp.ndarray  # (B, 4) the boundary's edges
    lidar: geometry.SegmentSet  # every line, as the lidar casts against them
    region_onehot: jnp.ndarray  # (R, E): 1 where edge e bounds region r
    outer_onehot: jnp.ndarray  # (1, B)
    start: jnp.ndarray  # (2,)
    start_noise: Union[float, jnp.ndarray]  # m, half-width of the start's noise on each axis
    free_starts: Optional[jnp.ndarray]  # (F, 2) exploring starts (None without them)
    free_count: Union[int, jnp.ndarray]  # how many of free_starts are the map's own

    def select(self, index) -> "MapArrays":
        """Map `index` of a stacked set (a traced index: each env its own under vmap)."""
        return jax.tree.map(lambda a: a[index], self)


def map_arrays(arena: Arena, goals, exploring_starts: bool) -> MapArrays:
    """One map's arrays, as constants of the compiled step."""
    free = jnp.asarray(free_start_points(goals, arena=arena)) if exploring_starts else None
    return MapArrays(
        inner=jnp.asarray(arena.inner_segments),
        outer=jnp.asarray(arena.outer_segments),
        lidar=geometry.SegmentSet.from_segments(arena.all_segments),
        region_onehot=jnp.asarray(np.eye(len(arena.regions), dtype=np.float32)[arena.region_of_edge].T),
        outer_onehot=jnp.ones((1, len(arena.outer_segments)), jnp.float32),
        start=jnp.asarray(np.asarray(arena.start, np.float32)),
        start_noise=arena.start_noise,
        free_starts=free,
        free_count=None if free is None else int(free.shape[0]),
    )


def _padded(arrays, rows: int) -> np.ndarray:
    """(len(arrays), rows, ...) with each array's rows first and zeros after."""
    out = np.zeros((len(arrays), rows) + arrays[0].shape[1:], np.float32)
    for k, a in enumerate(arrays):
        out[k, : len(a)] = a
    return out


def stacked_map_arrays(arenas, exploring_starts: bool) -> MapArrays:
    """Every arena's arrays on a leading map axis, padded to the largest (see the module's note)."""
    inner = [a.inner_segments.reshape(-1, 4) for a in arenas]
    outer = [a.outer_segments for a in arenas]
    edges, sides = max(len(e) for e in inner), max(len(b) for b in outer)
    regions = max(len(a.regions) for a in arenas)
    onehot = np.zeros((len(arenas), regions, edges), np.float32)
    for k, a in enumerate(arenas):
        onehot[k, a.region_of_edge, np.arange(len(a.region_of_edge))] = 1.0
    free, count = None, None
    if exploring_starts:
        points = [free_start_points(np.asarray(a.goals, np.float32), arena=a) for a in arenas]
        most = max(len(p) for p in points)
        free = jnp.asarray(np.stack([np.concatenate([p, np.repeat(p[:1], most - len(p), 0)]) for p in points]))
        count = jnp.asarray([len(p) for p in points], jnp.int32)
    return MapArrays(
        inner=jnp.asarray(_padded(inner, edges)),
        outer=jnp.asarray(_padded(outer, sides)),
        lidar=geometry.stack_segment_sets([a.all_segments for a in arenas]),
        region_onehot=jnp.asarray(onehot),
        outer_onehot=jnp.ones((len(arenas), 1, sides), jnp.float32),
        start=jnp.asarray(np.asarray([a.start for a in arenas], np.float32)),
        start_noise=jnp.asarray([a.start_noise for a in arenas], jnp.float32),
        free_starts=free,
        free_count=count,
    )
