"""The missed-task report's two judgments: from which step a driven path stands still, and how a
task that is not clean ended."""

import numpy as np

from experiments.paper import missed_tasks


def test_still_from_is_the_step_after_the_last_move_when_enough_steps_stand_still():
    """Catches a stop read from a momentary pause, or from the first slow step instead of the last move."""
    moving = np.cumsum(np.full((50, 2), 0.01), axis=0)  # 50 points, 49 moving steps
    pause = np.repeat(moving[-1:], 5, axis=0)  # stands 5 steps: too few to count
    creep = moving[-1] + np.cumsum(np.full((10, 2), 1e-3), axis=0)  # moves on, slowly
    rest = np.repeat(creep[-1:], missed_tasks.STILL_STEPS, axis=0)
    path = np.concatenate([moving, pause, creep, rest])
    # the last move is the step into creep's last point; from there every step stands still
    assert missed_tasks.still_from(path) == len(moving) + len(pause) + len(creep) - 1
    assert missed_tasks.still_from(np.concatenate([moving, pause])) is None  # 5 steps still: not standing
    assert missed_tasks.still_from(moving) is None
    assert missed_tasks.still_from(np.zeros((40, 2))) == 0


def test_how_it_ended_names_a_line_before_running_out_of_steps():
    per_task = {"success": [0.0, 1.0, 0.0, 0.0], "line_steps": [0.0, 2.0, 0.0, 0.0],
                "arc_line_steps": [1.0, 0.0, 0.0, 0.0], "steps": [500.0, 40.0, 500.0, 12.0]}  # fmt: skip
    ended = [missed_tasks.how_it_ended(per_task, task, max_steps=500) for task in range(4)]
    assert ended == ["touched a line", "touched a line", "out of steps", "ended early (off the map or a region)"]
