"""The Limo map of the MOSEAC paper (meters, 3 x 3 m frame centred on the map), as NumPy arrays.

Kept as NumPy so the env, the geodesic precomputation and the tests all read one source; the env
turns them into JAX constants when it is built.
"""

import numpy as np

# The four enclosed regions, as closed polygons (paper, table tab:zone). Their edges are exactly the
# 20 inner yellow-line segments, in the paper's order.
REGION_POLYGONS = (
    # zone_left_down: a C shape opening to +x; the start sits in its mouth.
    ((0.0, 0.0), (-1.0, 0.0), (-1.0, -1.0), (0.0, -1.0), (0.0, -0.75), (-0.57, -0.75), (-0.57, -0.3), (0.0, -0.3)),
    ((0.0, 0.4), (0.0, 1.0), (-1.0, 1.0), (-1.0, 0.4)),  # zone_left_up
    ((0.5, 0.0), (1.0, 0.0), (1.0, 1.0), (0.5, 1.0)),  # zone_right_up
    ((0.5, -1.0), (0.5, -0.5), (1.0, -0.5), (1.0, -1.0)),  # zone_right_down
)

# Outer boundary: an octagon with cut corners (from the authors' code; the paper gives none).
OUTER_POLYGON = (
    (1.4, -1.2),
    (1.2, -1.4),
    (-1.2, -1.4),
    (-1.4, -1.2),
    (-1.4, 1.2),
    (-1.2, 1.4),
    (1.2, 1.4),
    (1.4, 1.2),
)

GOALS = np.array(
    [(1.2, 1.2), (1.2, -1.2), (-1.2, 1.2), (-1.2, -1.2), (1.2, 0.0), (0.0, 1.2), (-1.2, 0.0), (0.0, -1.2)],
    dtype=np.float32,
)

START = np.array((-0.2, -0.5), dtype=np.float32)
START_NOISE = 0.05  # U(-0.05, 0.05) on each axis


def polygon_edges(polygon) -> np.ndarray:
    """Closed polygon -> (n, 4) segments (x0, y0, x1, y1), vertex i to vertex i + 1."""
    vertices = np.asarray(polygon, dtype=np.float32)
    return np.concatenate([vertices, np.roll(vertices, -1, axis=0)], axis=1)


INNER_SEGMENTS = np.concatenate([polygon_edges(p) for p in REGION_POLYGONS])  # (20, 4)
OUTER_SEGMENTS = polygon_edges(OUTER_POLYGON)  # (8, 4)
ALL_SEGMENTS = np.concatenate([INNER_SEGMENTS, OUTER_SEGMENTS])  # (28, 4): what the lidar sees
# INNER_REGION_OF_EDGE[i] = index of the region polygon that inner segment i bounds.
INNER_REGION_OF_EDGE = np.concatenate([np.full(len(p), k) for k, p in enumerate(REGION_POLYGONS)])
NUM_REGIONS = len(REGION_POLYGONS)

assert INNER_SEGMENTS.shape == (20, 4) and OUTER_SEGMENTS.shape == (8, 4) and GOALS.shape == (8, 2)
