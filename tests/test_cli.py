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
        return RunResult(run_dir=kwargs.get("run_dir"), state=None, evaluation=None, interrupted=False,
                         wall_seconds=0.0)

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


def test_bad_alpha_max_names_the_flag(capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["train", "--alpha-max", "uncapped"])
    assert "--alpha-max" in capsys.readouterr().err


def test_sweep_keeps_refusing_the_swept_field_as_a_flag(capsys):
    from train import sweep

    assert sweep.main(["--field", "alpha_max", "--values", "3", "none", "--alpha-max", "none"]) == 2
    assert "--alpha-max is the swept field" in capsys.readouterr().err
