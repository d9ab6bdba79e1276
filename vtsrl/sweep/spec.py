"""A sweep's specification: one sweepable field, its values and the seeds, and the run configs they
make (a run per (value, seed) pair, in value-major order)."""

import dataclasses
import math

from vtsrl.config import SWEEPABLE, Config


def check_field(field: str) -> None:
    if field not in SWEEPABLE:
        raise ValueError(
            f"cannot sweep {field!r}: only traced hyperparameters can be swept without "
            f"recompiling; sweepable fields: {', '.join(SWEEPABLE)} (seeds: use seeds / --seeds)"
        )


def parse_value(field: str, text: str):
    """A command-line value; alpha_max also takes none/off/inf (no cap)."""
    if field == "alpha_max" and text.lower() in ("none", "off", "inf"):
        return None
    return float(text)


def format_value(value) -> str:
    return "none" if value is None else f"{value:g}"


@dataclasses.dataclass(frozen=True)
class Sweep:
    field: str
    values: tuple
    seeds: tuple

    def __post_init__(self):
        check_field(self.field)
        values = tuple(None if v is None else float(v) for v in self.values)
        seeds = tuple(int(s) for s in self.seeds)
        if not values or not seeds:
            raise ValueError("a sweep needs at least one value and one seed")
        if None in values and self.field != "alpha_max":
            raise ValueError(f"{self.field} takes numbers only (none means no cap, for alpha_max)")
        if not all(v is None or math.isfinite(v) for v in values):
            raise ValueError(f"{self.field} takes finite numbers only, not {values} (no cap on alpha_max: none)")
        # repeated values would merge into one table row; repeated seeds would be the same run twice
        if len(set(values)) != len(values) or len(set(seeds)) != len(seeds):
            raise ValueError(f"sweep values and seeds must not repeat: values {values}, seeds {seeds}")
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "seeds", seeds)

    @property
    def runs(self) -> list:
        """(value, seed) of each run; run index = value index * len(seeds) + seed index."""
        return [(v, s) for v in self.values for s in self.seeds]

    def to_dict(self) -> dict:
        return {"field": self.field, "values": list(self.values), "seeds": list(self.seeds)}


def run_configs(config: Config, sweep: Sweep) -> list:
    """The Config of each run: validated, so a bad value fails here naming the field."""
    return [dataclasses.replace(config, **{sweep.field: value}, seed=seed) for value, seed in sweep.runs]
