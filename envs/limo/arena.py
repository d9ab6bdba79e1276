"""An arena as data: the boundary, the enclosed regions, the goals and the start, read from a JSON
file (docs/maps.md) and checked before anything is built from it.

`load_arena(path)` reads and validates a file; `validate(arena)` raises an `ArenaError` that names
the item at fault (a polygon by its name and vertex, a goal by its index) and says what is allowed.
The paper's map is the bundled `assets/maps/paper.json`, a file like any other.
"""

import dataclasses
import functools
import hashlib
import json
import math
from pathlib import Path

import numpy as np
from scipy import ndimage

MAPS_DIR = Path(__file__).parent / "assets" / "maps"
PAPER_MAP = MAPS_DIR / "paper.json"
FORMAT = "vtsrl-arena/1"
# The AgileX Limo's footprint is 0.322 x 0.220 m: a corridor narrower than its width (and a hair
# of room to steer) cannot be driven.
ROBOT_WIDTH_M = 0.22
CORRIDOR_MIN_M = 0.25
# Reachability is judged on a grid of this pitch, free cells being those at least half the robot's
# width from every line.
REACH_CELL_M = 0.02


class ArenaError(ValueError):
    """A map file or arena that cannot be used, naming the item at fault."""


@dataclasses.dataclass(frozen=True)
class Arena:
    """Meters in the arena's own frame (`frame` says how it is laid on the floor). `boundary` and
    each region are closed polygons (the last vertex joins the first); the robot drives inside the
    boundary and outside every region; lines are the polygons' edges."""

    name: str
    boundary: tuple  # ((x, y), ...)
    regions: tuple  # ((name, ((x, y), ...)), ...)
    goals: tuple  # ((x, y), ...)
    start: tuple  # (x, y)
    start_noise: float  # m, half-width of the uniform noise on each axis of the start
    goal_radius: float  # m: reached within this distance
    frame: str

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "name": self.name,
            "frame": self.frame,
            "boundary": [list(v) for v in self.boundary],
            "regions": [{"name": n, "polygon": [list(v) for v in p]} for n, p in self.regions],
            "goals": [list(g) for g in self.goals],
            "start": list(self.start),
            "start_noise": self.start_noise,
            "goal_radius": self.goal_radius,
        }

    def content_hash(self) -> str:
        """sha256 of the arena's content (not its file's spacing or key order): which map a policy
        was trained on."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    @property
    def region_polygons(self) -> tuple:
        return tuple(p for _, p in self.regions)

    # The arrays the env is built from (float32 like the env's state).
    @property
    def inner_segments(self) -> np.ndarray:
        """(E, 4) segments (x0, y0, x1, y1) of every region's edges, region by region."""
        return np.concatenate([polygon_edges(p) for p in self.region_polygons]).reshape(-1, 4)

    @property
    def outer_segments(self) -> np.ndarray:
        return polygon_edges(self.boundary)

    @property
    def all_segments(self) -> np.ndarray:
        """Every line the lidar sees: the regions' edges, then the boundary's."""
        return np.concatenate([self.inner_segments, self.outer_segments])

    @property
    def region_of_edge(self) -> np.ndarray:
        """region_of_edge[i]: the index of the region that inner segment i bounds."""
        return np.concatenate([np.full(len(p), k) for k, p in enumerate(self.region_polygons)] or [np.zeros(0, int)])

    @property
    def bounds(self) -> tuple:
        """((x_min, y_min), (x_max, y_max)) of the boundary."""
        v = np.asarray(self.boundary, np.float64)
        return tuple(v.min(0).tolist()), tuple(v.max(0).tolist())


def polygon_edges(polygon) -> np.ndarray:
    """Closed polygon -> (n, 4) float32 segments (x0, y0, x1, y1), vertex i to vertex i + 1."""
    vertices = np.asarray(polygon, dtype=np.float32)
    return np.concatenate([vertices, np.roll(vertices, -1, axis=0)], axis=1)


# ----------------------------------------------------------------------------- reading


