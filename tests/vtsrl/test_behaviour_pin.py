"""A pin of what the learner computes: a short run with a fixed seed (the default's parts in small:
demonstrations, LayerNorm critics, episodes ended on coming within the clearance of a line, moves
judged on the arc, goal relabeling, MOSEAC's scheduler) must give the carry recorded in data/pinned_carry.json.

Restructuring the code must leave this run bit-identical; a change that means to alter what is
learned rewrites the record on purpose (`PYTHONPATH=tests python tests/vtsrl/test_behaviour_pin.py
--record`) and says why in its commit. XLA compiles for the CPU it runs on, and two CPU kinds round differently from the
first update on, so the record holds one entry per CPU kind (its model name with family and model
numbers, or the name alone), each recorded from code that passed on those before it; on a CPU
without one the test is skipped, naming it. A change of what is learned starts the record again
from this CPU's entry (the last one: training came to keep a clearance from the lines). Floats
are compared to a relative 1e-6, integers exactly; `sha256` is the bit-exact digest.
"""

import hashlib
import json
import platform
import sys
from functools import partial
from pathlib import Path

import jax
import numpy as np
import pytest
from tiny_config import TINY

RECORD = Path(__file__).parent / "data" / "pinned_carry.json"
# The tests' tiny config with the default's parts switched back on; a change to tiny_config.py
# that reaches the learner moves this record too, and its commit says why.
CONFIG = dict(
    TINY,
    algo="moseac",
    updates_per_iteration=2,
    chunk_iterations=10,
    max_episode_steps=40,
    k_update=2,
    demo_fraction=0.5,
    demo_tasks_per_goal=1,
    buffer_capacity=1024,
    seed=3,
    eval_tasks=4,  # the host loop's evaluations between chunks (the carry does not depend on them)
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


def cpu_kinds() -> list:
    """This CPU's record keys, most specific first: the model name with its family and model
    numbers (one name, "AMD EPYC" say, covers generations that XLA compiles for differently, with
    AVX-512 or without), then the model name alone (the records made before the numbers were kept)."""
    fields = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    name = fields.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in fields and "model" in fields:
        return [f"{name} (family {fields['cpu family']}, model {fields['model']})", name]
    return [name]


def recorded_digest() -> dict:
    pinned = json.loads(RECORD.read_text())
    assert pinned["config"] == json.loads(json.dumps(CONFIG)), "the pin's config (or tests/tiny_config.py) changed"
    assert pinned["chunks"] == CHUNKS
    kinds = cpu_kinds()
    for kind in kinds:
        if kind in pinned["by_cpu"]:
            return pinned["by_cpu"][kind]
    pytest.skip(f"no record for this CPU ({kinds[0]}); recorded: {sorted(pinned['by_cpu'])}")


def assert_matches(now: dict, record: dict) -> None:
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


def test_a_short_fixed_seed_run_gives_the_recorded_carry():
    assert_matches(digest(pinned_carry()), recorded_digest())


def test_the_host_loop_trains_the_same_carry(tmp_path):
    """The same run through vtsrl.trainer.train (the one host loop: warm-up, chunks, evaluations
    and checkpoints between them) ends on the recorded carry: the loop adds nothing to what is
    learned, and evaluating or checkpointing between chunks changes no state."""
    from vtsrl.config import Config
    from vtsrl.trainer import train

    record = recorded_digest()
    warmup_iterations = -(-CONFIG["random_steps"] // CONFIG["num_envs"])
    iterations = warmup_iterations + CHUNKS * CONFIG["chunk_iterations"]
    config = Config(**CONFIG, total_steps=iterations * CONFIG["num_envs"])
    result = train(config, run_dir=tmp_path / "run", progress=False, tensorboard=False)
    assert int(result.state.iteration) == iterations and not result.interrupted
    assert_matches(digest(jax.device_get(result.state)), record)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    if "--record" not in sys.argv:
        print(json.dumps(digest(pinned_carry())["sha256"]))
        raise SystemExit("pass --record to write the record (only for a change meant to alter what is learned)")
    RECORD.parent.mkdir(exist_ok=True)
    pinned = json.loads(RECORD.read_text()) if RECORD.exists() else {"config": CONFIG, "chunks": CHUNKS, "by_cpu": {}}
    pinned["by_cpu"][cpu_kinds()[0]] = digest(pinned_carry())
    RECORD.write_text(json.dumps(pinned, indent=1) + "\n")
    print(f"recorded {RECORD}")
