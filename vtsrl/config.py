"""Run configuration: static `Config` (shapes and branches) and traced `HParams` (sweepable scalars).

`Config` is what the user writes and what a checkpoint records. Its fields declared `traced`
(`SWEEPABLE`) become `HParams` arrays passed into the compiled functions, so a sweep vmaps over
them without recompiling.
"""

import dataclasses
import hashlib
import json
import math
import numbers
from typing import Optional, Tuple

import jax.numpy as jnp
from flax import struct

from envs.limo.arena import ArenaError, combined_hash, resolve_arena, resolve_maps
from envs.limo.config import LimoConfig, limo_rules
from envs.limo.settings import setting, shared_settings

ALGORITHMS = ("moseac", "seac", "sac")


# Config's name for an env setting where the two differ: in training, max_steps cuts an episode off.
CONFIG_NAMES = {"max_steps": "max_episode_steps"}


# The env settings a user sets for training, each declared once, in LimoConfig (max_steps under
# Config's name for it, CONFIG_NAMES); training's defaults where they differ from the env's (the
# paper's), each with its reason.
TRAINING_ENV_DEFAULTS = {
    # The clean task's progress reward is progress_shaping, outside the duration factor.
    "progress": "none",
    # Euclidean distance rewards driving into the regions' walls; geodesic paths keep off the lines.
    "distance": "geodesic",
    "geodesic_clearance": 0.12,
    # At gamma 0.95 a flat -30 is worth less than a few steps saved, so a run that goes on after a
    # crossing learns the shortcut.
    "line_crossing": "terminate",
    "line_check": "chord_and_arc",
    # None: the learner's own (LEARNER_LINE_CLEARANCE), set when the Config is made.
    "line_clearance": None,
    "random_start_fraction": 0.3,
}
# A hold is driven open loop: on a floor or motor the model does not know, a path that grazes a
# line in the model touches it on the robot, so MOSEAC trains 5 cm clear of the lines. SEAC does
# not: with the clearance its policies stalled short of goals on the shifted robot, and without it
# they were the cleaner on every robot screened. SAC keeps MOSEAC's; its holds of 1/hz are too
# short to drift far open loop either way.
LEARNER_LINE_CLEARANCE = {"moseac": 0.05, "seac": 0.0, "sac": 0.05}
SHARED_ENV_SETTINGS = (
    "map",
    "maps",
    "d_min",
    "d_max",
    "max_steps",
    "progress",
    "progress_scale",
    "distance",
    "geodesic_clearance",
    "start_heading",
    "line_crossing",
    "line_check",
    "line_clearance",
    "random_start_fraction",
)
EnvSettings = shared_settings(LimoConfig, SHARED_ENV_SETTINGS, "EnvSettings", CONFIG_NAMES, TRAINING_ENV_DEFAULTS)


