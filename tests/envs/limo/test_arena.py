"""Map files: the paper's map as a file like any other, and each bad map refused naming its item."""

import copy
import json

import numpy as np
import pytest

from envs.limo import map_data
from envs.limo.arena import PAPER_MAP, ArenaError, arena_from_dict, load_arena, unreachable_goals, validate, write_arena

# A small valid arena: a 4 x 4 m square, one square region, two goals.
SIMPLE = {
    "format": "vtsrl-arena/1",
    "name": "simple",
    "frame": "meters, origin at the centre",
    "boundary": [[-2, -2], [2, -2], [2, 2], [-2, 2]],
    "regions": [{"name": "block", "polygon": [[0.5, 0.5], [1.0, 0.5], [1.0, 1.0], [0.5, 1.0]]}],
    "goals": [[-1.0, -1.0], [1.5, 1.5]],
    "start": [0.0, -1.0],
    "start_noise": 0.05,
    "goal_radius": 0.2,
}


def with_changes(**changes) -> dict:
    raw = copy.deepcopy(SIMPLE)
    raw.update(changes)
    return raw


def refused(raw, match: str):
    with pytest.raises(ArenaError, match=match):
        validate(arena_from_dict(raw))


def test_the_paper_map_file_holds_the_papers_map():
    """Against the paper's table of zones, written out here: 4 regions with 8 + 4 + 4 + 4 edges, the
    octagon with cut corners, the 8 goals and the start in the C's mouth."""
    arena = load_arena(PAPER_MAP)
    assert [len(p) for p in arena.region_polygons] == [8, 4, 4, 4]
    assert arena.region_polygons[2] == ((0.5, 0.0), (1.0, 0.0), (1.0, 1.0), (0.5, 1.0))
    assert arena.boundary[0] == (1.4, -1.2) and len(arena.boundary) == 8
    assert sorted(arena.goals) == sorted(
        [(1.2, 1.2), (1.2, -1.2), (-1.2, 1.2), (-1.2, -1.2), (1.2, 0.0), (0.0, 1.2), (-1.2, 0.0), (0.0, -1.2)]
    )
    assert arena.start == (-0.2, -0.5) and arena.start_noise == 0.05 and arena.goal_radius == 0.2
    # and the env's arrays are those of the file
    assert map_data.INNER_SEGMENTS.shape == (20, 4)
    np.testing.assert_array_equal(map_data.GOALS, np.asarray(arena.goals, np.float32))


def test_the_content_hash_names_the_content_not_the_files_layout(tmp_path):
    arena = load_arena(PAPER_MAP)
    raw = json.loads(PAPER_MAP.read_text())
    reordered = tmp_path / "reordered.json"
    reordered.write_text(json.dumps(dict(reversed(list(raw.items())))))  # other key order, no indent
    assert load_arena(reordered).content_hash() == arena.content_hash()
    raw["goals"][0] = [1.19, 1.2]
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps(raw))
    assert load_arena(moved).content_hash() != arena.content_hash()


def test_a_written_arena_reads_back_equal(tmp_path):
    arena = arena_from_dict(SIMPLE)
    write_arena(tmp_path / "a.json", arena)
    assert load_arena(tmp_path / "a.json") == arena


def test_a_polygon_written_closed_is_the_same_polygon():
    closed = with_changes(boundary=SIMPLE["boundary"] + [SIMPLE["boundary"][0]])
    assert arena_from_dict(closed).boundary == arena_from_dict(SIMPLE).boundary


def test_files_that_are_not_map_files_are_refused_naming_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ArenaError, match=r"bad\.json: not a JSON map file"):
        load_arena(bad)
    with pytest.raises(ArenaError, match=r"missing\.json: cannot read"):
        load_arena(tmp_path / "missing.json")
    bad.write_text(json.dumps(with_changes(goals=[[0.0, 0.0, 1.0]])))
    with pytest.raises(ArenaError, match=r"bad\.json: goal 0 = \[0\.0, 0\.0, 1\.0\]"):
        load_arena(bad)


@pytest.mark.parametrize(
    "raw, match",
    [
        (with_changes(colour="yellow"), r"unknown key\(s\) \['colour'\]"),
        ({k: v for k, v in SIMPLE.items() if k != "start"}, r"missing key\(s\) \['start'\]"),
        (with_changes(format="other/2"), r"format = 'other/2'"),
        (with_changes(goals=[]), r"goals: allowed: a non-empty list"),
        (with_changes(goals=[[-1.0, "x"]]), r"goal 0 = \[-1\.0, 'x'\]"),
        (with_changes(start=[float("nan"), 0.0]), r"start = \[nan, 0\.0\]: allowed: finite"),
        (with_changes(regions=[{"name": "thin", "polygon": [[0, 0], [1, 0]]}]), r"region 'thin': allowed: a list of 3"),
        (with_changes(goal_radius=0.0), r"goal_radius = 0\.0: allowed"),
        (
            with_changes(regions=[{"name": "a", "polygon": [[0, 0], [1, 0], [1, 1]]}] * 2),
            r"names must not repeat",
        ),
    ],
)
def test_malformed_map_items_are_refused_by_name(raw, match):
    with pytest.raises(ArenaError, match=match):
        arena_from_dict(raw)


