"""The benchmark report machinery (tables, rows, plot, registry) on made-up figures: no timing."""

import json

import numpy as np
import pytest

bench_main = pytest.importorskip("benchmarks.__main__")
bench_report = pytest.importorskip("benchmarks.report")


def test_markdown_tables_group_rows_by_columns():
    rows = {"a": {"x": 1.5, "y": 2}, "b": {"x": 12345.6, "y": 0.001}, "c": {"gflops": 99.0}}
    text = bench_report.markdown_tables(rows)
    tables = text.split("\n\n")
    assert len(tables) == 2
    assert tables[0].splitlines()[0] == "| | x | y |" and "| b | 12,346 | 0.001 |" in tables[0]
    assert tables[1].splitlines()[2] == "| c | 99 |"


def test_flatten_and_dynamics_rows():
    nested = {
        "matmul_gflops": 100.0,
        "transformer_mflop_per_step": 25.5,
        "transformer": {256: {"one_call": 900.0, "chunk_128": 1000.0}},
        "transformer_best": {256: {"steps_per_s": 1000.0, "variant": "chunk_128", "roofline_fraction": 0.26}},
        "mlp": {256: 5e4},
        "kinematic": {256: 7e5},
    }
    rows = bench_report.dynamics_rows(nested)
    assert rows["transformer, 256 envs"]["steps_per_s"] == 1000.0
    assert rows["transformer, 256 envs"]["steps_per_s (chunk_128)"] == 1000.0
    assert rows["mlp, 256 envs"] == {
        "series": "mlp",
        "num_envs": 256,
        "steps_per_s": 5e4,
        "steps_per_s_per_roofline_gflops": 500.0,
    }
    flat = bench_report.flatten({"a": 1, "b": {"c": 2}, "d": {"e": {"f": 3}}})
    assert flat == {"summary": {"a": 1}, "b": {"c": 2}, "d / e": {"f": 3}}


def test_main_writes_the_report(tmp_path, monkeypatch):
    fake = {
        "row 1": {"series": "kinematic", "num_envs": 256, "steps_per_s": 1e6},
        "row 2": {"series": "kinematic", "num_envs": 4096, "steps_per_s": 2e6},
    }
    monkeypatch.setattr(bench_main, "REGISTRY", {"fake": lambda quick: fake, "broken": lambda quick: 1 / 0})
    assert bench_main.main(["--only", "fake", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["results"]["fake"] == fake and "load_average_start" in report["context"]
    assert "| row 2 | kinematic | 4,096 | 2,000,000 |" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "throughput.png").stat().st_size > 0
    # a failing benchmark is reported, the others still written, and the exit status says so
    assert bench_main.main(["--only", "fake,broken", "--out", str(tmp_path)]) == 1
    assert "ZeroDivisionError" in (tmp_path / "report.md").read_text()
    with pytest.raises(SystemExit):
        bench_main.main(["--only", "nonsense", "--out", str(tmp_path)])


def test_bench_env_rows_run():
    """The env benchmark's code path on a tiny case (one device, 2 envs, one repeat)."""
    from benchmarks import bench_env
    from benchmarks.roofline import Roofline

    roofline = Roofline(n=128)
    rows = bench_env.env_rows((2,), repeats=1, device_counts=(1,), roofline=roofline)
    (row,) = rows.values()
    assert row["num_envs"] == 2 and row["steps_per_s"] > 0 and 0 < row["roofline_fraction"]
    (pair,) = bench_env.pair_row(1, roofline).values()
    assert pair["ns_per_pair"] > 0


def test_bench_map_set_rows_run():
    """The many-maps row on a tiny case (4 envs, the paper's map and one generated): both envs timed,
    the ratio taken against the one-map env."""
    from benchmarks import bench_env
    from benchmarks.roofline import Roofline

    rows = bench_env.map_set_rows(1, Roofline(n=128), num_envs=4, size=2)
    one, many = rows["kinematic, 4 envs, one map"], rows["kinematic, 4 envs, 2 maps"]
    assert one["vs_one_map"] == 1 and many["steps_per_s"] > 0
    assert many["vs_one_map"] == pytest.approx(many["steps_per_s"] / one["steps_per_s"], abs=1e-3)


def test_gpu_check_without_a_gpu_says_so_and_exits_0():
    """`python -m benchmarks.gpu` (make bench-gpu) on a CPU-only jax: a line saying so, exit 0."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks.gpu"], cwd=root, env=env, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "no GPU found" in result.stdout


def test_peer_is_registered():
    assert "peer" in bench_main.REGISTRY


def test_roofline_pairs_each_timed_call_with_one_sample():
    from benchmarks.roofline import Roofline

    roofline, calls = Roofline(n=64), []
    timed = lambda: calls.append(1) or 0.4
    pairs = roofline.paired(timed, repeats=2, min_seconds=1.0)  # 3 calls reach 1.2 s
    assert len(pairs) == len(calls) == 3 and all(s == 0.4 and g > 0 for s, g in pairs)
    assert len(roofline.paired(timed, repeats=5, min_seconds=1.0)) == 5


def test_the_soak_counts_nonfinite_values_and_draws_wild_actions():
    import jax
    import jax.numpy as jnp

    from benchmarks.bench_soak import nonfinite, wild_actions

    tree = {"a": jnp.asarray([1.0, jnp.nan, jnp.inf, -jnp.inf]), "b": jnp.asarray([3]), "c": (jnp.zeros(2),)}
    assert int(nonfinite(tree)) == 3
    actions = np.asarray(wild_actions(jax.random.PRNGKey(0), (4000, 3)))
    assert np.isnan(actions).any() and np.isinf(actions).any() and (np.abs(actions) == 1e6).any()
    inside = np.abs(actions) <= 1
    assert 0.4 < inside.mean() < 0.7 and (actions[inside] < 0).any() and (actions[inside] > 0).any()