@dataclasses.dataclass(frozen=True)
class Config(EnvSettings):
    # what to train
    algo: str = setting("moseac", "the algorithm: MOSEAC and SEAC choose each action's duration, SAC runs at --hz")
    hz: float = setting(20.0, "control rate of fixed-rate SAC, in Hz; ignored by seac and moseac")
    seed: int = setting(0, "seed of the networks, the env starts and the exploration")
    total_steps: int = setting(300_000, "env steps to train for, summed over the parallel envs")
    # environment: the settings shared with envs.limo.LimoConfig come from EnvSettings
    dynamics: str = setting(
        "default",
        "the motion model: default (the bundled Transformer), kinematic, transformer, mlp, or a model file's path",
    )
    # Outside MOSEAC's D_min/D and SEAC's alpha_task: it pays per meter driven toward the goal
    # whatever the step's length.
    progress_shaping: float = setting(
        50.0, "reward per meter of d_prev - d added to the algorithm's reward, whatever the step's length", traced=True
    )
    charges: str = setting(
        "scaled",
        "the line and boundary charges: scaled (kept in R_t, so MOSEAC scales them by D_min/D and SEAC by "
        "alpha_task, as in the paper) or flat (paid as they are, whatever the step's length)",
    )
    # The paper's D_min/D on the goal's +500 pays 25 times more after a 0.02 s step than after a 0.5 s
    # one, so policies creep into the goal.
    goal_reward: str = setting(
        "unscaled",
        "MOSEAC's goal reward: scaled (D_min/D multiplies the +500, as in the paper) or unscaled "
        "(alpha_m * 500 whatever the last step's length); SEAC and SAC have no duration factor on it",
    )
    # data collection and learning
    num_envs: int = setting(16, "parallel envs stepped together")
    devices: int = setting(
        0,
        "devices the envs and replay buffer are split over (gradients averaged across them); 0: all that JAX "
        "sees; 1: the plain program",
    )
    updates_per_iteration: int = setting(4, "gradient updates after each step of all envs")
    batch_size: int = setting(256, "rows per gradient update")
    buffer_capacity: int = setting(100_000, "replay buffer rows")
    random_steps: int = setting(2_500, "env steps of uniform random actions before learning")
    hidden_sizes: tuple = setting((256, 256), "hidden layer widths of the actor and critics")
    gamma: float = setting(0.95, "discount per decision (per second with --discount per_second)", traced=True)
    tau: float = setting(0.005, "Polyak factor of the target critics", traced=True)
    actor_lr: float = setting(3e-4, "Adam learning rate of the actor", traced=True)
    critic_lr: float = setting(3e-4, "Adam learning rate of the critics", traced=True)
    alpha_lr: float = setting(3e-4, "Adam learning rate of the entropy temperature", traced=True)
    init_alpha: float = setting(0.12, "initial entropy temperature (target entropy: -dim(A))", traced=True)
    reward_scale: float = setting(1.0, "the learner optimises reward_scale * R (brax's reward_scaling)", traced=True)
    relabel_fraction: float = setting(
        0.5, "share of each batch relabelled with another goal (needs progress delta or none)"
    )
    # As in RLPD: the map-aware planner's clean drives mixed into every batch.
    demo_fraction: float = setting(0.5, "share of each batch's rows from the planner's demonstrations; 0: none")
    demo_tasks_per_goal: int = setting(32, "planner drives generated per goal when no --demonstrations file is given")
    demo_explore_share: float = setting(0.5, "share of those drives from exploring starts (the rest: the paper's)")
    demonstrations: str = setting("", "a demonstrations file from `python -m train demos`; empty: generated at start")
    critic_layer_norm: bool = setting(True, "LayerNorm after every hidden layer of the critics (RLPD)")
    discount: str = setting(
        "per_step",
        "per_step (gamma per decision, as in the paper) or per_second (gamma ** D per step, so every rate sees "
        "the same horizon in time)",
    )
    # A return summed over n steps before bootstrapping reaches a goal seconds away in fewer backups
    # at a fixed high rate; its bootstrap discount is gamma ** (the steps' summed duration).
    n_step: int = setting(
        1,
        "steps summed into each critic target before bootstrapping (the window stops at an episode's end); "
        "above 1 needs --discount per_second",
    )
    # "previous" makes the critic, actor and temperature gradients independent, so XLA overlaps them.
    actor_critics: str = setting(
        "updated",
        "the critics the actor's gradient is taken against: updated (just stepped, as in the paper's "
        "Algorithm 1) or previous (brax's order; less time per update)",
    )
    # SEAC reward weights
    alpha_task: float = setting(3.0, "SEAC's weight of the task reward R_t", traced=True)
    seac_alpha_eps: float = setting(0.1, "SEAC's charge per action (energy)", traced=True)
    alpha_tau: float = setting(0.11, "SEAC's charge per second of the action (time)", traced=True)
    # MOSEAC scheduler
    psi: float = setting(1e-4, "MOSEAC's step of alpha_m and alpha_eps at each trend check", traced=True)
    alpha_max: Optional[float] = setting(3.0, "MOSEAC's cap on alpha_m", traced=True)
    k_update: int = setting(50, "MOSEAC: finished episodes (over all envs) between trend checks")
    init_alpha_m: float = setting(1.0, "MOSEAC's initial alpha_m", traced=True)
    # host loop
    chunk_iterations: int = setting(250, "iterations per compiled chunk; the host sees only chunk ends")
    eval_every_chunks: int = setting(4, "chunks between evaluations")
    eval_tasks: int = setting(100, "tasks per evaluation (the same fixed set every time)")
    eval_seed: int = setting(12345, "seed of the evaluation task set")
    checkpoint_every_chunks: int = setting(4, "chunks between checkpoints")

    def __post_init__(self):
        if self.line_clearance is None:  # the learner's own; a record states the value it ran with
            object.__setattr__(self, "line_clearance", LEARNER_LINE_CLEARANCE.get(self.algo, 0.0))
        for field in dataclasses.fields(self):
            object.__setattr__(self, field.name, _typed(field.name, field.type, getattr(self, field.name)))
        validate(self)

    # derived
    @property
    def fixed_duration(self) -> Optional[float]:
        return 1.0 / self.hz if self.algo == "sac" else None

    @property
    def action_size(self) -> int:
        return 2 if self.algo == "sac" else 3

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d

    def static_hash(self) -> str:
        """Hash of what fixes the compiled program and the carry's shapes (not run length or logging)."""
        # devices: the carry's (global) shapes do not depend on it; checkpoints record the count used
        ignored = {"total_steps", "eval_every_chunks", "checkpoint_every_chunks", "devices"}
        payload = {
            k: v
            for k, v in self.to_dict().items()
            if k not in ignored and not (k in ADDED_LATER and v == ADDED_LATER[k])
        }
        if self.map != ADDED_LATER["map"]:  # a map file's content, not only its name: an edited file is another task
            payload["map_sha256"] = resolve_arena(self.map).content_hash()
        if self.maps:
            payload["maps_sha256"] = combined_hash(resolve_maps(self.maps))
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


