"""Many maps in one env: each map's lines, regions, geodesic field and starts stacked and padded,
every env driving on its goal's map exactly as the single-map env of that map drives."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import numpy_reference as ref
import pytest

from envs.limo import LimoEnv, geometry
from envs.limo.arena import ArenaError, map_files, resolve_arena, write_arena
from envs.limo.config import LimoConfig
from envs.limo.geodesic import build_geodesic_field, geodesic_distance, stack_geodesic_fields
from envs.limo.map_generator import generate_arenas
from vtsrl.config import Config

RULES = dict(dynamics="kinematic", distance="geodesic", random_start_fraction=0.5, line_check="chord_and_arc")


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A folder of two generated arenas (walls and boxes, other sizes than the paper's)."""
    folder = tmp_path_factory.mktemp("maps")
    for arena in generate_arenas(2, seed=7):
        write_arena(folder / f"{arena.name}.json", arena)
    return folder


@pytest.fixture(scope="module")
def many(generated):
    return LimoEnv(LimoConfig(maps=("paper", "hallway", str(generated)), auto_reset=False, **RULES))


def test_a_folder_stands_for_its_map_files_and_an_empty_one_is_refused(generated, tmp_path):
    assert map_files(("paper", str(generated))) == ("paper", *sorted(str(p) for p in generated.glob("*.json")))
    with pytest.raises(ArenaError, match="holds no map file"):
        map_files((str(tmp_path),))


def test_the_goal_table_names_each_goals_map(many):
    expected = np.concatenate([np.full(len(a.goals), k) for k, a in enumerate(many.arenas)])
    np.testing.assert_array_equal(many.goal_maps, expected)
    np.testing.assert_allclose(many.goals, np.concatenate([np.asarray(a.goals) for a in many.arenas]), atol=1e-6)
    assert len(many.arenas) == 4 and many.map_hash != many.arenas[0].content_hash()


def test_stacked_lidar_is_each_maps_own(generated):
    """Rays cast against the stacked set, map by map, equal the NumPy reference on that map's lines
    (families shared across maps, padded lines and zero-length padding segments never hit)."""
    arenas = [
        resolve_arena("paper"),
        resolve_arena("hallway"),
        *(resolve_arena(p) for p in map_files((str(generated),))),
    ]
    stacked = geometry.stack_segment_sets([a.all_segments for a in arenas])
    rng = np.random.default_rng(0)
    for k, arena in enumerate(arenas):
        own = stacked.__class__(
            jax.tree.map(lambda a: a[k], stacked.families), stacked.general[k]
        )  # map k's slice, as select() takes it
        (x0, y0), (x1, y1) = arena.bounds
        for _ in range(6):
            origin = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            heading = rng.uniform(-np.pi, np.pi)
            got = geometry.lidar_points(jnp.asarray(origin, jnp.float32), heading, 20, own, 4.0)
            _, want = ref.lidar(origin, heading, segments=arena.all_segments.astype(np.float64), num_rays=20)
            np.testing.assert_allclose(np.asarray(got), want, atol=2e-4)


def test_stacked_geodesic_field_reads_each_maps_field(generated):
    arenas = [resolve_arena("paper"), *(resolve_arena(p) for p in map_files((str(generated),)))]
    fields = [build_geodesic_field(np.asarray(a.goals, np.float32), cells=61, arena=a) for a in arenas]
    stacked = stack_geodesic_fields(fields)
    rng = np.random.default_rng(1)
    first = 0
    for arena, field in zip(arenas, fields):
        (x0, y0), (x1, y1) = arena.bounds
        for g in range(len(arena.goals)):
            # inside the map, and beyond it where the single grid clamps and the padded one repeats its edge
            for point in rng.uniform([x0 - 0.3, y0 - 0.3], [x1 + 0.3, y1 + 0.3], size=(8, 2)):
                want = geodesic_distance(field, g, jnp.asarray(point, jnp.float32))
                got = geodesic_distance(stacked, first + g, jnp.asarray(point, jnp.float32))
                np.testing.assert_allclose(float(got), float(want), rtol=1e-4, atol=1e-4)
        first += len(arena.goals)


