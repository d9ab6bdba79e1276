"""vtsrl/algorithms.py on its own: the learner's reward of every algorithm and option on five
hand-built rows (a goal step, a terminating line step, a plain step, a line step the episode goes on
after, a step off the map), each expected value computed by hand in the comments; and env_config's
copy of every env field. No compile beyond a few jnp operations: each test takes well under a second."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from envs.limo.config import DEFAULT_DYNAMICS, LimoConfig
from envs.limo.settings import shared_settings
from vtsrl.algorithms import env_config, goal_part, learner_reward
from vtsrl.config import (
    CONFIG_NAMES,
    LEARNER_LINE_CLEARANCE,
    SHARED_ENV_SETTINGS,
    TRAINING_ENV_DEFAULTS,
    Config,
    HParams,
    config_from_dict,
)
from vtsrl.scheduler import init_scheduler

# rows:        goal    line (ends)  plain   line (goes on)  off the map
R_T = [500.0, -30.0, 6.0, -28.0, -100.0]
PROGRESS = [0.1, 0.05, -0.2, 0.3, 0.0]
CHARGE = [0.0, -30.0, 0.0, -30.0, -100.0]
DURATION = [0.5, 0.25, 0.1, 0.08, 0.2]
TERMINAL = [1.0, 1.0, 0.0, 0.0, 1.0]
ALPHA_M, ALPHA_EPS, SHAPING = 2.0, 0.05, 4.0
# MOSEAC's alpha_m * D_min / D per row (D_min 0.02): 0.08, 0.16, 0.4, 0.5, 0.2

EXPECTED = {
    # alpha_m * D_min/D * (R_t - goal) - alpha_eps + alpha_m * goal + 4 progress
    ("moseac", "unscaled", "scaled"): [
        0.0 - 0.05 + 1000.0 + 0.4,  # goal: 500 paid unscaled, 2 * 500
        -30 * 0.16 - 0.05 + 0.2,
        6 * 0.4 - 0.05 - 0.8,
        -28 * 0.5 - 0.05 + 1.2,
        -100 * 0.2 - 0.05,
    ],
    # the paper's: the goal's 500 scaled by D_min/D too
    ("moseac", "scaled", "scaled"): [
        500 * 0.08 - 0.05 + 0.4,
        -30 * 0.16 - 0.05 + 0.2,
        6 * 0.4 - 0.05 - 0.8,
        -28 * 0.5 - 0.05 + 1.2,
        -100 * 0.2 - 0.05,
    ],
    # flat charges: the charge taken out of R_t and paid as it is
    ("moseac", "unscaled", "flat"): [1000.35, 0.0 - 0.05 - 30 + 0.2, 1.55, 2 * 0.5 - 0.05 - 30 + 1.2, 0.0 - 0.05 - 100],
    # SEAC: 3 R_t - 0.1 - 0.11 D + 4 progress (goal_reward does not apply to it)
    ("seac", "unscaled", "scaled"): [
        1500 - 0.1 - 0.055 + 0.4,
        -90 - 0.1 - 0.0275 + 0.2,
        18 - 0.1 - 0.011 - 0.8,
        -84 - 0.1 - 0.0088 + 1.2,
        -300 - 0.1 - 0.022,
    ],
    ("seac", "unscaled", "flat"): [
        1500.245,
        0 - 0.1 - 0.0275 - 30 + 0.2,
        17.089,
        6 - 0.1 - 0.0088 - 30 + 1.2,
        0 - 0.1 - 0.022 - 100,
    ],
    # SAC: R_t + 4 progress, whichever option
    ("sac", "unscaled", "scaled"): [500.4, -29.8, 5.2, -26.8, -100.0],
    ("sac", "scaled", "flat"): [500.4, -29.8, 5.2, -26.8, -100.0],
}


def _reward(algo, goal_reward, charges, terminal=TERMINAL):
    config = Config(algo=algo, goal_reward=goal_reward, charges=charges, progress_shaping=SHAPING)
    scheduler = init_scheduler(5, config.k_update, 1.0).replace(
        alpha_m=jnp.float32(ALPHA_M), alpha_eps=jnp.float32(ALPHA_EPS)
    )
    f = lambda v: None if v is None else jnp.asarray(v, jnp.float32)
    return learner_reward(
        config, f(R_T), f(PROGRESS), f(CHARGE), f(DURATION), scheduler, HParams.from_config(config), f(terminal)
    )


@pytest.mark.parametrize("algo,goal_reward,charges", sorted(EXPECTED))
def test_learner_reward_of_each_algorithm_and_option_on_hand_computed_rows(algo, goal_reward, charges):
    """Catches: the goal found on a non-terminal step (`|` for `&`, `terminal >= 0`) or on a charged
    one (`charge != 0`), never found (`terminal > 1`, `charge == 1`), a non-goal row given a goal of 1;
    the goal rule applied to SEAC (`or` for `and`) or under "scaled"; the goal paid with the wrong
    sign or divided by alpha_m; the flat charge's sign; the shaping divided by progress; SEAC's
    alpha_eps or alpha_tau with the wrong sign or D divided; MOSEAC's D_min/D inverted or alpha_eps
    added; the algorithm's string compared wrongly (a SAC row paid SEAC's or MOSEAC's reward)."""
    got = np.asarray(_reward(algo, goal_reward, charges), np.float64)
    np.testing.assert_allclose(got, EXPECTED[(algo, goal_reward, charges)], rtol=1e-6, atol=1e-4)


