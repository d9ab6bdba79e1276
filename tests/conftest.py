import os
import sys

# One XLA compilation cache for the whole run, shared by both pytest workers and by the processes
# tests start (they inherit the environment): the suite builds the same small learners and envs
# in many tests, and compiling them is most of its time. A cached program is the compiled one,
# so results are the same bit for bit. Set before JAX is imported; a run may name its own.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".pytest_cache", "jax")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
# No size cap: with one, every write lists and stats the whole cache folder to evict by age, so a
# suite of a few thousand programs slowed as it went (its later tests ran 2-3x slower than alone).
# The suite's cache is tens of megabytes.
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", "-1")

# The NumPy reference sits beside the env's tests, the tiny learner config beside this file; both
# imported by name whatever pytest's import mode.
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "envs", "limo"))
sys.path.insert(0, os.path.dirname(__file__))


import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _trace_afresh_in_mutation_stats():
    """mutmut's stats run learns which tests reach a mutated function from the calls it sees, and
    runs only those tests against that function's mutants. A function inside a jitted program is
    called only when the program is traced, which jit's caches do once per process: every later
    test that runs the same program would count as not reaching it. So in that run (and only
    there), every test starts with empty caches and traces afresh."""
    if os.environ.get("MUTANT_UNDER_TEST") == "stats":
        import jax

        jax.clear_caches()
    yield
