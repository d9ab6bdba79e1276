"""Sweeps: a vmapped run equals the single run of its (value, seed); one compilation for any values;
memory planning and grouping; resume; outputs; the CLI refuses fields that are not sweepable.

Every sweep here has the same static config and 4 runs per group, so the vmapped programs compile
once for the whole module (plus one single-run compilation for the comparison with train())."""

import csv
import dataclasses
import json
import math

import jax
import numpy as np
import pytest
import tiny_config
from stopped_at_once import loop_signalled_in_chunk

from train.sweep import main as sweep_main
from vtsrl import checkpoint
from vtsrl.config import SWEEPABLE, Config
from vtsrl.evaluation import make_evaluator
from vtsrl.sweep import (
    CARRIES_ALIVE,
    Sweep,
    available_memory,
    fit_group_size,
    plan_groups,
    programs,
    run_configs,
    run_sweep,
    static_config,
)
from vtsrl.trainer import train

# Short episodes and k_update=2 so that MOSEAC's scheduler acts within the budget and psi matters.
TINY = dict(tiny_config.TINY, k_update=2, max_episode_steps=10, buffer_capacity=2048)
CONFIG = Config(algo="moseac", total_steps=8 * (8 + 40), **TINY)  # warmup 8 + 2 chunks
PSIS = (1e-4, 0.05)
SWEEP = Sweep("psi", PSIS, (0, 1))
# what differs between a run's rows by design: timing
TIMING = {"wall_seconds", "env_steps_per_second"}


