"""A pin of what the learner computes: a short run with a fixed seed (the default's parts in small:
demonstrations, LayerNorm critics, episodes ended on entering a region, moves judged on the arc,
goal relabeling, MOSEAC's scheduler) must give the carry recorded in data/pinned_carry.json.

Restructuring the code must leave this run bit-identical; a change that means to alter what is
learned rewrites the record on purpose (`python tests/test_behaviour_pin.py --record`) and says why
in its commit. Floats are compared to a relative 1e-6 (the record is of one CPU; another's XLA
build may round differently), integers exactly; `sha256` is the bit-exact digest on the machine
that recorded it.
"""

import hashlib
import json
import sys
from functools import partial
from pathlib import Path

import jax
import numpy as np
import pytest

RECORD = Path(__file__).parent / "data" / "pinned_carry.json"
CONFIG = dict(
    algo="moseac",
    dynamics="kinematic",
    num_envs=8,
    updates_per_iteration=2,
    hidden_sizes=(32, 32),
    batch_size=32,
    random_steps=64,
    chunk_iterations=10,
    max_episode_steps=40,
    k_update=2,
    demo_fraction=0.5,
    demo_tasks_per_goal=1,
    buffer_capacity=1024,
    seed=3,
)
CHUNKS = 2


def pinned_carry():
    from vtsrl.config import Config, HParams
    from vtsrl.learner import make_learner

    config = Config(**CONFIG)
    learner = make_learner(config)
    hp = HParams.from_config(config)
    state = jax.jit(learner.init)(jax.random.PRNGKey(config.seed), hp)
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(state, hp)
    chunk = jax.jit(partial(learner.run_chunk, learn=True))
    for _ in range(CHUNKS):
        state, _ = chunk(state, hp)
    return jax.device_get(state)


def digest(state) -> dict:
    """Per leaf (by its path): dtype, shape, and the float64 sum and sum of squares; and the sha256
    of every leaf's bytes in order."""
    leaves = {}
    sha = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]:
        a = np.asarray(leaf)
        if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            a = np.asarray(jax.random.key_data(leaf))
        sha.update(a.tobytes())
        wide = a.astype(np.float64)
        leaves[jax.tree_util.keystr(path)] = {
            "dtype": str(a.dtype),
            "shape": list(a.shape),
            "sum": float(wide.sum()),
            "sum_sq": float((wide**2).sum()),
        }
    return {"leaves": leaves, "sha256": sha.hexdigest()}


def test_a_short_fixed_seed_run_gives_the_recorded_carry():
    record = json.loads(RECORD.read_text())
    assert record["config"] == json.loads(json.dumps(CONFIG)) and record["chunks"] == CHUNKS
    now = digest(pinned_carry())
    assert sorted(now["leaves"]) == sorted(record["leaves"]), "the carry's structure changed"
    for name, want in record["leaves"].items():
        got = now["leaves"][name]
        assert (got["dtype"], got["shape"]) == (want["dtype"], want["shape"]), name
        exact = not (want["dtype"].startswith("float") or want["dtype"].startswith("bfloat"))
        for key in ("sum", "sum_sq"):
            if exact:
                assert got[key] == want[key], (name, key)
            else:
                assert got[key] == pytest.approx(want[key], rel=1e-6, abs=1e-9), (name, key)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    if "--record" not in sys.argv:
        print(json.dumps(digest(pinned_carry())["sha256"]))
        raise SystemExit("pass --record to write the record (only for a change meant to alter what is learned)")
    RECORD.parent.mkdir(exist_ok=True)
    RECORD.write_text(json.dumps({"config": CONFIG, "chunks": CHUNKS, **digest(pinned_carry())}, indent=1) + "\n")
    print(f"recorded {RECORD}")
