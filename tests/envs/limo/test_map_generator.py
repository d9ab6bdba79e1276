"""Generated arenas: each passes every map check, the same seed gives the same arena, and the env
drives on one; `python -m train maps` writes them and never overwrites."""

import numpy as np
import pytest

from envs.limo.arena import load_arena, validate
from envs.limo.map_generator import generate_arena, generate_arenas


@pytest.fixture(scope="module")
def arenas():
    return generate_arenas(8, seed=100)


def test_every_generated_arena_passes_the_map_checks(arenas):
    for arena in arenas:
        validate(arena)  # raises naming the item otherwise
        assert len(arena.goals) >= 4 and len(arena.regions) >= 2


def test_the_same_seed_gives_the_same_arena_and_others_differ(arenas):
    assert generate_arena(100) == arenas[0]
    assert len({a.content_hash() for a in arenas}) == len(arenas)


def test_the_env_drives_on_a_generated_arena(arenas):
    # a map file like a user's
    import tempfile
    from pathlib import Path

    import jax
    import jax.numpy as jnp

    from envs.limo import LimoConfig, LimoEnv
    from envs.limo.arena import write_arena

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "a.json"
        write_arena(path, arenas[1])
        env = LimoEnv(LimoConfig(map=str(path), dynamics="kinematic", distance="geodesic"))
        state = jax.jit(env.reset)(jax.random.PRNGKey(0))
        state = jax.jit(env.step)(state, jnp.zeros(3))
    np.testing.assert_array_equal(env.goals, np.asarray(arenas[1].goals, np.float32))
    assert np.isfinite(np.asarray(state.obs)).all() and env.geodesic_field.distances.shape[0] == len(arenas[1].goals)


def test_the_maps_command_writes_valid_files_and_refuses_to_overwrite(tmp_path, capsys):
    from train.cli import main

    assert main(["maps", "--count", "2", "--seed", "7", "--out", str(tmp_path)]) == 0
    files = sorted(tmp_path.glob("*.json"))
    assert [f.name for f in files] == ["generated-7.json", "generated-8.json"]
    assert load_arena(files[0]) == generate_arena(7)
    with pytest.raises(SystemExit, match="refusing to overwrite 2 map file"):
        main(["maps", "--count", "2", "--seed", "7", "--out", str(tmp_path)])
