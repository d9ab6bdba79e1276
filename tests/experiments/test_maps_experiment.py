"""The held-out arenas experiment: its map sets are the generator's (a changed file is refused, never
overwritten), held out from training, and its table counts clean success per arena."""

import types

import numpy as np
import pytest

from envs.limo.arena import ArenaError, load_arena, write_arena
from envs.limo.map_generator import generate_arena
from experiments.maps import run


@pytest.fixture
def small_sets(tmp_path, monkeypatch):
    monkeypatch.setattr(run, "TRAIN_DIR", tmp_path / "train")
    monkeypatch.setattr(run, "HELD_OUT_DIR", tmp_path / "held_out")
    monkeypatch.setattr(run, "TRAIN_COUNT", 2)
    monkeypatch.setattr(run, "HELD_OUT_COUNT", 2)
    return tmp_path


def test_the_map_sets_are_the_generators_and_a_changed_file_is_refused(small_sets):
    run.write_map_sets()
    held = sorted((small_sets / "held_out").glob("*.json"))
    assert [p.stem for p in held] == ["generated-0", "generated-1"]
    assert load_arena(held[0]).content_hash() == generate_arena(0).content_hash()
    run.write_map_sets()  # again: the files are there and the same
    other = generate_arena(5)
    write_arena(held[0], other)  # a hand-edited (here: another) arena under the same name
    with pytest.raises(ArenaError, match="is not the arena seed"):
        run.write_map_sets()
    assert load_arena(held[0]).content_hash() == other.content_hash()  # left as the user left it


def test_an_arena_in_both_sets_is_refused(small_sets, monkeypatch):
    monkeypatch.setattr(run, "TRAIN_SEED", 1)  # training seeds 1, 2 overlap held-out seeds 0, 1
    with pytest.raises(ArenaError, match="also in the training set"):
        run.write_map_sets()


def test_per_map_rates_and_the_table():
    arenas = [types.SimpleNamespace(name=n, goals=g) for n, g in (("generated-10", [0, 1]), ("generated-2", [0]))]
    env = types.SimpleNamespace(arenas=arenas, goal_maps=np.array([0, 0, 1]), num_goals=3)
    # tasks on goals 0, 1 (arena 0) and 2 (arena 1); clean = success with no line touched
    per_task = {
        "goal_index": np.array([0, 1, 2, 2, 0]),
        "success": np.array([True, True, True, False, True]),
        "line_steps": np.array([0, 1, 0, 0, 0]),
        "arc_line_steps": np.array([0, 0, 0, 0, 1]),
        "steps": np.array([4, 9, 6, 500, 7]),
        "time": np.array([2.0, 3.0, 2.5, 9.0, 1.0]),
    }
    result = run.per_map(per_task, env)
    assert result["per_map"] == {"generated-10": pytest.approx(1 / 3), "generated-2": 0.5}
    assert result["clean_success"] == pytest.approx(2 / 5) and result["tasks"] == 5
    assert result["energy_mean"] == pytest.approx((4 + 6) / 2) and result["time_mean"] == pytest.approx(2.25)
    text = run.table({"a": result}, env)
    assert text.index("generated-2 |") < text.index("generated-10 |")  # natural order
    assert "| **all** | 3 | **0.400** |" in text
