"""The env's settings (`LimoConfig`) and the rule of each: the defaults are the paper's env."""

import dataclasses
from typing import Optional, Tuple, Union

from envs.limo.dynamics import DynamicsModel
from envs.limo.settings import one_of, rule, setting

DEFAULT_DYNAMICS = "transformer"  # the bundled model, envs/limo/assets/transformer.msgpack
PROGRESS_TERMS = ("paper", "delta", "none")


@dataclasses.dataclass(frozen=True)
class LimoConfig:
    """Static settings: each fixes a shape or a branch of the compiled step. The defaults are the
    paper's env; vtsrl.config.Config trains on other values of some (its own defaults say which)."""

    map: str = setting("paper", "the arena: a bundled map's name (paper) or a map file's path (docs/maps.md)")
    maps: Tuple[str, ...] = setting(
        (),
        "many arenas in one run, in place of map: bundled names, map files or folders of them (comma-separated); "
        "each episode's goal is drawn over every map's goals and drives on its map",
    )
    dynamics: Union[str, DynamicsModel] = setting(DEFAULT_DYNAMICS, "the motion model: a name, a file or a model")
    fixed_duration: Optional[float] = setting(
        None, "seconds of every action (fixed-rate SAC, 2 action dims); None: chosen"
    )
    d_min: float = setting(0.02, "shortest action duration, in seconds")
    d_max: float = setting(0.5, "longest action duration, in seconds")
    max_steps: int = setting(500, "actions per episode before it is cut off")
    progress: str = setting("paper", "R_t's own progress term: paper (d0 - d), delta (d_prev - d) or none")
    progress_scale: float = setting(1.0, "reward per meter of progress inside R_t (the paper's: 1)")
    distance: str = setting(
        "euclidean", "distance to the goal in rewards and observations: euclidean, or geodesic (around the regions)"
    )
    geodesic_clearance: float = setting(0.0, "distance kept from the lines by the geodesic paths, in m")
    start_heading: str = setting(
        "facing_opening", "heading of the start: facing_opening (toward the nearest lane, +- heading_noise) or uniform"
    )
    heading_noise: float = setting(0.1, "half-width of the facing_opening heading's noise, in rad")
    goal_radius: Optional[float] = setting(None, "distance to the goal that counts as reached, in m; None: the map's")
    # "continue" is the paper's order: a line charge, and the episode goes on.
    line_crossing: str = setting(
        "continue",
        "entering a region: continue (the paper's rule: a charge, the episode goes on) or terminate (ends the "
        "episode with the charge, as leaving the map does, so a success never cuts through one)",
    )
    # A long step can clip a corner its chord misses; the arc is sampled at ARC_POINTS points.
    line_check: str = setting(
        "chord",
        "which path of a move the line and boundary rules judge: chord (p0 -> p1, the paper's straight move) "
        "or chord_and_arc (also the arc driven holding the steering for the whole duration)",
    )
    # The robot drives a hold open loop through its motor's lag: a path the model says grazes a line
    # touches it on a floor the model does not know exactly.
    line_clearance: float = setting(
        0.0,
        "distance from a line within which a move counts as touching it, in m (charged, and ending the episode "
        "with line_crossing=terminate); evaluations judge the lines themselves",
    )
    # So an evaluation can report the arc's verdict (metrics arc_on_line / arc_out_of_map) under
    # the chord rule too.
    judge_arc: bool = setting(False, "compute the arc's verdict into the metrics even when line_check is chord")
    goals: Optional[tuple] = setting(None, "((x, y), ...) in place of the map's 8 goals (easy variants, tests)")
    random_start_fraction: float = setting(
        0.0,
        "share of resets that start anywhere in free space with any heading (exploring starts); the rest, "
        "and every evaluation task, start at the paper's start",
    )
    reward_goal: float = setting(500.0, "R_t on reaching the goal")
    reward_line: float = setting(-30.0, "R_t's charge on a step that touches a line or enters a region")
    reward_boundary: float = setting(-100.0, "R_t's charge on leaving the map (ends the episode)")
    lidar_max_range: float = setting(4.0, "range reported by a ray that hits nothing, in m")
    auto_reset: bool = setting(True, "a finished episode's next state is a fresh start (brax's convention off)")
    checked: bool = setting(False, "NaN actions raise through checkify instead of reading as 0")

    def __post_init__(self):
        for rule_ in limo_rules():
            if not rule_.holds(self):
                raise ValueError(
                    f"LimoConfig.{rule_.field}={getattr(self, rule_.field)!r} is out of range; "
                    f"allowed: {rule_.allowed(self)}"
                )


def limo_rules() -> list:
    """The rule of each LimoConfig setting that has one. vtsrl.config.Config checks the rules of
    the settings it shares with the env on its own fields (max_steps there: max_episode_steps)."""
    return [
        one_of("progress", PROGRESS_TERMS),
        one_of("distance", ("euclidean", "geodesic")),
        one_of("line_crossing", ("continue", "terminate")),
        one_of("start_heading", ("facing_opening", "uniform")),
        one_of("line_check", ("chord", "chord_and_arc")),
        rule("d_min", lambda c: c.d_min > 0, "> 0 seconds"),
        rule("d_max", lambda c: c.d_max > c.d_min, lambda c: f"> d_min = {c.d_min}"),
        rule("fixed_duration", lambda c: c.fixed_duration is None or c.fixed_duration > 0, "None or > 0 seconds"),
        rule("max_steps", lambda c: _is_int(c.max_steps) and c.max_steps >= 1, "an integer >= 1"),
        rule("progress_scale", lambda c: c.progress_scale > 0, "> 0"),
        rule("goal_radius", lambda c: c.goal_radius is None or c.goal_radius > 0, "None or > 0"),
        rule(
            "maps",
            lambda c: isinstance(c.maps, tuple) and all(isinstance(m, str) and m for m in c.maps),
            "a tuple of map names, files or folders (empty: the one map)",
        ),
        rule("goals", lambda c: c.goals is None or not c.maps, "None when maps is set (each map has its goals)"),
        rule("map", lambda c: c.map == "paper" or not c.maps, "the default (paper) when maps is set: maps names all"),
        rule(
            "goals",
            lambda c: c.goals is None or (len(c.goals) >= 1 and all(len(g) == 2 for g in c.goals)),
            "None or a non-empty sequence of (x, y) pairs",
        ),
        rule("random_start_fraction", lambda c: 0.0 <= c.random_start_fraction <= 1.0, "[0, 1]"),
        rule("heading_noise", lambda c: c.heading_noise >= 0, ">= 0"),
        rule("lidar_max_range", lambda c: c.lidar_max_range > 0, "> 0"),
        # The narrowest corridor is 0.4 m and every goal and the start lie >= 0.2 m from a line.
        rule("geodesic_clearance", lambda c: 0.0 <= c.geodesic_clearance < 0.18, "[0, 0.18) m"),
        rule("line_clearance", lambda c: 0.0 <= c.line_clearance <= 0.15, "[0, 0.15] m"),
    ]


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
