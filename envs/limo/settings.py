"""A setting declared once: its default and meaning as metadata on its dataclass field.

`LimoConfig` declares the env's settings here; `vtsrl.config.Config` inherits the ones a user sets
for training from `shared_settings`, so each setting is declared once, and a training default
that differs from the env's is stated beside the reason. Each setting's rule is declared once too, as a
`Rule` in its owner's list (`limo_rules`), which both configs check.
"""

import dataclasses
import typing
from typing import Callable, NamedTuple


def setting(default, help: str, traced: bool = False):
    """A config field with its meaning (and unit), which `--help` shows beside its allowed values;
    `traced`: the compiled program takes it as an input array, so a sweep may vary it without
    recompiling (vtsrl.config.HParams); otherwise it is static and fixes the program."""
    return dataclasses.field(default=default, metadata={"help": help, **({"traced": True} if traced else {})})


def shared_settings(owner, names: tuple, class_name: str, rename=None, defaults=None):
    """A frozen dataclass of the settings `names` of the dataclass `owner`, each declared there once:
    meaning, type and default taken from there, under another name where `rename` {owner's: new}
    gives one, with another default where `defaults` {new name: value} gives one. Another config
    inherits it, so the setting is not declared a second time."""
    rename, defaults, source = rename or {}, defaults or {}, {f.name: f for f in dataclasses.fields(owner)}
    unknown = sorted(set(defaults) - {rename.get(n, n) for n in names})
    if unknown:
        raise ValueError(f"defaults for settings not shared: {unknown}")
    fields = []
    for name in names:
        field, new = source[name], rename.get(name, name)
        meaning = {**field.metadata, "same_as": f"{owner.__name__}.{name}"}
        default = defaults.get(new, field.default)
        # a default of None: the inheriting config fills the value in (it may depend on its other fields)
        kind = typing.Optional[field.type] if default is None and field.default is not None else field.type
        fields.append((new, kind, dataclasses.field(default=default, metadata=meaning)))
    return dataclasses.make_dataclass(class_name, fields, frozen=True)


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
