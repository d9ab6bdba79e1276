"""The command lines do what the README says they do (without training anything)."""

import pytest

from train import cli


@pytest.fixture
def trained(monkeypatch):
    """Runs `python -m train train ...` with the trainer replaced: -> the Config it would train."""
    import vtsrl.trainer
    from vtsrl.trainer import RunResult

    seen = []

    def fake_train(config, **kwargs):
        seen.append(config)
        return RunResult(
            run_dir=kwargs.get("run_dir"), state=None, evaluation=None, interrupted=False, wall_seconds=0.0
        )

    monkeypatch.setattr(vtsrl.trainer, "train", fake_train)

    def run(*argv):
        assert cli.main(["train", *argv]) == 0
        (config,) = seen[-1:]
        return config

    return run


@pytest.mark.parametrize("word", ["none", "None", "off", "inf"])
def test_alpha_max_none_disables_the_cap_from_the_command_line(trained, word):
    assert trained("--alpha-max", word).alpha_max is None


def test_alpha_max_number_and_default(trained):
    assert trained("--alpha-max", "2.5").alpha_max == 2.5
    assert trained().alpha_max == 3.0
    # the preset's values come first, the flag over them
    assert trained("--preset", "paper", "--alpha-max", "none").alpha_max is None


def test_flags_not_given_keep_the_config_defaults():
    from vtsrl.config import Config

    args = cli.build_parser().parse_args(["train", "--psi", "1e-3"])
    config = cli.config_from_args(args)
    assert config.psi == 1e-3 and config.alpha_max == Config().alpha_max and config.num_envs == Config().num_envs


def test_line_clearance_defaults_to_the_learners_own_and_a_flag_overrides_it():
    def parsed(*flags):
        return cli.config_from_args(cli.build_parser().parse_args(["train", *flags]))

    assert parsed().line_clearance == 0.05
    assert parsed("--algo", "seac").line_clearance == 0.0
    assert parsed("--algo", "seac", "--line-clearance", "0.05").line_clearance == 0.05
    assert parsed("--algo", "sac", "--line-clearance", "0").line_clearance == 0.0
    assert parsed("--preset", "shortcut").line_clearance == 0.0


def test_bad_alpha_max_names_the_flag(capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["train", "--alpha-max", "uncapped"])
    assert "--alpha-max" in capsys.readouterr().err


def test_sweep_keeps_refusing_the_swept_field_as_a_flag(capsys):
    from train import sweep

    assert sweep.main(["--field", "alpha_max", "--values", "3", "none", "--alpha-max", "none"]) == 2
    assert "--alpha-max is the swept field" in capsys.readouterr().err


# --- experiments.paper.fidelity: where the report goes ----------------------------------------------------


@pytest.fixture
def fidelity_cli(monkeypatch):
    from experiments.paper import fidelity

    monkeypatch.setattr(fidelity, "run_fidelity", lambda run, tasks, policy, seed: {"run": str(run), "tasks": tasks})
    monkeypatch.setattr(fidelity, "markdown", lambda report: "table")
    return fidelity


def test_fidelity_writes_its_report_beside_the_run_by_default(fidelity_cli, tmp_path):
    import json

    run = tmp_path / "run"
    run.mkdir()
    assert fidelity_cli.main([str(run), "--tasks", "3"]) == 0
    assert json.loads((run / "fidelity.json").read_text()) == {"run": str(run), "tasks": 3}


def test_fidelity_keeps_an_earlier_report_unless_out_names_it(fidelity_cli, tmp_path, capsys):
    import json

    run = tmp_path / "run"
    run.mkdir()
    (run / "fidelity.json").write_text('{"earlier": true}')
    with pytest.raises(SystemExit):
        fidelity_cli.main([str(run)])
    assert "fidelity.json exists" in capsys.readouterr().err
    assert json.loads((run / "fidelity.json").read_text()) == {"earlier": True}
    assert fidelity_cli.main([str(run), "--out", str(run / "fidelity.json")]) == 0
    assert json.loads((run / "fidelity.json").read_text())["run"] == str(run)


# --- python -m train export --policy best ----------------------------------------------------------------


