"""experiments/robot: the workflow's commands are ones the CLI takes, in an order where each step
reads what an earlier one wrote, a finished step is not run again, and the rounds stop once one
meets the targets."""

import argparse
import importlib
import json

import pytest

from experiments.robot import run
from train import cli

ARGS = argparse.Namespace(rows=100, fit_epochs=1, fit_minutes=1.0, fine_tune_epochs=1, fine_tune_minutes=1.0,
                          train_minutes=1.0, train_steps=None, target_success=1.0, tasks_per_goal=1, rounds=3,
                          robot="shifted", seed=0, from_bundled=False, through_ros=False)  # fmt: skip


def _parse(command, module="train"):
    """What `python -m <module> ...` would parse, without running it: a flag the CLI lacks fails here."""
    if module != "train":
        return importlib.import_module(module).build_parser().parse_args(command)
    if command[0] in cli.DELEGATED:
        module = importlib.import_module(cli.DELEGATED[command[0]][0])
        return module.build_parser().parse_args(command[1:])
    args, rest = cli.build_parser().parse_known_args(command)
    assert not rest, f"unrecognized: {rest}"
    return args


def _all_steps(out, a):
    steps = run.first_steps(out, a)
    for n in range(1, a.rounds + 1):
        if n > 1:
            steps.append(run.fine_tune_step(out, a, n - 1))
        steps += run.round_steps(out, a, n)
    return steps


@pytest.mark.parametrize("from_bundled, through_ros", [(False, False), (True, False), (False, True)])
def test_every_step_is_a_command_the_cli_takes_and_reads_only_earlier_outputs(tmp_path, from_bundled, through_ros):
    """Catches a flag the CLI does not have (found when the workflow first ran) and a step reading a
    file no earlier step writes (a fine-tune given a drive not yet recorded)."""
    a = argparse.Namespace(**{**vars(ARGS), "from_bundled": from_bundled, "through_ros": through_ros})
    written = {run.BUNDLED_MODEL}
    for step in _all_steps(tmp_path, a):
        assert all(isinstance(word, str) for word in step.command)
        _parse(step.command, step.module)
        reads = []
        for i, flag in enumerate(step.command):
            if flag in ("--data", "--init", "--dynamics", "--policy", "--run", "--model"):
                j = i + 1
                while j < len(step.command) and not step.command[j].startswith("--"):
                    reads.append(step.command[j])
                    j += 1
        for path in reads:
            assert path in written, f"{step.name} reads {path} before any step writes it"
        assert "--robot" not in step.command or step.command[step.command.index("--robot") + 1] == "shifted"
        if step.done is not None:
            written.add(str(step.done))
            if step.done.name == "policy.npz":  # a training step writes its run folder
                written.add(str(step.done.parent))


def test_a_recorded_step_is_skipped_and_the_table_shows_its_figures(tmp_path, monkeypatch):
    step = run.first_steps(tmp_path, ARGS)[0]
    step.done.mkdir(parents=True)
    record = {"steps": {step.name: {"command": " ".join(step.command), "seconds": 4.5, "figures": {"rows": 100}}}}
    (tmp_path / "results.json").write_text(json.dumps(record))
    ran = []

    def fake_run(argv, **kwargs):
        ran.append(argv)
        raise SystemExit("stop after the first step that runs")

    monkeypatch.setattr(run.subprocess, "run", fake_run)
    with pytest.raises(SystemExit):
        run.run(tmp_path, ARGS)
    assert len(ran) == 1 and "fit" in ran[0]  # the recorded first step was not run again
    record["arguments"] = vars(ARGS)
    table = run.markdown(record, [step.name])
    assert "| 1. record a drive |" in table and "rows 100" in table


def _drive(clean, worst_goal=1.0, off=0):
    return {"tasks": 128, "clean_success_rate": clean, "clean_success_interval": [clean - 0.05, clean],
            "clean_success_per_goal": {"1.2,1.2": worst_goal, "0,1.2": 1.0}, "left_the_map": off,
            "stops": {"goal reached": 128}, "commands_per_drive": 5.5, "commands": 700}  # fmt: skip


@pytest.mark.parametrize(
    "robot_rounds, rounds_run",
    [
        ([_drive(0.97)], 1),  # met at once: no fine-tune, no second round
        ([_drive(0.90), _drive(0.98)], 2),
        ([_drive(0.97, off=1), _drive(0.97, worst_goal=0.8), _drive(0.97)], 3),  # off the map; a weak goal
        ([_drive(0.90), _drive(0.90), _drive(0.90)], 3),  # never met: stops at --rounds
    ],
)
def test_the_rounds_stop_at_the_first_that_meets_the_targets(tmp_path, monkeypatch, robot_rounds, rounds_run):
    ran, drives = [], iter(robot_rounds)

    def fake_step(step, record, record_file):
        ran.append(step.name)
        if step.command[:2] == ["dynamics", "drive"]:
            return next(drives)
        if step.command[:2] == ["dynamics", "evaluate"]:
            return {"model_rmse_mm": 5.0, "nominal_rmse_mm": 60.0}
        return {}

    monkeypatch.setattr(run, "run_step", fake_step)
    monkeypatch.setattr(run, "env_figures", lambda run_dir: {"clean_success": 0.99, "actions": 5.0, "env_steps": 1})
    record = run.run(tmp_path, ARGS)
    assert len(record["rounds"]) == rounds_run
    assert sum("fine-tune" in name for name in ran) == rounds_run - 1
    assert record["rounds"][-1]["targets_met"] == (rounds_run < 3 or robot_rounds[-1]["clean_success_rate"] > 0.95)
    assert record["rounds"][-1]["recorded_rows"] == 100 + 700 * rounds_run
    assert "| round |" in (tmp_path / "results.md").read_text()


def test_a_policy_far_cleaner_in_its_env_than_on_the_robot_is_not_done():
    env = {"clean_success": 1.0}
    score = {"model_rmse_mm": 5.0, "nominal_rmse_mm": 60.0}
    assert not run.round_summary(1, env, _drive(0.96), score, 0)["targets_met"]  # 4 points apart
    assert run.round_summary(1, env, _drive(0.97), score, 0)["targets_met"]


def test_the_figures_are_the_last_json_line_a_command_printed():
    assert run.figures('progress\n{"epochs": 9, "test_rmse_mm": 9.5}\n') == {"epochs": 9, "test_rmse_mm": 9.5}
    assert run.figures("run folder: x\nwall-clock: 12 s\n") == {"printed": ["run folder: x", "wall-clock: 12 s"]}


def test_the_training_budget_can_be_env_steps_alone(tmp_path):
    """--train-steps N --train-minutes 0: round 1 trains N env steps with no wall-clock stop, so what it
    learns does not depend on the load beside it; the defaults keep the minutes and the config's steps."""
    a = argparse.Namespace(**{**vars(ARGS), "train_steps": 150_000, "train_minutes": 0.0})
    train = run.round_steps(tmp_path, a, 1)[0].command
    parsed = _parse(train)
    assert parsed.total_steps == 150_000 and parsed.minutes is None
    default = _parse(run.round_steps(tmp_path, ARGS, 1)[0].command)
    assert default.minutes == 1.0 and default.total_steps is None
