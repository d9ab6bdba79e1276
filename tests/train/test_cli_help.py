"""`--help` explains every flag: its meaning, and for a Config field its allowed values and default."""

import argparse
import dataclasses

import pytest

from train import cli, dynamics, export, sweep
from vtsrl.config import LEARNER_LINE_CLEARANCE, SWEEPABLE, Config, allowed_values


def _parsers():
    """(name, parser) of every command line `python -m train` offers, subcommands included."""
    found = []

    def walk(name, parser):
        found.append((name, parser))
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub_name, sub in action.choices.items():
                    if sub.add_help:  # the delegated commands' stand-ins; their own parsers are walked below
                        walk(f"{name} {sub_name}", sub)

    walk("train", cli.build_parser())
    walk("sweep", sweep._parser())
    walk("export", export.build_parser())
    walk("dynamics", dynamics.build_parser())
    return found


def _flags(parser):
    return [
        a
        for a in parser._actions
        if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)) and a.help != argparse.SUPPRESS
    ]


@pytest.mark.parametrize("name,parser", _parsers(), ids=[n for n, _ in _parsers()])
def test_every_flag_says_what_it_does(name, parser):
    bare = [
        a.option_strings[0] if a.option_strings else a.dest
        for a in _flags(parser)
        if not a.help or a.help.strip().startswith("(default")
    ]
    assert not bare, f"{name}: flags without a meaning in --help: {bare}"


def test_config_flags_show_meaning_allowed_values_and_default():
    train = dict(_parsers())["train train"]
    by_dest = {a.dest: a for a in _flags(train)}
    allowed = allowed_values()
    defaults = Config()
    for field in dataclasses.fields(Config):
        text = by_dest[field.name].help
        assert text.startswith(field.metadata["help"]), field.name
        if field.name == "line_clearance":  # filled from the algorithm when the Config is made
            shown = ", ".join(f"{algo} {value:g}" for algo, value in LEARNER_LINE_CLEARANCE.items())
            assert f"(default: the learner's: {shown})" in text, text
        else:
            assert f"(default: {getattr(defaults, field.name)}" in text or field.name in ("hidden_sizes", "maps"), (
                field.name
            )
        if field.name in allowed:
            assert f"Allowed: {allowed[field.name]}" in text, field.name
        assert ("Sweepable" in text) == (field.name in SWEEPABLE), field.name
    # the rules' own words: an allowed-values text comes from the check that enforces it
    assert allowed["line_crossing"] == "continue | terminate" and "d_min" in allowed["d_max"]
    with pytest.raises(ValueError, match="continue \\| terminate"):
        Config(line_crossing="through")


def test_sweepable_fields_are_the_traced_hyperparameters():
    from vtsrl.config import HParams

    hp = HParams.from_config(Config())
    assert SWEEPABLE == tuple(f.name for f in dataclasses.fields(hp))
    assert all(getattr(hp, name).shape == () for name in SWEEPABLE)
    assert set(SWEEPABLE) <= {f.name for f in dataclasses.fields(Config)}
