"""The scope of the learner tests' shared fixtures: built once per module, except in mutmut's
stats run.

mutmut learns which tests reach a mutated function from the calls it sees during each test, and
runs only those against the function's mutants. A module-scoped fixture calls `make_learner` in the
first test that uses it only, so every later test of the module would count as reaching nothing in
it and would never be run against its mutants. In the stats run (and only there) each test builds
its own."""

import os


def module_except_in_mutation_stats(fixture_name, config) -> str:
    return "function" if os.environ.get("MUTANT_UNDER_TEST") == "stats" else "module"