def test_a_self_intersecting_region_is_refused():
    bowtie = [[0.5, 0.5], [1.2, 1.2], [1.2, 0.5], [0.5, 1.2]]
    refused(with_changes(regions=[{"name": "bowtie", "polygon": bowtie}]), r"region 'bowtie': edges 0 and 2 cross")


def test_a_degenerate_polygon_is_refused():
    flat = [[0.5, 0.5], [1.0, 0.5], [1.5, 0.5]]
    refused(with_changes(regions=[{"name": "flat", "polygon": flat}]), r"region 'flat': encloses no area")


def test_a_region_beyond_the_boundary_is_refused():
    out = [[1.5, 1.5], [2.5, 1.5], [2.5, 1.8], [1.5, 1.8]]
    refused(
        with_changes(regions=[{"name": "out", "polygon": out}]), r"region 'out': vertex 1 \(2\.5, 1\.5\) lies outside"
    )


def test_a_region_too_close_to_the_boundary_is_refused():
    near = [[1.0, -0.5], [1.9, -0.5], [1.9, 0.0], [1.0, 0.0]]  # 0.1 m from x = 2
    refused(with_changes(regions=[{"name": "near", "polygon": near}]), r"region 'near': leaves a corridor of 0\.100 m")


def test_overlapping_regions_are_refused():
    regions = SIMPLE["regions"] + [{"name": "other", "polygon": [[0.8, 0.8], [1.3, 0.8], [1.3, 1.3], [0.8, 1.3]]}]
    refused(with_changes(regions=regions), r"regions 'block' and 'other' overlap")


def test_a_corridor_narrower_than_the_robot_is_refused():
    regions = SIMPLE["regions"] + [{"name": "other", "polygon": [[1.15, 0.5], [1.5, 0.5], [1.5, 1.0], [1.15, 1.0]]}]
    refused(with_changes(regions=regions), r"regions 'block' and 'other' leave a corridor of 0\.150 m")


def test_points_outside_the_map_or_in_a_region_or_on_a_line_are_refused():
    refused(with_changes(start=[2.5, 0.0]), r"start \(2\.5, 0\.0\) lies outside the boundary")
    refused(with_changes(goals=[[-1.0, -1.0], [0.75, 0.75]]), r"goal 1 \(0\.75, 0\.75\) lies inside region 'block'")
    refused(with_changes(goals=[[-1.0, -1.0], [1.05, 0.75]]), r"goal 1 \(1\.05, 0\.75\) is 0\.050 m from a line")
    refused(with_changes(goals=[[-1.0, -1.0], [-1.0, -1.0]]), r"goals repeat")


def test_a_goal_in_a_pocket_the_robot_cannot_enter_is_refused():
    """A C-shaped region whose pocket (0.92 x 0.72 m) opens through a mouth 0.2 m wide: a goal in
    the middle of the pocket has room, but no path of the robot's width (0.22 m) leads in."""
    c_shape = [[0.0, 0.0], [1.2, 0.0], [1.2, 0.4], [1.06, 0.4], [1.06, 0.14], [0.14, 0.14], [0.14, 0.86],
               [1.06, 0.86], [1.06, 0.6], [1.2, 0.6], [1.2, 1.0], [0.0, 1.0]]  # fmt: skip
    raw = with_changes(regions=[{"name": "c", "polygon": c_shape}], goals=[[-1.0, -1.0], [0.6, 0.5]])
    assert unreachable_goals(arena_from_dict(raw)) == [1]
    refused(raw, r"goal\(s\) \[1\] cannot be reached from the start")
    wide = copy.deepcopy(raw)  # the same pocket with a 0.4 m mouth: reachable
    wide_mouth = [[0.0, 0.0], [1.2, 0.0], [1.2, 0.3], [1.06, 0.3], [1.06, 0.14], [0.14, 0.14], [0.14, 0.86],
                  [1.06, 0.86], [1.06, 0.7], [1.2, 0.7], [1.2, 1.0], [0.0, 1.0]]  # fmt: skip
    wide["regions"][0]["polygon"] = wide_mouth
    assert unreachable_goals(arena_from_dict(wide)) == []


def test_the_example_in_docs_is_a_valid_map(tmp_path):
    docs = (PAPER_MAP.parents[4] / "docs" / "maps.md").read_text()
    example = docs.split("```json\n", 1)[1].split("```", 1)[0]
    (tmp_path / "example.json").write_text(example)
    assert load_arena(tmp_path / "example.json").name == "paper"
