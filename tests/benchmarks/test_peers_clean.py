"""The peers-on-the-clean-task benchmark's pieces: reading our runs' curves, the summary's figures
(each computed by hand below), the refusal to overwrite a finished run, and (slow) brax's SAC
stopped at its wall-clock limit with its checkpoints judged by our evaluator."""

import argparse
import dataclasses
import json

import pytest

peers = pytest.importorskip("benchmarks.bench_peers_clean")


def _metrics(path, rows):
    path.mkdir(parents=True, exist_ok=True)
    (path / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")


def test_our_curve_is_the_logged_evaluations_only(tmp_path):
    _metrics(
        tmp_path,
        [
            {"env_steps": 8000, "wall_seconds": 30.0},  # a chunk without an evaluation
            {"env_steps": 16000, "wall_seconds": 60.0, "eval_clean_success": 0.2, "eval_clean_min_goal_success": 0.0},
            {"env_steps": 32000, "wall_seconds": 125.0, "eval_clean_success": 0.95, "eval_clean_min_goal_success": 0.8},
        ],
    )
    assert peers.vtsrl_curve(tmp_path) == [
        {"env_steps": 16000, "wall_seconds": 60.0, "clean_success": 0.2, "worst_goal": 0.0},
        {"env_steps": 32000, "wall_seconds": 125.0, "clean_success": 0.95, "worst_goal": 0.8},
    ]


def test_summary_reads_the_first_evaluation_at_the_bar_and_stops_at_the_cap():
    rows = [
        peers._row(16000, 120.0, 0.5, 0.0),
        peers._row(32000, 240.0, 0.92, 0.6),  # first at 0.9: 4 min
        peers._row(48000, 360.0, 0.97, 0.9),  # the best inside a 7-minute cap
        peers._row(64000, 480.0, 1.00, 1.0),  # past the cap
    ]
    s = peers.summarize("x", rows, minutes_cap=7.0)
    assert s["minutes_to_bar"] == pytest.approx(4.0) and s["env_steps_to_bar"] == 32000
    assert (s["best_clean"], s["best_at_minutes"]) == (0.97, pytest.approx(6.0))
    assert (s["last_clean"], s["last_worst_goal"], s["env_steps"]) == (0.97, 0.9, 48000)
    assert s["env_steps_per_second"] == pytest.approx(48000 / 360.0)
    never = peers.summarize("y", [peers._row(16000, 60.0, 0.4, 0.1)])
    assert never["minutes_to_bar"] is None and "not reached" in peers._markdown([never], 60.0)


def test_a_finished_brax_run_is_not_overwritten(tmp_path):
    (tmp_path / peers.CURVE).write_text("{}")
    args = argparse.Namespace(run_dir=str(tmp_path), seed=0, minutes=1.0, eval_every=2000, evaluate_only=False)
    with pytest.raises(SystemExit, match="is not overwritten"):
        peers.run_brax(args)
    assert (tmp_path / peers.CURVE).read_text() == "{}"


@pytest.mark.slow
def test_brax_stops_at_its_limit_and_each_checkpoint_is_judged_on_our_tasks(tmp_path):
    from envs.limo import LimoEnv
    from vtsrl.algorithms import env_config

    config = peers.peer_config(True, 1000, num_envs=4, random_steps=64, batch_size=32, eval_tasks=8)
    config = dataclasses.replace(config, max_episode_steps=20)
    env = LimoEnv(env_config(config))
    progress = peers.train_brax(config, env, tmp_path, minutes=0.0, eval_every=200)
    assert len(progress) == 1  # the limit (0 min) is past at the first epoch's end
    steps = progress[0][0]
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [f"{steps:012d}"]
    rows = peers.evaluate_brax_checkpoints(config, env, tmp_path)
    assert [r["env_steps"] for r in rows] == [steps]
    assert 0.0 <= rows[0]["clean_success"] <= 1.0 and rows[0]["wall_seconds"] > 0
