"""Random arenas for training sets and held-out tests: a rectangular floor with rectangular regions
(boxes, and walls that leave corridors), goals and a start in the free space, every one passing
envs.limo.arena.validate (drawn again until it does).

    generate_arena(seed) -> Arena        generate_arenas(count, seed) -> [Arena, ...]

Pure NumPy and seeded: the same seed gives the same arena on any machine.
"""

import numpy as np

from envs.limo.arena import Arena, ArenaError, validate

# Floors from a small lab's to the paper's and a little beyond, in m.
FLOOR_SIDES = (2.4, 4.0)
REGIONS = (2, 5)
GOALS = (4, 8)
# Goals and the start keep this far from every line: the paper's map keeps 0.2 m.
POINT_CLEARANCE = 0.2
MAX_TRIES = 500


def _rectangle(x0, y0, x1, y1) -> tuple:
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def _round(v: float) -> float:
    return float(np.round(v, 2))  # cm: map files stay readable


def _draw(rng: np.random.Generator, name: str) -> Arena:
    width, height = (_round(rng.uniform(*FLOOR_SIDES)) for _ in range(2))
    hx, hy = width / 2, height / 2
    regions = []
    for k in range(int(rng.integers(REGIONS[0], REGIONS[1] + 1))):
        if rng.random() < 0.4:  # a wall: long and thin, along x or y
            along_x = rng.random() < 0.5
            side = width if along_x else height
            length, thickness = rng.uniform(0.6, 0.75 * side), rng.uniform(0.1, 0.25)
            sx, sy = (length, thickness) if along_x else (thickness, length)
        else:  # a box
            sx, sy = rng.uniform(0.3, 0.9, size=2)
        cx, cy = rng.uniform(-hx + sx / 2 + 0.3, hx - sx / 2 - 0.3), rng.uniform(-hy + sy / 2 + 0.3, hy - sy / 2 - 0.3)
        corners = [_round(v) for v in (cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)]
        regions.append((f"region_{k}", _rectangle(*corners)))
    points = []
    count = int(rng.integers(GOALS[0], GOALS[1] + 1)) + 1  # the start first
    margin = POINT_CLEARANCE + 0.05
    for _ in range(50 * count):
        if len(points) == count:
            break
        p = (_round(rng.uniform(-hx + margin, hx - margin)), _round(rng.uniform(-hy + margin, hy - margin)))
        if all(np.hypot(p[0] - q[0], p[1] - q[1]) >= 0.6 for q in points) and _clear(p, regions):
            points.append(p)
    return Arena(
        name=name,
        boundary=_rectangle(-hx, -hy, hx, hy),
        regions=tuple(regions),
        goals=tuple(points[1:]),
        start=points[0] if points else (0.0, 0.0),
        start_noise=0.05,
        goal_radius=0.2,
        frame=f"meters; a generated {width:.2f} x {height:.2f} m floor, origin at its centre",
    )


def _clear(p, regions) -> bool:
    """p at least POINT_CLEARANCE from every region (a point inside one is at distance 0)."""
    for _, polygon in regions:
        (x0, y0), _, (x1, y1), _ = polygon
        dx, dy = max(x0 - p[0], 0.0, p[0] - x1), max(y0 - p[1], 0.0, p[1] - y1)
        if np.hypot(dx, dy) < POINT_CLEARANCE:
            return False
    return True


def generate_arena(seed: int, name: str = None) -> Arena:
    """A random arena that passes validation: drawn from `seed` until one does."""
    rng = np.random.default_rng(seed)
    problems = []
    for _ in range(MAX_TRIES):
        arena = _draw(rng, name or f"generated-{seed}")
        if len(arena.goals) < GOALS[0]:
            continue
        try:
            validate(arena)
        except ArenaError as error:
            problems.append(str(error))
            continue
        return arena
    raise RuntimeError(f"no valid arena in {MAX_TRIES} draws from seed {seed} (last: {problems[-1:]})")


def generate_arenas(count: int, seed: int = 0) -> list:
    """`count` arenas from seeds seed, seed + 1, ...: a training set, or a held-out one from other seeds."""
    return [generate_arena(seed + k) for k in range(count)]
