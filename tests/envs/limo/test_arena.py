"""Map files: the paper's map as a file like any other, and each bad map refused naming its item."""

import copy
import json

import numpy as np
import pytest

from envs.limo import map_data
from envs.limo.arena import (
    PAPER_MAP,
    ArenaError,
    arena_from_dict,
    load_arena,
    points_in_polygon,
    unreachable_goals,
    validate,
    write_arena,
)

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


# ----------------------------------------------------------------------------- the env on another map


@pytest.fixture(scope="module")
def hallway_env():
    from envs.limo import LimoConfig, LimoEnv

    return LimoEnv(LimoConfig(map="hallway", dynamics="kinematic", distance="geodesic", random_start_fraction=0.5))


def test_the_env_is_built_from_the_map_it_is_given(hallway_env):
    arena = load_arena(PAPER_MAP.parent / "hallway.json")
    np.testing.assert_array_equal(hallway_env.goals, np.asarray(arena.goals, np.float32))
    assert hallway_env.num_goals == 6 and hallway_env.config.goal_radius == arena.goal_radius
    assert hallway_env.geodesic_field.origin == (-2.0, -1.2)


def test_the_lines_and_regions_are_the_maps(hallway_env):
    """Moves judged against the hallway's lines: into its middle wall is a region entered, along
    its lower lane nothing, past its right-hand boundary out of the map."""
    import jax.numpy as jnp

    def events(p0, p1):
        out, line, region = hallway_env.move_events(jnp.asarray(p0), jnp.asarray(p1))
        return bool(out), bool(line), bool(region)

    assert events((0.0, -0.3), (0.0, 0.0)) == (False, True, True)
    assert events((-1.5, -0.3), (1.5, -0.3)) == (False, False, False)
    assert events((1.8, -0.7), (2.1, -0.7))[0] is True


def test_the_geodesic_distance_goes_around_the_maps_wall(hallway_env):
    """From the start to the upper-left goal the shortest way passes the wall's left end, bending
    at its corners (-1.7, -0.15) and (-1.7, 0.15): 2 * sqrt(0.2^2 + 0.55^2) + 0.3 m (a hand
    computation), where the straight line is 1.4 m; to within the field's grid interpolation."""
    import jax.numpy as jnp

    from envs.limo.geodesic import geodesic_distance

    around = 2 * np.hypot(0.2, 0.55) + 0.3
    got = float(geodesic_distance(hallway_env.geodesic_field, 4, jnp.asarray([-1.5, -0.7])))
    assert got == pytest.approx(around, abs=0.02) and got > 1.4 + 0.05


def test_exploring_starts_lie_in_the_maps_free_space(hallway_env):
    arena = hallway_env.arena
    starts = np.asarray(hallway_env._map.free_starts, np.float64)
    (x0, y0), (x1, y1) = arena.bounds
    assert starts[:, 0].min() >= x0 and starts[:, 0].max() <= x1 and starts[:, 1].min() >= y0
    assert starts[:, 1].max() > 0.5 and starts[:, 0].max() > 1.5  # the upper lane and the turn too
    for polygon in arena.region_polygons:
        assert not points_in_polygon(starts[:, 0], starts[:, 1], polygon).any()


def test_a_map_name_that_is_neither_bundled_nor_a_file_is_refused():
    from envs.limo.arena import resolve_arena

    with pytest.raises(ArenaError, match=r"map 'atrium': no such map file; bundled maps: hallway, paper"):
        resolve_arena("atrium")


def test_the_training_config_takes_a_map_and_refuses_a_bad_one_naming_it(tmp_path):
    from vtsrl.algorithms import env_config
    from vtsrl.config import Config

    assert Config().map == "paper" and env_config(Config(map="hallway")).map == "hallway"
    with pytest.raises(ValueError, match=r"config field 'map' = 'atrium': map 'atrium': no such map file"):
        Config(map="atrium")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(with_changes(start=[2.5, 0.0])))
    with pytest.raises(ValueError, match=r"config field 'map' = .*bad\.json: start \(2\.5, 0\.0\) lies outside"):
        Config(map=str(bad))


def test_a_policy_records_the_map_it_was_trained_on():
    from vtsrl.onnx_export import metadata_props

    meta = {"algo": "moseac", "static_hash": "h", "version": "v", "obs_size": 49, "action_size": 3}
    meta.update(d_min=0.02, d_max=0.5, fixed_duration=None, hidden_sizes=[8])
    props = metadata_props(
        {**meta, "map": "hallway", "map_hash": load_arena(PAPER_MAP.parent / "hallway.json").content_hash()}
    )
    assert props["map"] == "hallway" and props["map_sha256"] == resolve_hallway_hash()
    assert metadata_props(meta)["map"] == "paper" and metadata_props(meta)["map_sha256"] == ""


def resolve_hallway_hash() -> str:
    from envs.limo.arena import resolve_arena

    return resolve_arena("hallway").content_hash()


def test_a_map_files_content_is_part_of_the_configs_hash(tmp_path):
    """A run on a map file resumes and exports only against the same content: editing the file
    changes the static hash (the checkpoint then refuses it); the paper's map leaves the hash of
    runs from before maps were files unchanged."""
    from vtsrl.config import Config

    path = tmp_path / "lab.json"
    path.write_text(json.dumps(SIMPLE))
    before = Config(map=str(path)).static_hash()
    path.write_text(json.dumps(with_changes(goals=[[-1.0, -1.0], [1.5, 1.4]])))
    assert Config(map=str(path)).static_hash() != before
    assert Config().static_hash() == Config(map="paper").static_hash() != before