# Fields added after checkpoints existed, with the value every earlier run had: left out of
# static_hash at that value, so those runs still resume and export.
ADDED_LATER = {"n_step": 1, "actor_critics": "updated", "map": "paper", "maps": (), "line_clearance": 0.0}

# Named sets of field values applied before the user's own: "paper" is the MOSEAC paper's literal
# reward and networks (the default before the learnability study, kept for the reproduction), "default" is Config().
# "shortcut" is the default before clean success was the measure (it reaches every goal through
# the enclosed regions).
SHORTCUT = dict(
    line_crossing="continue",
    line_check="chord",
    line_clearance=0.0,
    demo_fraction=0.0,
    critic_layer_norm=False,
    goal_reward="scaled",
)
PRESETS = {
    "default": {},
    "shortcut": SHORTCUT,
    "paper": dict(
        progress="paper",
        distance="euclidean",
        geodesic_clearance=0.0,
        progress_shaping=0.0,
        relabel_fraction=0.0,
        random_start_fraction=0.0,
        hidden_sizes=(256, 256, 256),
        **SHORTCUT,
    ),
}


def preset_config(name: str, **fields) -> Config:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; allowed: {' | '.join(PRESETS)}")
    return Config(**{**PRESETS[name], **fields})


def _is_integer(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _typed(name: str, kind, value):
    """`value` as the field's type (ints as int, numbers as float, sizes as a tuple of ints), or a
    ValueError naming the field: a config from a hand-edited config.json or from code meets the
    same checks as one from the command line."""

    def refuse(expected):
        raise ValueError(f"config field {name!r} = {value!r} is not {expected}")

    if kind is bool:
        return value if isinstance(value, bool) else refuse("true or false")
    if kind is int:
        return int(value) if _is_integer(value) else refuse("an integer")
    if kind in (float, Optional[float]):
        if value is None and kind is not float:
            return None
        if isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        return refuse("a finite number" + (" or none" if kind is not float else ""))
    if kind is str:
        return value if isinstance(value, str) else refuse("a string")
    if kind == Tuple[str, ...]:
        if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            return tuple(value)
        return refuse("a list of map names, files or folders")
    if kind is tuple:
        if isinstance(value, (list, tuple)) and all(_is_integer(v) for v in value):
            return tuple(int(v) for v in value)
        return refuse("a list of integers")
    return value


def _fail(field, value, allowed):
    raise ValueError(f"config field {field!r} = {value!r} is out of range; allowed: {allowed}")


class _AsEnv:
    """A Config read under the env's names of the settings it shares with LimoConfig."""

    def __init__(self, config: Config):
        self._config = config

    def __getattr__(self, name: str):
        return getattr(self._config, CONFIG_NAMES.get(name, name))


def _env_checks(c: Config) -> list:
    """The env's rules (envs.limo.config.limo_rules) of the settings Config shares with it, on Config's fields."""
    fields = {f.name for f in dataclasses.fields(Config)}
    env = _AsEnv(c)
    return [
        (CONFIG_NAMES.get(r.field, r.field), r.holds(env), r.allowed(env))
        for r in limo_rules()
        if CONFIG_NAMES.get(r.field, r.field) in fields
    ]


def _checks(c: Config) -> list:
    """(field, holds, allowed values) for every rule a Config must meet."""
    return [
        ("algo", c.algo in ALGORITHMS, " | ".join(ALGORITHMS)),
        ("hz", c.hz > 0, "> 0 (Hz)"),
        ("total_steps", c.total_steps >= 1, ">= 1"),
        *_env_checks(c),
        ("progress_shaping", c.progress_shaping >= 0, ">= 0"),
        ("charges", c.charges in ("scaled", "flat"), "scaled | flat"),
        ("goal_reward", c.goal_reward in ("scaled", "unscaled"), "scaled | unscaled"),
        ("demo_fraction", 0.0 <= c.demo_fraction < 1.0, "[0, 1)"),
        ("demo_tasks_per_goal", c.demo_tasks_per_goal >= 1, ">= 1"),
        ("demo_explore_share", 0.0 <= c.demo_explore_share <= 1.0, "[0, 1]"),
        ("discount", c.discount in ("per_step", "per_second"), "per_step | per_second"),
        (
            "n_step",
            c.n_step >= 1 and (c.n_step == 1 or c.discount == "per_second"),
            ">= 1, and 1 unless discount = per_second",
        ),
        ("num_envs", c.num_envs >= 1, ">= 1"),
        ("devices", c.devices >= 0, ">= 0 (0: all devices JAX sees)"),
        ("num_envs", c.devices == 0 or c.num_envs % c.devices == 0, f"a multiple of devices = {c.devices}"),
        ("batch_size", c.devices == 0 or c.batch_size % c.devices == 0, f"a multiple of devices = {c.devices}"),
        ("updates_per_iteration", c.updates_per_iteration >= 1, ">= 1"),
        ("batch_size", c.batch_size >= 1, ">= 1"),
        ("buffer_capacity", c.buffer_capacity >= c.num_envs, f">= num_envs = {c.num_envs}"),
        ("random_steps", c.random_steps >= 0, ">= 0"),
        ("hidden_sizes", len(c.hidden_sizes) >= 1 and min(c.hidden_sizes) >= 1, "one or more sizes >= 1"),
        ("gamma", 0.0 <= c.gamma < 1.0, "[0, 1)"),
        ("tau", 0.0 < c.tau <= 1.0, "(0, 1]"),
        ("actor_lr", c.actor_lr > 0, "> 0"),
        ("critic_lr", c.critic_lr > 0, "> 0"),
        ("alpha_lr", c.alpha_lr >= 0, ">= 0"),
        ("init_alpha", c.init_alpha > 0, "> 0"),
        ("reward_scale", c.reward_scale > 0, "> 0"),
        ("actor_critics", c.actor_critics in ("updated", "previous"), "updated | previous"),
        (
            "relabel_fraction",
            0.0 <= c.relabel_fraction <= 1.0 and (c.relabel_fraction == 0 or c.progress != "paper"),
            "[0, 1], and 0 when progress = paper",
        ),
        ("alpha_task", c.alpha_task >= 0, ">= 0"),
        ("seac_alpha_eps", c.seac_alpha_eps >= 0, ">= 0"),
        ("alpha_tau", c.alpha_tau >= 0, ">= 0"),
        ("psi", c.psi >= 0, ">= 0"),
        (
            "alpha_max",
            c.alpha_max is None or c.alpha_max >= c.init_alpha_m,
            f"None or >= init_alpha_m = {c.init_alpha_m}",
        ),
        ("k_update", c.k_update >= 2, ">= 2 (a slope needs two episodes)"),
        ("init_alpha_m", c.init_alpha_m > 0, "> 0"),
        ("chunk_iterations", c.chunk_iterations >= 1, ">= 1"),
        ("eval_every_chunks", c.eval_every_chunks >= 1, ">= 1"),
        ("eval_tasks", c.eval_tasks >= 1, ">= 1"),
        ("checkpoint_every_chunks", c.checkpoint_every_chunks >= 1, ">= 1"),
    ]


def validate(c: Config) -> None:
    for field, ok, allowed in _checks(c):
        if not ok:
            _fail(field, getattr(c, field), allowed)
    try:
        resolve_arena(c.map)
    except ArenaError as error:
        raise ValueError(f"config field 'map' = {c.map!r}: {error}") from None
    try:
        resolve_maps(c.maps)
    except ArenaError as error:
        raise ValueError(f"config field 'maps' = {c.maps!r}: {error}") from None


def allowed_values() -> dict:
    """{field: its allowed values, in words} (as the defaults' rules state them), for --help."""
    allowed = {}
    for field, _, text in _checks(Config()):
        allowed[field] = f"{allowed[field]}; {text}" if field in allowed else text
    return allowed


def config_from_dict(values: dict) -> Config:
    """A recorded config (a run's or a sweep's config.json): a field it lacks was added later, and
    the run ran with the value every earlier run had (ADDED_LATER), whatever today's default."""
    known = {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown config field(s) {unknown}; known fields: {sorted(known)}")
    return Config(**{**ADDED_LATER, **values})


# The traced settings: the Config fields declared with traced=True, in Config's order.
SWEEPABLE = tuple(f.name for f in dataclasses.fields(Config) if f.metadata.get("traced"))


@struct.dataclass
class HParams:
    """The Config scalars the compiled program takes as traced inputs: the fields declared with
    traced=True (SWEEPABLE), in Config's order, each a float32 array, alpha_max +inf for no cap. A
    sweep varies them without recompiling. `HParams.from_config(config, **overrides)`; a test holds
    these fields to the declarations."""

    progress_shaping: jnp.ndarray
    gamma: jnp.ndarray
    tau: jnp.ndarray
    actor_lr: jnp.ndarray
    critic_lr: jnp.ndarray
    alpha_lr: jnp.ndarray
    init_alpha: jnp.ndarray
    reward_scale: jnp.ndarray
    alpha_task: jnp.ndarray
    seac_alpha_eps: jnp.ndarray
    alpha_tau: jnp.ndarray
    psi: jnp.ndarray
    alpha_max: jnp.ndarray
    init_alpha_m: jnp.ndarray

    @classmethod
    def from_config(cls, c: Config, **overrides) -> "HParams":
        values = {name: getattr(c, name) for name in SWEEPABLE}
        values.update(overrides)
        if values["alpha_max"] is None:  # no cap
            values["alpha_max"] = math.inf
        return cls(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})
