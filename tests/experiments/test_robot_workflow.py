"""experiments/robot: the five-step workflow's commands are ones the CLI takes, in an order where
each step reads what an earlier one wrote, and a finished step is not run again."""

import argparse
import importlib
import json

import pytest

from experiments.robot import run
from train import cli

ARGS = argparse.Namespace(rows=100, fit_epochs=1, fit_minutes=1.0, fine_tune_epochs=1, train_minutes=1.0,
                          tasks_per_goal=1)  # fmt: skip


def _parse(command):
    """What `python -m train ...` would parse, without running it: a flag the CLI lacks fails here."""
    assert command[:3] == ["python", "-m", "train"]
    argv = command[3:]
    if argv[0] in cli.DELEGATED:
        module = importlib.import_module(cli.DELEGATED[argv[0]][0])
        return module.build_parser().parse_args(argv[1:])
    args, rest = cli.build_parser().parse_known_args(argv)
    assert not rest, f"unrecognized: {rest}"
    return args


def test_every_step_is_a_command_the_cli_takes_and_reads_only_earlier_outputs(tmp_path):
    """Catches a flag the CLI does not have (found when the workflow first ran) and a step reading a
    file no earlier step writes."""
    written = set()
    for name, command, done in run.steps(tmp_path, ARGS):
        _parse(command)
        reads = [
            command[i + 1]
            for i, flag in enumerate(command)
            if flag in ("--data", "--init", "--dynamics", "--policy", "--run")
        ]
        for path in reads:
            assert path in written, f"{name} reads {path} before any step writes it"
        written.add(str(done))
        if done.name == "policy.npz":  # a training step writes its run folder
            written.add(str(done.parent))


def test_a_recorded_step_is_skipped_and_the_table_shows_its_figures(tmp_path, monkeypatch):
    name, command, done = run.steps(tmp_path, ARGS)[0]
    done.mkdir(parents=True)
    record = {"steps": {name: {"command": " ".join(command), "seconds": 4.5, "figures": {"rows": 100}}}}
    (tmp_path / "results.json").write_text(json.dumps(record))
    ran = []

    def fake_run(argv, **kwargs):
        ran.append(argv)
        raise SystemExit("stop after the first step that runs")

    monkeypatch.setattr(run.subprocess, "run", fake_run)
    with pytest.raises(SystemExit):
        run.run(tmp_path, ARGS)
    assert len(ran) == 1 and "fit" in ran[0]  # the recorded first step was not run again
    table = run.markdown(record, [n for n, _, _ in run.steps(tmp_path, ARGS)])
    assert "| 1. record a drive |" in table and "rows 100" in table


def test_the_figures_are_the_last_json_line_a_command_printed():
    assert run.figures('progress\n{"epochs": 9, "test_rmse_mm": 9.5}\n') == {"epochs": 9, "test_rmse_mm": 9.5}
    assert run.figures("run folder: x\nwall-clock: 12 s\n") == {"printed": ["run folder: x", "wall-clock: 12 s"]}
