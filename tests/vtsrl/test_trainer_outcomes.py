"""What `vtsrl.trainer.train` decides from its evaluations: which policy is kept as policy_best.npz
and eval_best.json, when --target-success stops the run, and which checkpoint a resume restores.

The evaluations' headline figures are scripted (the real evaluator runs, then its success rate and
worst goal's success are replaced), so every decision is known in advance; one run and one resume
of it serve all the checks."""

import json
import math

import jax
import numpy as np
import pytest
from tiny_config import TINY

from vtsrl import checkpoint, trainer
from vtsrl.config import Config

TINY = dict(TINY, hidden_sizes=(16, 16), chunk_iterations=10, eval_tasks=8, max_episode_steps=40)
WARMUP = 8  # iterations: max(ceil(64 / 8), ceil(32 / 8))
# (success_rate, min_goal_success) of evaluations 1..6 of the first run, then of the resumed run
SCRIPT = [(0.2, 0.0), (0.6, 0.1), (0.6, 0.1), (0.5, 0.9), (0.9, 0.5), (0.8, 0.75), (0.1, 0.1), (0.1, 0.1)]
TARGET_SUCCESS, TARGET_MIN_GOAL = 0.8, 0.75


def _flatten(tree, prefix=""):
    out = {}
    for name, value in tree.items():
        key = f"{prefix}/{name}" if prefix else name
        out.update(_flatten(value, key) if hasattr(value, "items") else {key: np.asarray(value)})
    return out


def _scripted(summary: dict, success: float, min_goal: float) -> dict:
    """The summary with every success-rate figure set to `success` and every worst-goal figure to
    `min_goal` (whichever of them, plain or clean, the trainer ranks by)."""
    return {
        k: success if k.endswith("success_rate") else min_goal if k.endswith("min_goal_success") else v
        for k, v in summary.items()
    }


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("outcomes") / "run"
    seen = []  # per evaluation: (actor params, eval_best.json's env_steps before this evaluation)
    real_make, real_summarize = trainer.make_evaluator, trainer.summarize_evaluation

    def make_evaluator(env, actor, seed, tasks):
        evaluate = real_make(env, actor, seed, tasks)
        return lambda params: {**evaluate(params), "_params": params}

    def summarize(per_task, goals):
        per_task = dict(per_task)
        params = jax.tree.map(np.asarray, per_task.pop("_params"))
        best = run_dir / "eval_best.json"
        seen.append((params, json.loads(best.read_text())["env_steps"] if best.exists() else None))
        return _scripted(real_summarize(per_task, goals), *SCRIPT[len(seen) - 1])

    config = Config(algo="sac", total_steps=8 * (WARMUP + 10 * 10), **TINY)  # room for 10 chunks
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(trainer, "make_evaluator", make_evaluator)
        mp.setattr(trainer, "summarize_evaluation", summarize)
        first = trainer.train(
            config,
            run_dir=run_dir,
            progress=False,
            tensorboard=False,
            target_success=TARGET_SUCCESS,
            target_min_goal=TARGET_MIN_GOAL,
        )
        rows_before = (run_dir / "metrics.jsonl").read_text().splitlines()
        best_before = json.loads((run_dir / "eval_best.json").read_text())
        with np.load(run_dir / "policy_best.npz") as saved:
            policy_best_before = {k: saved[k] for k in saved.files if k != "__meta__"}
        latest = checkpoint.latest_step(run_dir / "checkpoints")
        longer = Config(algo="sac", total_steps=8 * (WARMUP + 8 * 10), **TINY)  # 8 chunks in all
        resumed = trainer.train(longer, run_dir=run_dir, resume=True, progress=False, tensorboard=False)
    return dict(
        run_dir=run_dir,
        seen=seen,
        first=first,
        rows_before=rows_before,
        latest=latest,
        resumed=resumed,
        best_before=best_before,
        policy_best_before=policy_best_before,
    )


def _env_steps(evaluation: int) -> int:
    """env steps at the end of the evaluation-th chunk (one evaluation per chunk)."""
    return 8 * (WARMUP + 10 * evaluation)


def test_the_target_success_stop_needs_both_thresholds_reached(runs):
    """Evaluation 2 has success 0.9 but its worst goal 0.5 < 0.75, evaluation 6 reaches exactly 0.8
    and 0.75: the run stops after evaluation 6, not at 2 and not later. Catches the stop on the
    success rate alone, the comparisons made strict, and the stop ignored."""
    first = runs["first"]
    assert not first.interrupted
    assert int(first.state.iteration) == WARMUP + 6 * 10
    assert len(runs["rows_before"]) == 6