def _policy_file(path, seed=0):
    """A MOSEAC actor as the trainer saves it (random weights)."""
    import json

    import jax
    import jax.numpy as jnp
    import numpy as np

    from vtsrl import __version__
    from vtsrl.networks import Actor
    from vtsrl.trainer import flatten_params

    meta = {
        "algo": "moseac",
        "hidden_sizes": [16],
        "action_size": 3,
        "obs_size": 49,
        "d_min": 0.02,
        "d_max": 0.5,
        "fixed_duration": None,
        "static_hash": "0123456789abcdef",
        "version": __version__,
    }
    params = Actor((16,), 3).init(jax.random.PRNGKey(seed), jnp.zeros((1, 49)))
    np.savez(path, __meta__=np.asarray(json.dumps(meta)), **flatten_params(params))


def test_export_of_the_best_policy_from_the_command_line(tmp_path, capsys):
    pytest.importorskip("torch")
    pytest.importorskip("onnxruntime")
    import onnx

    from train import export

    run = tmp_path / "run"
    run.mkdir()
    _policy_file(run / "policy_best.npz")
    # only the best policy is there: the default (final) export names the file it misses
    assert export.main(["--run", str(run), "--latency-calls", "0"]) == 2
    assert "no policy.npz" in capsys.readouterr().err
    assert export.main(["--run", str(run), "--policy", "best", "--latency-calls", "0"]) == 0
    assert sorted(p.name for p in run.iterdir()) == ["policy_best.npz", "policy_best.onnx"]
    props = {p.key: p.value for p in onnx.load(str(run / "policy_best.onnx")).metadata_props}
    assert props["algorithm"] == "moseac" and props["action_size"] == "3"


def test_export_policy_choice_is_checked(tmp_path, capsys):
    from train import export

    with pytest.raises(SystemExit):
        export.main(["--run", str(tmp_path), "--policy", "latest"])
    err = capsys.readouterr().err
    assert "--policy" in err and "'best'" in err and "'final'" in err


# --- the dynamics studies: a new folder unless --replace-committed -------------------------------------------


@pytest.fixture
def dynamics_cli(monkeypatch):
    from experiments.dynamics import studies as dynamics

    seen = {}

    def fake_bundle(rows, max_epochs, seed, outputs, *rest):
        seen["outputs"] = outputs
        return {}

    monkeypatch.setattr(dynamics, "bundle", fake_bundle)
    return dynamics, seen


def test_dynamics_bundle_writes_a_new_folder_by_default(dynamics_cli, tmp_path, monkeypatch):
    dynamics, seen = dynamics_cli
    monkeypatch.chdir(tmp_path)
    assert dynamics.main(["bundle"]) == 0
    out = seen["outputs"]
    assert str(out.transformer.parent).startswith("runs/dynamics-")
    assert out.transformer.name == "transformer.msgpack" and out.mlp.parent == out.results.parent
    assert out.transformer != dynamics.BUNDLED_TRANSFORMER and out.results != dynamics.RESULTS


def test_dynamics_replaces_the_bundled_models_only_on_request(dynamics_cli, tmp_path):
    dynamics, seen = dynamics_cli
    assert dynamics.main(["bundle", "--replace-committed"]) == 0
    out = seen["outputs"]
    assert (out.transformer, out.mlp, out.results) == (
        dynamics.BUNDLED_TRANSFORMER,
        dynamics.BUNDLED_MLP,
        dynamics.RESULTS,
    )


def test_dynamics_keeps_a_finished_model_in_the_out_folder(dynamics_cli, tmp_path, capsys):
    dynamics, seen = dynamics_cli
    (tmp_path / "transformer.msgpack").write_bytes(b"mine")
    with pytest.raises(SystemExit):
        dynamics.main(["bundle", "--out", str(tmp_path)])
    assert "transformer.msgpack" in capsys.readouterr().err and "outputs" not in seen
    assert (tmp_path / "transformer.msgpack").read_bytes() == b"mine"
    with pytest.raises(SystemExit):
        dynamics.main(["bundle", "--out", str(tmp_path), "--replace-committed"])


