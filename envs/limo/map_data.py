"""The Limo map of the MOSEAC paper (meters, 3 x 3 m frame centred on the map), as NumPy arrays
read from its map file, assets/maps/paper.json (envs.limo.arena).

Kept as NumPy so the env, the geodesic precomputation and the tests all read one source; the env
turns them into JAX constants when it is built.
"""

import numpy as np

from envs.limo.arena import PAPER_MAP, load_arena

PAPER = load_arena(PAPER_MAP)

# The four enclosed regions, as closed polygons (paper, table tab:zone). Their edges are exactly the
# 20 inner yellow-line segments, in the paper's order; the start sits in the mouth of the first,
# a C shape opening to +x.
REGION_POLYGONS = PAPER.region_polygons
# Outer boundary: an octagon with cut corners (from the authors' code; the paper gives none).
OUTER_POLYGON = PAPER.boundary
GOALS = np.array(PAPER.goals, dtype=np.float32)
START = np.array(PAPER.start, dtype=np.float32)
START_NOISE = PAPER.start_noise  # U(-noise, noise) on each axis


INNER_SEGMENTS = PAPER.inner_segments  # (20, 4)
OUTER_SEGMENTS = PAPER.outer_segments  # (8, 4)
ALL_SEGMENTS = PAPER.all_segments  # (28, 4): what the lidar sees
# INNER_REGION_OF_EDGE[i] = index of the region polygon that inner segment i bounds.
INNER_REGION_OF_EDGE = PAPER.region_of_edge
NUM_REGIONS = len(REGION_POLYGONS)

assert INNER_SEGMENTS.shape == (20, 4) and OUTER_SEGMENTS.shape == (8, 4) and GOALS.shape == (8, 2)