def test_policy_best_is_the_first_policy_of_the_best_score(runs):
    """The score is (success, worst goal) compared in that order, and only a strictly better score
    replaces the kept policy: best after evaluations 1..6 is 1, 2, 2 (a tie keeps the earlier), 2
    (0.5 < 0.6 despite its 0.9 worst goal), 5, 5. policy_best.npz holds the actor parameters that
    evaluation 5 saw, eval_best.json its figures. Catches >= for >, the worst goal compared first,
    the best policy saved at every evaluation, or the final policy saved as the best."""
    seen = runs["seen"]
    best_after = [s for _, s in seen[1:6]] + [runs["best_before"]["env_steps"]]
    assert best_after == [_env_steps(e) for e in (1, 2, 2, 2, 5, 5)]
    best = runs["best_before"]
    rates = [v for k, v in best.items() if k.endswith("success_rate")]
    worst = [v for k, v in best.items() if k.endswith("min_goal_success")]
    assert rates and worst and set(rates) == {0.9} and set(worst) == {0.5}
    expected, saved = _flatten(seen[4][0]), runs["policy_best_before"]
    assert sorted(saved) == sorted(expected)
    for name in saved:
        np.testing.assert_array_equal(saved[name], expected[name])
    final = _flatten(seen[5][0])
    assert any(not np.array_equal(saved[n], final[n]) for n in saved)


def test_a_resume_keeps_the_best_policy_of_the_run(runs):
    """The resumed run's evaluations (0.1, 0.1) score below evaluation 5's (0.9, 0.5): the kept best
    must stay evaluation 5's (the trainer reads the run's eval_best.json on resume)."""
    best = json.loads((runs["run_dir"] / "eval_best.json").read_text())
    assert best["env_steps"] == runs["best_before"]["env_steps"]


def test_a_resume_continues_from_the_latest_checkpoint(runs):
    """Checkpoints after chunks 5 and 6 are kept; resuming must restore chunk 6's carry: the rows
    logged up to it stay as written and exactly two chunks run. Restoring the oldest kept one
    (chunk 5) would reach the same final state, but rewrite chunk 6's row (its wall-clock
    differs) and run three chunks. Catches a resume that restores any but the latest."""
    assert runs["latest"] == WARMUP + 6 * 10
    rows_after = (runs["run_dir"] / "metrics.jsonl").read_text().splitlines()
    assert rows_after[:6] == runs["rows_before"]
    assert [json.loads(r)["iteration"] for r in rows_after[6:]] == [WARMUP + 70, WARMUP + 80]
    assert int(runs["resumed"].state.iteration) == WARMUP + 80
    assert len(runs["seen"]) == 8  # two evaluations in the resumed run, not three


def test_restore_returns_the_latest_of_the_kept_steps(tmp_path):
    """checkpoint.restore without a step gives the latest saved step's values (orbax keeps two)."""
    config = Config(algo="sac", hidden_sizes=(16, 16))
    for step in (3, 7, 11):
        checkpoint.save(tmp_path, step, {"x": np.full(4, float(step), np.float32)}, config)
    state, step = checkpoint.restore(tmp_path, {"x": np.zeros(4, np.float32)}, config)
    assert step == 11 and checkpoint.latest_step(tmp_path) == 11
    np.testing.assert_array_equal(np.asarray(state["x"]), 11.0)
    older, step = checkpoint.restore(tmp_path, {"x": np.zeros(4, np.float32)}, config, step=7)
    assert step == 7 and math.isclose(float(np.asarray(older["x"])[0]), 7.0)


def test_a_resumed_runs_wall_clock_counts_on_from_where_it_stopped(runs):
    """Rows written after the resume carry the run's wall-clock, not this process's: a curve against
    wall-clock never runs backward at the resume (a resume that restarts the clock at 0 fails)."""
    rows = [json.loads(line) for line in (runs["run_dir"] / "metrics.jsonl").read_text().splitlines()]
    kept = [r for r in rows if r["iteration"] <= runs["latest"]]
    after = [r for r in rows if r["iteration"] > runs["latest"]]
    assert kept and after
    walls = [r["wall_seconds"] for r in rows]
    assert all(b >= a for a, b in zip(walls, walls[1:]))
    assert after[0]["wall_seconds"] > kept[-1]["wall_seconds"]