def test_the_goal_part_is_r_t_on_uncharged_terminal_steps_and_zero_elsewhere():
    """Catches each comparison in goal_part flipped or shifted, and its 0 made 1."""
    got = np.asarray(goal_part(jnp.asarray(R_T), jnp.asarray(CHARGE), jnp.asarray(TERMINAL)))
    np.testing.assert_array_equal(got, [500.0, 0.0, 0.0, 0.0, 0.0])


def test_the_unscaled_goal_needs_the_terminal_flag_and_nothing_else_does():
    """MOSEAC with goal_reward="unscaled" refuses a call without `terminal`, with its message;
    "scaled", SEAC and SAC do not need it. Catches the check inverted (`is not None`) and the message
    lost or changed."""
    message = r"^learner_reward with goal_reward='unscaled' needs the step's terminal flag$"
    with pytest.raises(ValueError, match=message):
        _reward("moseac", "unscaled", "scaled", terminal=None)
    for algo, goal_reward in (("moseac", "scaled"), ("seac", "unscaled"), ("sac", "unscaled")):
        got = np.asarray(_reward(algo, goal_reward, "scaled", terminal=None))
        np.testing.assert_allclose(got, EXPECTED[(algo, goal_reward, "scaled")], rtol=1e-6, atol=1e-4)


def test_env_config_copies_every_env_field_of_the_config():
    """Every field env_config maps, set away from both Config's and LimoConfig's defaults, reaches
    the LimoConfig; "default" dynamics is the bundled model; overrides win. Catches a field dropped,
    set to None or misspelt, the default-dynamics rule inverted, and the overrides ignored."""
    config = Config(
        algo="sac",
        hz=10.0,
        dynamics="kinematic",
        d_min=0.03,
        d_max=0.4,
        max_episode_steps=77,
        progress="delta",
        progress_scale=2.5,
        distance="geodesic",
        geodesic_clearance=0.07,
        start_heading="uniform",
        line_crossing="terminate",
        line_check="chord_and_arc",
        line_clearance=0.09,
        random_start_fraction=0.45,
    )
    expected = dict(
        dynamics="kinematic",
        fixed_duration=0.1,
        d_min=0.03,
        d_max=0.4,
        max_steps=77,
        progress="delta",
        progress_scale=2.5,
        distance="geodesic",
        geodesic_clearance=0.07,
        start_heading="uniform",
        line_crossing="terminate",
        line_check="chord_and_arc",
        line_clearance=0.09,
        random_start_fraction=0.45,
    )
    got = dataclasses.asdict(env_config(config))
    for name, value in expected.items():
        assert got[name] == (pytest.approx(value) if isinstance(value, float) else value), name
    # the rest stay LimoConfig's defaults
    assert got["auto_reset"] is True and got["goals"] is None and got["judge_arc"] is False
    assert env_config(Config()).dynamics == DEFAULT_DYNAMICS != "default"
    assert env_config(Config(algo="moseac", dynamics="kinematic")).fixed_duration is None
    overridden = env_config(config, max_steps=9, goals=((0.25, 0.0),))
    assert overridden.max_steps == 9 and overridden.goals == ((0.25, 0.0),) and overridden.d_min == 0.03


def test_each_env_setting_is_declared_once_and_training_differs_only_where_it_says():
    """Config declares none of LimoConfig's settings again (dynamics excepted: training's names a
    bundled default); each shared one has the env's meaning, and the env's default unless
    TRAINING_ENV_DEFAULTS gives training's."""
    limo = {f.name: f for f in dataclasses.fields(LimoConfig)}
    declared_here = set(Config.__dict__["__annotations__"])
    assert declared_here & ({CONFIG_NAMES.get(n, n) for n in limo}) == {"dynamics"}
    fields, defaults = {f.name: f for f in dataclasses.fields(Config)}, Config()
    for name in SHARED_ENV_SETTINGS:
        own = CONFIG_NAMES.get(name, name)
        assert fields[own].metadata["help"] == limo[name].metadata["help"], own
        training_default = TRAINING_ENV_DEFAULTS.get(own, limo[name].default)
        if training_default is None:  # the learner's own, filled in when the Config is made
            training_default = LEARNER_LINE_CLEARANCE[defaults.algo]
        assert getattr(defaults, own) == training_default, own
    assert defaults.line_clearance == 0.05 != LimoConfig().line_clearance
    with pytest.raises(ValueError, match=r"defaults for settings not shared: \['d_max'\]"):
        shared_settings(LimoConfig, ("d_min",), "Settings", defaults={"d_max": 1.0})


def test_each_learner_trains_with_its_own_line_clearance_unless_one_is_given():
    """MOSEAC and SAC keep 5 cm from the lines in training, SEAC none (the robot screen); a value
    given is kept whatever the learner, and a record states the value it ran with."""
    assert {a: Config(algo=a).line_clearance for a in ("moseac", "seac", "sac")} == {
        "moseac": 0.05,
        "seac": 0.0,
        "sac": 0.05,
    }
    assert Config(algo="seac", line_clearance=0.05).line_clearance == 0.05
    assert Config(algo="moseac", line_clearance=0.0).line_clearance == 0.0
    assert Config(algo="seac").to_dict()["line_clearance"] == 0.0
    assert env_config(Config(algo="seac")).line_clearance == 0.0
    assert env_config(Config(algo="moseac")).line_clearance == 0.05
    # a record from before the clearance existed ran without it; one that states it keeps it
    assert config_from_dict({"algo": "moseac"}).line_clearance == 0.0
    assert config_from_dict({"algo": "seac", "line_clearance": 0.05}).line_clearance == 0.05