def test_distill_into_a_folder_leaves_the_bundled_mlp_alone(tmp_path):
    import json

    from experiments.dynamics import studies as dynamics

    bundled = dynamics.BUNDLED_MLP.read_bytes()
    results = dynamics.RESULTS.read_bytes()
    out = tmp_path / "out"
    assert dynamics.main(["distill-bundled", "--rows", "600", "--max-epochs", "1", "--out", str(out)]) == 0
    assert dynamics.BUNDLED_MLP.read_bytes() == bundled and dynamics.RESULTS.read_bytes() == results
    assert (out / "mlp.msgpack").stat().st_size > 0
    assert json.loads((out / "results.json").read_text())["distill"]["epochs_run"] == 1


def test_resume_continues_the_runs_own_config_with_the_given_flags_over_it(trained, tmp_path):
    """`--resume` reads the run folder's config.json: a SAC run at 20 Hz, seed 2, resumed with only
    --run-dir and --steps, stays SAC at 20 Hz, seed 2 (the flags' defaults, MOSEAC seed 0, would be
    refused by the checkpoint), and the run length given on the command line applies."""
    import json

    from vtsrl.config import Config

    run_dir = tmp_path / "sac-run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps({"config": Config(algo="sac", hz=20.0, seed=2).to_dict()}))
    config = trained("--run-dir", str(run_dir), "--resume", "--steps", "123456")
    assert (config.algo, config.hz, config.seed, config.total_steps) == ("sac", 20.0, 2, 123456)
    assert cli.main(["train", "--run-dir", str(tmp_path / "no-run"), "--resume"]) == 2


def test_train_into_a_folder_holding_a_run_is_refused_and_the_run_kept(tmp_path, capsys):
    """A rerun from the shell history without --resume must not replace a finished run's files."""
    run_dir = tmp_path / "finished"
    run_dir.mkdir()
    files = {"config.json": b'{"config": {"algo": "moseac"}}', "policy.npz": b"weights", "eval.json": b"{}"}
    for name, payload in files.items():
        (run_dir / name).write_bytes(payload)
    assert cli.main(["train", "--run-dir", str(run_dir), "--dynamics", "kinematic", "--steps", "1000"]) == 2
    message = capsys.readouterr().err
    assert "already holds a run" in message and "--resume" in message and "rm -r" in message
    assert {p.name: p.read_bytes() for p in run_dir.iterdir()} == files


def test_train_into_an_empty_folder_is_not_refused(tmp_path):
    from vtsrl.trainer import refuse_to_overwrite

    (tmp_path / "empty").mkdir()
    refuse_to_overwrite(tmp_path / "empty")  # nothing to lose there
    (tmp_path / "empty" / "metrics.jsonl").write_text("")
    with pytest.raises(FileExistsError, match="metrics.jsonl"):
        refuse_to_overwrite(tmp_path / "empty")


@pytest.mark.parametrize("content", ["", '{"config": ', '{"version": "0.1.0"}', '{"config": [1, 2]}'])
def test_resume_of_a_run_with_a_damaged_config_json_names_the_file(tmp_path, capsys, content):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(content)
    assert cli.main(["train", "--run-dir", str(run_dir), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "config.json" in err and "Traceback" not in err


@pytest.mark.parametrize("damage", ["empty", "garbage", "not_a_model"])
def test_a_damaged_dynamics_model_file_is_refused_naming_it(tmp_path, capsys, damage):
    from flax import serialization

    from envs.limo.dynamics_models import DynamicsFileError, load_variables

    path = tmp_path / "model.msgpack"
    payload = {
        "empty": b"",
        "garbage": b"\x93\x00not msgpack at all" * 7,
        "not_a_model": serialization.msgpack_serialize({"weights": [1.0]}),
    }[damage]
    path.write_bytes(payload)
    with pytest.raises(DynamicsFileError, match="model.msgpack"):
        load_variables(path)
    assert cli.main(["train", "--run-dir", str(tmp_path / "run"), "--dynamics", str(path)]) == 2
    assert "model.msgpack" in capsys.readouterr().err


def test_a_full_disk_during_training_says_what_failed_and_how_to_continue(monkeypatch, tmp_path, capsys):
    import errno

    import vtsrl.trainer

    def full(config, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "run" / "eval.json"))

    monkeypatch.setattr(vtsrl.trainer, "train", full)
    assert cli.main(["train", "--run-dir", str(tmp_path / "run")]) == 1
    err = capsys.readouterr().err
    assert "eval.json" in err and "No space left" in err and "intact" in err and "--resume" in err
