"""What the paper reproduction trains: each compiled sweep (algorithm, overrides, swept field and
values, seeds, budget), the names of its arms, and how an arm's evaluation counts a task as done.
experiments.paper.run trains them; experiments.paper.report tables and draws them."""

import dataclasses
from typing import Optional

import numpy as np

from vtsrl.evaluation import task_outcomes

SEEDS = (0, 1, 2)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """One compiled training sweep: `algo` with `overrides`, over `field`'s values and `seeds`.
    `arms` names the runs of each value ((value, arm), ...); `steps` ({budget: env steps}) sets a
    budget of its own, where the comparison's one budget (BUDGETS) is not what the sweep is for."""

    name: str
    algo: str
    overrides: dict
    field: str
    arms: tuple
    seeds: tuple = SEEDS
    steps: Optional[dict] = None

    def total_steps(self, budget: str) -> int:
        return (self.steps or BUDGETS)[budget]


PSI_STUDY = (1e-3, 1e-2, 1e-1)


def _psi_arms(suffix: str) -> tuple:
    return tuple((psi, f"moseac_psi{psi:.0e}".replace("e-0", "e-") + suffix) for psi in PSI_STUDY)


# The fixed-rate arms' returns. Gamma 0.95 per decision is a horizon of a third of a second at
# 60 Hz, where the far goals are seconds away, so every rate discounts per second with gamma 0.85
# (the one-value swept field, as in the studies that chose it, so a study's finished sweep is the
# arm's to the recorded config). Each rate's n-step is the one that held the most seeds at the bar
# over their last five evaluations (sweeps/sac-per-second, sweeps/sac-n-step): a window of
# 0.1-0.15 s of driving.
SAC_GAMMA = 0.85
SAC_RETURNS = {
    10.0: {"discount": "per_second", "n_step": 1},
    20.0: {"discount": "per_second", "n_step": 3},
    60.0: {"discount": "per_second", "n_step": 9},
}


def _sac(hz: float) -> SweepSpec:
    name = f"sac_{hz:.0f}hz"
    return SweepSpec(name, "sac", {"hz": hz, **SAC_RETURNS[hz]}, "gamma", ((SAC_GAMMA, name),))


TRAINING = (
    SweepSpec("moseac", "moseac", {}, "alpha_max", ((3.0, "moseac"), (None, "moseac_no_alpha_max"))),
    SweepSpec("seac", "seac", {}, "psi", ((1e-4, "seac"),)),  # SEAC ignores psi: a one-value sweep over seeds
    _sac(20.0),
    _sac(60.0),
    _sac(10.0),
    # Where alpha_max binds. With psi = 1e-4 and a trend check every k_update episodes, alpha_m
    # needs about 20,000 declining checks to reach the cap of 3, so at these budgets MOSEAC without
    # alpha_max is MOSEAC to the bit (the authors' code checked on every env step: docs/reference.md,
    # faults of the original). psi 1e-1 reaches the cap in about 20 declining checks, 1e-2 in about 200; each
    # psi set is one compiled program, with the cap and without.
    SweepSpec(
        "psi_alpha_max",
        "moseac",
        {"alpha_max": 3.0},
        "psi",
        _psi_arms(""),
        seeds=(0, 1),
        steps={"quick": 50_000, "full": 100_000},
    ),
    SweepSpec(
        "psi_no_alpha_max",
        "moseac",
        {"alpha_max": None},
        "psi",
        _psi_arms("_no_alpha_max"),
        seeds=(0, 1),
        steps={"quick": 50_000, "full": 100_000},
    ),
)
LABELS = {
    "moseac": "MOSEAC",
    "moseac_no_alpha_max": "MOSEAC without alpha_max",
    "seac": "SEAC",
    "sac_10hz": "SAC 10 Hz",
    "sac_20hz": "SAC 20 Hz",
    "sac_60hz": "SAC 60 Hz",
    **{arm: f"MOSEAC psi {psi:g}" for psi, arm in _psi_arms("")},
    **{arm: f"MOSEAC psi {psi:g} without alpha_max" for psi, arm in _psi_arms("_no_alpha_max")},
}
# The comparison's arms (the paper's table); the psi study stands in its own table and figure.
COMPARISON = ("moseac", "moseac_no_alpha_max", "seac", "sac_10hz", "sac_20hz", "sac_60hz")
# Equal env steps for every arm of the comparison. The full budget is where every learner is on its
# plateau by the clean-success curves of `make train` (the default config, 3 seeds each, README
# "Results, measured"): the bar of 90 % clean with every goal at 75 % was first passed at <= 82,512
# env steps by MOSEAC, <= 114,512 by SAC 20 Hz and 146,512-178,512 by SEAC. The quick budget is a
# smoke test of the whole pipeline.
BUDGETS = {"quick": 50_000, "full": 200_000}


def clean_as_success(per_task: dict) -> dict:
    """Per-task lists with "success" the clean outcome and the plain one kept as "plain_success": the
    tables describe and pair clean successes (the task the paper counts as done)."""
    per_task = {k: np.asarray(v).tolist() for k, v in per_task.items()}
    per_task["plain_success"] = per_task["success"]
    per_task["success"] = task_outcomes(per_task)["clean"].astype(float).tolist()
    return per_task