def _point(value, where: str) -> tuple:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 2
        or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in value)
    ):
        raise ArenaError(f"{where} = {value!r}: allowed: a point [x, y] of two numbers (meters)")
    x, y = float(value[0]), float(value[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ArenaError(f"{where} = {value!r}: allowed: finite numbers")
    return (x, y)


def _polygon(value, where: str) -> tuple:
    if not isinstance(value, (list, tuple)) or len(value) < 3:
        raise ArenaError(f"{where}: allowed: a list of 3 or more vertices [x, y] (closed: the last joins the first)")
    vertices = tuple(_point(v, f"{where} vertex {i}") for i, v in enumerate(value))
    if len(vertices) > 3 and vertices[-1] == vertices[0]:  # written closed: the repeat is the same vertex
        vertices = vertices[:-1]
    return vertices


def _number(raw: dict, key: str, low: float, high: float) -> float:
    value = raw.get(key)
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not (low <= value <= high):
        raise ArenaError(f"{key} = {value!r}: allowed: a number in [{low}, {high}] (meters)")
    return float(value)


def arena_from_dict(raw, source: str = "map") -> Arena:
    if not isinstance(raw, dict):
        raise ArenaError(f"{source}: allowed: a JSON object with the keys of docs/maps.md")
    known = {"format", "name", "frame", "boundary", "regions", "goals", "start", "start_noise", "goal_radius"}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ArenaError(f"{source}: unknown key(s) {unknown}; allowed: {sorted(known)}")
    missing = sorted({"boundary", "regions", "goals", "start"} - set(raw))
    if missing:
        raise ArenaError(f"{source}: missing key(s) {missing}")
    if raw.get("format", FORMAT) != FORMAT:
        raise ArenaError(f"format = {raw['format']!r}: allowed: {FORMAT!r}")
    if not isinstance(raw["regions"], list):
        raise ArenaError("regions: allowed: a list of {name, polygon} objects (may be empty)")
    regions = []
    for k, region in enumerate(raw["regions"]):
        if isinstance(region, dict):
            name, polygon = str(region.get("name", f"region {k}")), region.get("polygon")
        else:
            name, polygon = f"region {k}", region
        regions.append((name, _polygon(polygon, f"region {name!r}")))
    names = [n for n, _ in regions]
    if len(set(names)) != len(names):
        raise ArenaError(f"regions: names must not repeat: {names}")
    if not isinstance(raw["goals"], list) or not raw["goals"]:
        raise ArenaError("goals: allowed: a non-empty list of points [x, y]")
    return Arena(
        name=str(raw.get("name", Path(source).stem)),
        boundary=_polygon(raw["boundary"], "boundary"),
        regions=tuple(regions),
        goals=tuple(_point(g, f"goal {i}") for i, g in enumerate(raw["goals"])),
        start=_point(raw["start"], "start"),
        start_noise=_number({"start_noise": raw.get("start_noise", 0.05)}, "start_noise", 0.0, 1.0),
        goal_radius=_number({"goal_radius": raw.get("goal_radius", 0.2)}, "goal_radius", 0.01, 2.0),
        frame=str(raw.get("frame", "")),
    )


def load_arena(path) -> Arena:
    """A map file, read and validated; every problem an ArenaError naming the file and the item."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except OSError as error:
        raise ArenaError(f"{path}: cannot read the map file ({error.strerror or error})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ArenaError(f"{path}: not a JSON map file ({error})") from None
    try:
        arena = arena_from_dict(raw, str(path))
        validate(arena)
    except ArenaError as error:
        raise ArenaError(f"{path}: {error}") from None
    return arena


def bundled_maps() -> list:
    """The names of the maps shipped in assets/maps/."""
    return sorted(p.stem for p in MAPS_DIR.glob("*.json"))


@functools.lru_cache(maxsize=16)
def _load_cached(path: str, file_sha256: str) -> Arena:
    return load_arena(path)


def resolve_arena(map_name: str) -> Arena:
    """A bundled map by name ("paper") or a map file by path, read and validated (cached by the
    file's bytes, so an edited file is read again)."""
    bundled = MAPS_DIR / f"{map_name}.json"
    path = bundled if bundled.exists() else Path(map_name)
    try:
        content = path.read_bytes()
    except OSError:
        raise ArenaError(f"map {map_name!r}: no such map file; bundled maps: {', '.join(bundled_maps())}") from None
    return _load_cached(str(path.resolve()), hashlib.sha256(content).hexdigest())


def map_files(names) -> tuple:
    """Map names and paths with every folder among them replaced by its *.json files (sorted)."""
    out = []
    for name in names:
        folder = Path(name)
        if not (MAPS_DIR / f"{name}.json").exists() and folder.is_dir():
            files = sorted(str(p) for p in folder.glob("*.json"))
            if not files:
                raise ArenaError(f"maps: the folder {name!r} holds no map file (*.json)")
            out += files
        else:
            out.append(str(name))
    return tuple(out)


def resolve_maps(names) -> tuple:
    """The arenas of several maps (names, files or folders of files), each read and validated."""
    return tuple(resolve_arena(name) for name in map_files(names))


def combined_hash(arenas) -> str:
    """sha256 naming a list of arenas by their contents, in order."""
    return hashlib.sha256("".join(a.content_hash() for a in arenas).encode()).hexdigest()


def write_arena(path, arena: Arena) -> None:
    Path(path).write_text(json.dumps(arena.to_dict(), indent=1) + "\n")


# ----------------------------------------------------------------------------- geometry (NumPy)


def _edges(polygon) -> np.ndarray:
    v = np.asarray(polygon, np.float64)
    return np.concatenate([v, np.roll(v, -1, axis=0)], axis=1)


def _orient(a, b, c) -> float:
    """Twice the signed area of the triangle a, b, c: > 0 when c lies left of a -> b."""
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _on_segment(a, b, c, eps=1e-12) -> bool:
    """c, known to be collinear with a -> b, lies between them."""
    return (
        min(a[0], b[0]) - eps <= c[0] <= max(a[0], b[0]) + eps
        and min(a[1], b[1]) - eps <= c[1] <= max(a[1], b[1]) + eps
    )


def _segments_cross(p, q, eps=1e-12) -> bool:
    """Whether segments p and q (x0, y0, x1, y1) share a point (touching counts)."""
    a, b, c, d = (p[0], p[1]), (p[2], p[3]), (q[0], q[1]), (q[2], q[3])
    d1, d2, d3, d4 = _orient(c, d, a), _orient(c, d, b), _orient(a, b, c), _orient(a, b, d)
    if ((d1 > eps and d2 < -eps) or (d1 < -eps and d2 > eps)) and (
        (d3 > eps and d4 < -eps) or (d3 < -eps and d4 > eps)
    ):
        return True
    return (
        (abs(d1) <= eps and _on_segment(c, d, a))
        or (abs(d2) <= eps and _on_segment(c, d, b))
        or (abs(d3) <= eps and _on_segment(a, b, c))
        or (abs(d4) <= eps and _on_segment(a, b, d))
    )


def point_segment_distances(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(..., S) distance from each point (..., 2) to each of the segments (S, 4)."""
    a, b = segments[:, :2], segments[:, 2:]
    ab = b - a
    offsets = points[..., None, :] - a  # (..., S, 2)
    t = np.clip(np.sum(offsets * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(offsets - t[..., None] * ab, axis=-1)


def _distance_to_lines(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance from each point (..., 2) to the nearest of the segments (S, 4)."""
    return np.min(point_segment_distances(points, segments), axis=-1)


def segment_distance(p, q) -> float:
    """Shortest distance between two segments (0 if they cross)."""
    if _segments_cross(p, q):
        return 0.0
    return float(
        min(
            _distance_to_lines(np.asarray(p[:2], np.float64), np.asarray([q], np.float64)),
            _distance_to_lines(np.asarray(p[2:], np.float64), np.asarray([q], np.float64)),
            _distance_to_lines(np.asarray(q[:2], np.float64), np.asarray([p], np.float64)),
            _distance_to_lines(np.asarray(q[2:], np.float64), np.asarray([p], np.float64)),
        )
    )


def points_in_polygon(xs, ys, polygon) -> np.ndarray:
    """Even-odd test of many points against one polygon."""
    xs, ys = np.asarray(xs, np.float64), np.asarray(ys, np.float64)
    inside = np.zeros(np.broadcast(xs, ys).shape, bool)
    v = np.asarray(polygon, np.float64)
    for (ax, ay), (bx, by) in zip(v, np.roll(v, -1, axis=0)):
        straddles = (ay > ys) != (by > ys)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = ax + (ys - ay) * (bx - ax) / (by - ay)
        inside ^= straddles & (xs < x_at)
    return inside


def _self_intersection(polygon):
    """(i, j) of two non-adjacent edges that meet, or None."""
    e = _edges(polygon)
    n = len(e)
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue
            if _segments_cross(e[i], e[j]):
                return i, j
    return None


def _polygon_gap(a, b) -> float:
    """Shortest distance between the edges of two polygons."""
    return min(segment_distance(p, q) for p in _edges(a) for q in _edges(b))


# ----------------------------------------------------------------------------- validation


def validate(arena: Arena) -> None:
    """Raise ArenaError naming the first item that makes `arena` unusable."""
    polygons = [("boundary", arena.boundary)] + [(f"region {n!r}", p) for n, p in arena.regions]
    for what, polygon in polygons:
        if len(set(polygon)) != len(polygon):
            raise ArenaError(f"{what}: a vertex repeats ({len(polygon)} vertices, {len(set(polygon))} distinct)")
        crossing = _self_intersection(polygon)
        if crossing is not None:
            i, j = crossing
            raise ArenaError(f"{what}: edges {i} and {j} cross (a polygon must not intersect itself)")
        v = np.asarray(polygon, np.float64)
        area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        if abs(area) < 1e-9:
            raise ArenaError(f"{what}: encloses no area (its vertices lie on one line)")
    boundary = arena.boundary
    for name, polygon in arena.regions:
        xs, ys = np.asarray(polygon).T
        outside = ~points_in_polygon(xs, ys, boundary)
        if outside.any():
            k = int(np.argmax(outside))
            raise ArenaError(f"region {name!r}: vertex {k} {polygon[k]} lies outside the boundary")
        gap = _polygon_gap(polygon, boundary)
        if gap < CORRIDOR_MIN_M:
            problem = (
                "touches or crosses the boundary" if gap == 0 else f"leaves a corridor of {gap:.3f} m to the boundary"
            )
            raise ArenaError(
                f"region {name!r}: {problem}; allowed: a gap of >= {CORRIDOR_MIN_M} m "
                f"(the robot is {ROBOT_WIDTH_M} m wide)"
            )
    for i, (name_a, a) in enumerate(arena.regions):
        for name_b, b in arena.regions[i + 1 :]:
            gap = _polygon_gap(a, b)
            inside = points_in_polygon(*np.asarray(a).T, b).any() or points_in_polygon(*np.asarray(b).T, a).any()
            if gap == 0 or inside:
                raise ArenaError(f"regions {name_a!r} and {name_b!r} overlap or touch; allowed: disjoint regions")
            if gap < CORRIDOR_MIN_M:
                raise ArenaError(
                    f"regions {name_a!r} and {name_b!r} leave a corridor of {gap:.3f} m; allowed: >= "
                    f"{CORRIDOR_MIN_M} m (the robot is {ROBOT_WIDTH_M} m wide)"
                )
    lines = np.concatenate([_edges(p) for _, p in polygons])
    points = [("start", arena.start)] + [(f"goal {i}", g) for i, g in enumerate(arena.goals)]
    for what, (x, y) in points:
        if not points_in_polygon(x, y, boundary):
            raise ArenaError(f"{what} {(x, y)} lies outside the boundary")
        for name, polygon in arena.regions:
            if points_in_polygon(x, y, polygon):
                raise ArenaError(f"{what} {(x, y)} lies inside region {name!r}")
        clearance = float(_distance_to_lines(np.array([x, y]), lines))
        if clearance < ROBOT_WIDTH_M / 2:
            raise ArenaError(
                f"{what} {(x, y)} is {clearance:.3f} m from a line; allowed: >= {ROBOT_WIDTH_M / 2} m (half the robot)"
            )
    if len(set(arena.goals)) != len(arena.goals):
        raise ArenaError(f"goals repeat: {list(arena.goals)}")
    unreachable = unreachable_goals(arena)
    if unreachable:
        raise ArenaError(
            f"goal(s) {unreachable} cannot be reached from the start: the regions close every way there "
            f"for a robot {ROBOT_WIDTH_M} m wide"
        )


def unreachable_goals(arena: Arena, cell: float = REACH_CELL_M) -> list:
    """Indices of the goals that no path of the robot's half-width clearance joins to the start
    (connected components of the free grid)."""
    v = np.asarray(arena.boundary, np.float64)
    lo, hi = v.min(0), v.max(0)
    xs = np.arange(lo[0], hi[0] + cell, cell)
    ys = np.arange(lo[1], hi[1] + cell, cell)
    gx, gy = np.meshgrid(xs, ys)
    free = points_in_polygon(gx, gy, arena.boundary)
    for polygon in arena.region_polygons:
        free &= ~points_in_polygon(gx, gy, polygon)
    # keep half the robot's width from every line: distance to the nearest line, per cell
    lines = np.concatenate([_edges(arena.boundary)] + [_edges(p) for p in arena.region_polygons])
    nearest = _distance_to_lines(np.stack([gx, gy], -1), lines)
    free &= nearest >= ROBOT_WIDTH_M / 2
    labels, _ = ndimage.label(free)

    def label_at(point):
        j = int(np.clip(np.rint((point[0] - lo[0]) / cell), 0, len(xs) - 1))
        i = int(np.clip(np.rint((point[1] - lo[1]) / cell), 0, len(ys) - 1))
        window = labels[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2]
        found = window[window > 0]
        return int(np.bincount(found).argmax()) if found.size else 0

    start = label_at(arena.start)
    return [i for i, g in enumerate(arena.goals) if start == 0 or label_at(g) != start]