def test_each_env_drives_on_its_goals_map_as_the_single_map_env(many, generated):
    """Random actions from every goal of every map: the many-map env's observations, rewards,
    ends and line events equal those of each map's own env until the episode ends."""
    steps = 25
    goals = jnp.arange(many.num_goals)
    keys = jax.random.split(jax.random.PRNGKey(3), many.num_goals)
    actions = jax.random.uniform(jax.random.PRNGKey(9), (steps, many.num_goals, 3), minval=-1, maxval=1)

    def rollout(env, keys, goals, actions):
        def body(state, action):
            nxt = jax.vmap(env.step)(state, action)
            return nxt, (nxt.obs, nxt.reward, nxt.done, nxt.metrics["crossed_line"], nxt.metrics["in_region"])

        start = jax.vmap(env.reset_to_goal)(keys, goals)
        return start.obs, jax.lax.scan(body, start, actions)[1]

    start, trace = jax.jit(lambda k, g, a: rollout(many, k, g, a))(keys, goals, actions)
    events = 0
    for k, arena in enumerate(many.arenas):
        rows = np.nonzero(many.goal_maps == k)[0]
        single = LimoEnv(dataclasses.replace(many.config, maps=(), map=_name_or_path(arena, generated)))
        own_start, own = jax.jit(lambda k_, g, a: rollout(single, k_, g, a))(
            keys[rows], jnp.arange(len(rows)), actions[:, rows]
        )
        np.testing.assert_allclose(np.asarray(own_start), np.asarray(start)[rows], atol=1e-5)
        done = np.asarray(own[2])
        live = np.cumsum(done, axis=0) - done == 0  # up to and including each episode's last step
        for got, want in zip(trace, own):
            got, want = np.asarray(got)[:, rows], np.asarray(want)
            np.testing.assert_allclose(got[live], want[live], atol=1e-4)
        events += int(np.asarray(own[3])[live].sum() + np.asarray(own[4])[live].sum())
    assert events > 0  # some moves touched a line: the regions' padding was exercised


def test_resets_start_on_the_goals_map_and_relabelled_goals_stay_on_it(generated):
    env = LimoEnv(LimoConfig(maps=("paper", "hallway", str(generated)), **RULES))
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 512))
    goal_index = np.asarray(states.pipeline_state.goal_index)
    x, y = np.asarray(states.pipeline_state.pose.x), np.asarray(states.pipeline_state.pose.y)
    assert len(set(env.goal_maps[goal_index])) == len(env.arenas)  # every map drawn
    for k, arena in enumerate(env.arenas):
        on = env.goal_maps[goal_index] == k
        inside = ref.winding_number(np.stack([x[on], y[on]], 1), np.asarray(arena.boundary)) != 0
        assert inside.all(), arena.name  # starts (fixed and exploring) lie inside the goal's own map
    u = jnp.linspace(0.0, 0.999, 7)
    for g in range(env.num_goals):
        picked = np.asarray(jax.vmap(env.same_map_goal, in_axes=(None, 0))(g, u))
        assert set(env.goal_maps[picked]) == {env.goal_maps[g]}
        assert len(set(picked)) == min(7, int((env.goal_maps == env.goal_maps[g]).sum()))


def test_config_names_maps_in_its_errors(tmp_path):
    with pytest.raises(ValueError, match="'maps'.*holds no map file"):
        Config(maps=(str(tmp_path),))
    with pytest.raises(ValueError, match="'maps'.*no such map file"):
        Config(maps=("paper", "no-such-map"))
    with pytest.raises(ValueError, match="'map'.*when maps is set"):
        Config(map="hallway", maps=("paper",))
    with pytest.raises(ValueError, match="goals.*None when maps is set"):
        LimoConfig(maps=("paper",), goals=((0.0, 0.0),))
    assert Config(maps=("paper", "hallway")).static_hash() != Config(maps=("paper",)).static_hash()
    assert Config(maps=["hallway"]).maps == ("hallway",)


def _name_or_path(arena, generated) -> str:
    return arena.name if arena.name in ("paper", "hallway") else str(generated / f"{arena.name}.json")
