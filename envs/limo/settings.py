"""A setting declared once: its default and meaning as metadata on its dataclass field.

`LimoConfig` declares the env's settings here; `vtsrl.config.Config` takes the ones a user sets
for training with `same_as`, so each meaning is written once, and a training default that differs
from the env's is stated beside the reason. Each setting's rule is declared once too, as a
`Rule` in its owner's list (`limo_rules`), which both configs check.
"""

import dataclasses
from typing import Callable, NamedTuple


def setting(default, help: str, traced: bool = False):
    """A config field with its meaning (and unit), which `--help` shows beside its allowed values;
    `traced`: the compiled program takes it as an input array, so a sweep may vary it without
    recompiling (vtsrl.config.HParams); otherwise it is static and fixes the program."""
    return dataclasses.field(default=default, metadata={"help": help, **({"traced": True} if traced else {})})


def same_as(owner, name: str, default=dataclasses.MISSING):
    """The setting `name` of the dataclass `owner`, declared again in another: its meaning (and
    default, unless another is given) taken from there."""
    source = {f.name: f for f in dataclasses.fields(owner)}[name]
    return dataclasses.field(
        default=source.default if default is dataclasses.MISSING else default,
        metadata={**source.metadata, "same_as": f"{owner.__name__}.{name}"},
    )


class Rule(NamedTuple):
    """`holds(config)` must be true of a config's `field`; `allowed(config)` says what is, in words."""

    field: str
    holds: Callable
    allowed: Callable


def one_of(field: str, choices: tuple) -> Rule:
    return Rule(field, lambda c: getattr(c, field) in choices, lambda c: " | ".join(choices))


def rule(field: str, holds: Callable, allowed) -> Rule:
    """A Rule whose allowed text may be a plain string or a function of the config."""
    return Rule(field, holds, allowed if callable(allowed) else (lambda c: allowed))