def _rows(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def _run_rows(rows, run):
    return [{k: v for k, v in r.items() if k not in TIMING | {"run"}} for r in rows if r["run"] == run]


def _assert_close_rows(ours, theirs, rtol=1e-4, atol=1e-5):
    assert len(ours) == len(theirs) > 0
    for a, b in zip(ours, theirs):
        for key, expected in b.items():
            if key in TIMING:
                continue
            assert key in a, key
            np.testing.assert_allclose(a[key], expected, rtol=rtol, atol=atol, equal_nan=True, err_msg=key)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    return run_sweep(CONFIG, SWEEP, run_dir=tmp_path_factory.mktemp("sweep") / "straight", progress=False)


def test_sweep_runs_equal_single_runs(straight, tmp_path):
    rows = _rows(straight.run_dir)
    assert {(r["run"], r["psi"], r["seed"]) for r in rows} == {(i, v, s) for i, (v, s) in enumerate(SWEEP.runs)}
    # psi reached the compiled program: the two values end on different alpha_m
    alpha_m = [e["alpha_m"] for e in straight.evaluations]
    assert min(alpha_m[2:]) > max(alpha_m[:2]) + 0.04
    # run 3 = (psi 0.05, seed 1), trained alone by the single-run host loop
    single = train(
        dataclasses.replace(CONFIG, psi=0.05, seed=1), run_dir=tmp_path / "single", progress=False, tensorboard=False
    )
    _assert_close_rows(_run_rows(rows, 3), _rows(tmp_path / "single"))
    ours = straight.evaluations[3]
    for key in ("clean_success_rate", "energy_mean", "time_mean", "return_mean"):
        assert ours[key] == pytest.approx(single.evaluation[key], rel=1e-4, abs=1e-5, nan_ok=True)
    np.testing.assert_allclose(ours["alpha_m"], float(single.state.scheduler.alpha_m), rtol=1e-6)
    params = jax.tree.map(lambda x: x[3], straight.states[0].sac.actor_params)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(single.state.sac.actor_params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)


def test_memory_estimate_is_the_carry_and_outputs_are_complete(straight):
    state = straight.states[0]
    actual = sum(np.asarray(x).nbytes for x in jax.tree.leaves(state)) // len(SWEEP.runs)
    assert straight.memory["bytes_per_run"] == actual
    assert 0 < straight.memory["replay_bytes_per_run"] < actual
    d = straight.run_dir
    with open(d / "results.csv") as f:
        table = list(csv.DictReader(f))
    assert [row["psi"] for row in table] == ["0.0001", "0.05"] and all(row["seeds"] == "2" for row in table)
    for row, value in zip(table, PSIS):
        runs = [e for e in straight.evaluations if e["psi"] == value]
        success = [e["clean_success_rate"] for e in runs]
        assert float(row["clean_success_mean"]) == pytest.approx(np.mean(success))
        assert float(row["clean_success_std"]) == pytest.approx(np.std(success, ddof=1))
        assert float(row["alpha_m_mean"]) == pytest.approx(np.mean([e["alpha_m"] for e in runs]))
    best = max(straight.table, key=lambda r: (r["clean_success_mean"], -np.nan_to_num(r["energy_mean"], nan=np.inf)))
    assert straight.best == best["psi"]
    assert f"best psi: {best['psi']:g}" in (d / "results.md").read_text()
    for name in ("learning_curves.png", "final_vs_psi.png", "policies/run-003.npz"):
        assert (d / name).stat().st_size > 1000, name
    evaluation = json.loads((d / "evals" / "run-000.json").read_text())
    assert evaluation["tasks"] == 16 and len(evaluation["per_task"]["success"]) == 16
    # every run met the same tasks
    goals = {
        tuple(json.loads((d / "evals" / f"run-{r:03d}.json").read_text())["per_task"]["goal_index"]) for r in range(4)
    }
    assert len(goals) == 1


def test_the_sweeps_evaluation_of_each_run_is_the_single_runs_to_the_bit(straight):
    """Each run of a sweep is evaluated by the single run's own evaluator program, one run after
    another, so a sweep's figures are what a single run reports for the same policy: caught here,
    runs mixed up or evaluated on other tasks. (Vmapped over runs, the default networks' batched
    matmuls also rounded differently from the single run's, by more than 1e-4 in a task's time or
    return; these small ones happen not to.)"""
    progs = programs(static_config(CONFIG))
    params = straight.states[0].sac.actor_params
    swept = jax.device_get(progs.evaluate(params))
    single = jax.jit(make_evaluator(progs.learner.env, progs.learner.sac.actor, CONFIG.eval_seed, CONFIG.eval_tasks))
    for run in range(len(SWEEP.runs)):
        alone = jax.device_get(single(jax.tree.map(lambda x: x[run], params)))
        for key, value in alone.items():
            np.testing.assert_array_equal(swept[key][run], value, err_msg=f"run {run}: {key}")


def _cli_flags() -> list:
    """CONFIG as `train sweep` flags: the same static config, so the CLI's sweeps reuse the programs."""
    flags = ["--algo", "moseac", "--steps", str(CONFIG.total_steps)]
    for name, value in TINY.items():
        flags += [f"--{name.replace('_', '-')}", ",".join(map(str, value)) if isinstance(value, tuple) else str(value)]
    return flags


def _cache_sizes():
    progs = programs(static_config(CONFIG))
    return {name: getattr(progs, name)._cache_size() for name in ("init", "warmup", "chunk", "evaluate")}


def test_other_values_do_not_recompile(straight, tmp_path):
    before = _cache_sizes()
    assert before == {"init": 1, "warmup": 1, "chunk": 1, "evaluate": 1}
    other = run_sweep(
        dataclasses.replace(CONFIG, gamma=0.9),
        Sweep("psi", (3e-3, 0.2), (5, 6)),
        run_dir=tmp_path / "other",
        progress=False,
    )
    assert _cache_sizes() == before
    assert other.evaluations[2]["alpha_m"] > other.evaluations[0]["alpha_m"]


def test_grouped_sweep_equals_one_group(straight, tmp_path):
    """7 runs with room for 4 per group (by the compiled programs' peak for 4, which the first sweep
    measured): 2 groups of 4, the second padded; same program, same results."""
    values = (0.05, 3e-4, 1e-3, 3e-3, 1e-2, 2e-2, 1e-4)
    grouped = run_sweep(
        CONFIG,
        Sweep("psi", values, (0,)),
        run_dir=tmp_path / "grouped",
        progress=False,
        memory_budget=straight.memory["compiled_peak_bytes"] + 1,
    )
    assert (grouped.memory["groups"], grouped.memory["group_size"]) == (2, 4)
    assert grouped.memory["compiled_peak_bytes"] == straight.memory["compiled_peak_bytes"]
    assert _cache_sizes()["chunk"] == 1
    rows = _rows(grouped.run_dir)
    # (psi 0.05, seed 0) ran in group 1 and (psi 1e-4, seed 0) in the padded group 2
    for ours, theirs in ((0, 2), (6, 0)):
        # one run's slot differs between the groups; the carry agrees to float32 rounding, and so do
        # the logged means, except the shaped reward's: a sum of +-25 terms that cancel to ~0.1, where
        # float32 accumulation in another vector lane shows at 1e-6 absolute
        ours_rows, theirs_rows = _run_rows(rows, ours), _run_rows(_rows(straight.run_dir), theirs)
        drop = lambda rs: [{k: v for k, v in r.items() if k != "mean_shaped_reward"} for r in rs]
        _assert_close_rows(drop(ours_rows), drop(theirs_rows), rtol=1e-6, atol=1e-7)
        for a, b in zip(ours_rows, theirs_rows):
            np.testing.assert_allclose(a["mean_shaped_reward"], b["mean_shaped_reward"], rtol=0, atol=1e-5)
    assert len({r["run"] for r in rows}) == 7  # the padding run is not reported


def test_resume_is_bit_exact(straight, tmp_path):
    short = dataclasses.replace(CONFIG, total_steps=8 * (8 + 20))  # 1 chunk
    run_sweep(short, SWEEP, run_dir=tmp_path / "resumed", progress=False)
    resumed = run_sweep(CONFIG, SWEEP, run_dir=tmp_path / "resumed", resume=True, progress=False)
    for a, b in zip(jax.tree.leaves(straight.states[0]), jax.tree.leaves(resumed.states[0])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    strip = lambda rows: [{k: v for k, v in r.items() if k not in TIMING} for r in rows]
    assert json.dumps(strip(_rows(resumed.run_dir))) == json.dumps(strip(_rows(straight.run_dir)))
    with pytest.raises(checkpoint.CheckpointMismatch, match="values"):
        run_sweep(CONFIG, Sweep("psi", (1e-4, 0.07), (0, 1)), run_dir=tmp_path / "resumed", resume=True, progress=False)
    with pytest.raises(FileExistsError):
        run_sweep(CONFIG, SWEEP, run_dir=tmp_path / "resumed", progress=False)


def test_a_second_signal_inside_a_chunk_leaves_the_last_checkpoint_and_the_resume_ends_bit_exact(
    straight, tmp_path, monkeypatch, capsys
):
    """The sweep's chunk is donated the stacked carries: stopped at once inside chunk 2, nothing is
    saved over chunk 1's checkpoint (whose carry is gone), and the resume ends as the sweep left alone."""
    import vtsrl.sweep.run as sweep_module

    monkeypatch.setattr(sweep_module, "run_chunks", loop_signalled_in_chunk(sweep_module.run_chunks, 2))
    stopped = run_sweep(CONFIG, SWEEP, run_dir=tmp_path / "resumed", progress=False)
    monkeypatch.undo()
    assert stopped.interrupted and "the last checkpoint" in capsys.readouterr().out
    assert checkpoint.latest_step(tmp_path / "resumed" / "checkpoints") == 28  # chunk 1's
    resumed = run_sweep(CONFIG, SWEEP, run_dir=tmp_path / "resumed", resume=True, progress=False)
    for a, b in zip(jax.tree.leaves(straight.states[0]), jax.tree.leaves(resumed.states[0]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_time_limit_stops_with_a_checkpoint_and_resume_finishes(straight, tmp_path):
    stopped = run_sweep(CONFIG, SWEEP, run_dir=tmp_path / "stopped", progress=False, max_seconds=0.0)
    assert stopped.best is None and stopped.table is None
    assert int(stopped.states[0].iteration[0]) == 8  # warmup done, no chunk
    assert checkpoint.latest_step(tmp_path / "stopped" / "checkpoints") == 8
    finished = run_sweep(CONFIG, SWEEP, run_dir=tmp_path / "stopped", resume=True, progress=False)
    assert finished.best == straight.best
    _assert_close_rows(_run_rows(_rows(finished.run_dir), 1), _run_rows(_rows(straight.run_dir), 1), rtol=0, atol=0)


def test_cli_sweeps_alpha_max_with_no_cap(straight, tmp_path, capsys):
    flags = _cli_flags()
    assert (
        sweep_main(
            [
                "--field",
                "alpha_max",
                "--values",
                "1.02",
                "none",
                "--seeds",
                "2",
                "--psi",
                "0.05",
                "--run-dir",
                str(tmp_path / "cli"),
                *flags,
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "stacked carries need" in out and "best alpha_max:" in out
    assert _cache_sizes()["chunk"] == 1  # flags gave the same static config as the other sweeps
    summary = json.loads((tmp_path / "cli" / "summary.json").read_text())
    capped, uncapped = summary["table"]
    assert capped["alpha_max"] == 1.02 and uncapped["alpha_max"] is None
    assert capped["alpha_m_mean"] <= 1.02 + 1e-6 < uncapped["alpha_m_mean"]


@pytest.mark.parametrize("field", ["num_envs", "seed", "hidden_sizes", "learning_rate"])
def test_field_that_is_not_sweepable_is_refused(field, capsys):
    with pytest.raises(ValueError, match="sweepable fields: " + ", ".join(SWEEPABLE)):
        Sweep(field, (1.0, 2.0), (0,))
    assert sweep_main(["--field", field, "--values", "1", "2"]) == 2
    assert "sweepable fields: " + ", ".join(SWEEPABLE) in capsys.readouterr().err and "psi" in SWEEPABLE


def test_bad_values_are_refused_naming_the_field(capsys):
    with pytest.raises(ValueError, match="psi"):
        run_configs(CONFIG, Sweep("psi", (1e-4, -1.0), (0,)))
    with pytest.raises(ValueError, match="repeat"):
        Sweep("psi", (1e-4, 1e-4), (0,))
    with pytest.raises(ValueError, match="numbers only"):
        Sweep("gamma", (0.9, None), (0,))
    assert sweep_main(["--field", "psi", "--values", "1e-4", "--psi", "1e-3"]) == 2
    assert "swept field" in capsys.readouterr().err


def test_the_compiled_peak_holds_at_least_the_carries_and_is_what_the_plan_reports(straight):
    """XLA's peak for the group must cover the stacked carries the chunk is donated (it holds them
    whole); the reported carries per run are that peak over the carries' own bytes."""
    m = straight.memory
    stacked = m["group_size"] * m["bytes_per_run"]
    assert m["compiled_peak_bytes"] >= stacked
    assert m["carries_per_run"] == pytest.approx(m["compiled_peak_bytes"] / stacked)


def test_cli_plan_prints_the_grouping_and_trains_nothing_and_a_budget_too_small_is_refused(straight, tmp_path, capsys):
    flags = _cli_flags()
    run_dir = tmp_path / "planned"
    sweep = ["--field", "psi", "--values", "1e-4", "0.05", "--seeds", "2", "--run-dir", str(run_dir), "--plan"]
    assert sweep_main(sweep + flags) == 0
    out = capsys.readouterr().out
    peak = straight.memory["compiled_peak_bytes"] / 2**20
    assert f"the compiled programs hold {peak:,.1f} MiB at most for a group of 4" in out and "1 group(s) of 4" in out
    assert not run_dir.exists()
    assert sweep_main(sweep + flags + ["--memory-mib", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "one run needs" in err and "only 0.5 MiB available" in err


def test_fit_group_size_keeps_a_plan_that_fits_and_shrinks_one_that_does_not():
    """Against a peak of 10 + 100 K bytes for a group of K: a first plan that fits is measured once
    and kept; one that does not is shrunk to the largest size that fits (here 4: 410 <= 450 < 510);
    a single run that does not fit is refused, naming what it needs."""
    measured = []

    def peak_of(size):
        measured.append(size)
        return 10 + 100 * size

    assert fit_group_size(8, 4, peak_of, 450) == (2, 4, 410) and measured == [4]
    measured.clear()
    assert fit_group_size(8, 8, peak_of, 450) == (2, 4, 410) and measured == [8, 4]
    with pytest.raises(MemoryError, match="compiled programs need .* available"):
        fit_group_size(3, 1, lambda size: 110 * size, 100)


def test_plan_groups_takes_the_fewest_balanced_groups():
    assert plan_groups(5, 10, 10 * CARRIES_ALIVE * 5) == (1, 5)
    assert plan_groups(7, 10, 10 * CARRIES_ALIVE * 4) == (2, 4)
    assert plan_groups(9, 10, 10 * CARRIES_ALIVE * 4 + 5) == (3, 3)  # not 4 + 4 + 1
    for runs in range(1, 30):
        for fits in range(1, 12):
            groups, size = plan_groups(runs, 10, 10 * CARRIES_ALIVE * fits)
            assert size <= fits and groups * size >= runs and groups == math.ceil(runs / fits)
    with pytest.raises(MemoryError, match="buffer_capacity"):
        plan_groups(3, 10, 10)


def test_available_memory_is_positive():
    free, what = available_memory()
    assert free > 2**20 and what
