"""experiments/paper/durations.py: the hold statistics against sums written out by hand, and the
pairing (only tasks every run solved cleanly count, per goal too)."""

import numpy as np
import pytest

from experiments.paper import durations


def _episode(holds, speeds, goal):
    holds = np.asarray(holds, float)
    return {"actions": np.stack([holds, speeds, np.zeros_like(holds)], 1), "steps": len(holds), "goal_index": goal}


def test_hold_stats_are_the_sums_over_every_hold_of_the_tasks_given():
    a = _episode([0.5, 0.2, 0.1], [1.0, 0.5, 0.2], 0)
    b = _episode([0.4, 0.4], [0.8, 0.6], 1)
    got = durations.hold_stats([a, b], d_max=0.5)
    assert got["tasks"] == 2 and got["holds_per_task"] == pytest.approx(2.5)
    assert got["time_per_task_s"] == pytest.approx((0.8 + 0.8) / 2)
    assert got["hold_mean_s"] == pytest.approx(1.6 / 5)
    assert got["share_at_d_max"] == pytest.approx(1 / 5)  # 0.5 only: 0.4 is under 98 % of 0.5
    weighted = (0.5 * 1.0 + 0.2 * 0.5 + 0.1 * 0.2 + 0.4 * 0.8 + 0.4 * 0.6) / 1.6
    assert got["speed_time_weighted_m_s"] == pytest.approx(weighted)
    assert got["first_hold_s"] == pytest.approx(0.45) and got["last_hold_s"] == pytest.approx(0.25)
    assert got["hold_quartiles_s"][1] == pytest.approx(0.4)


def test_only_tasks_every_run_solved_cleanly_are_compared(monkeypatch):
    runs = {
        "a": {"algo": "moseac", "clean": np.array([True, True, False]), "d_max": 0.5,
              "episodes": [_episode([0.5], [1.0], 0), _episode([0.3, 0.3], [1.0, 1.0], 1), _episode([0.1], [1.0], 1)]},
        "b": {"algo": "seac", "clean": np.array([True, False, True]), "d_max": 0.5,
              "episodes": [_episode([0.2, 0.2], [1.0, 1.0], 0), _episode([0.5], [1.0], 1), _episode([0.5], [1.0], 1)]},
    }  # fmt: skip
    monkeypatch.setattr(durations, "drives", lambda spec: runs[spec])
    result = durations.study(["a", "b"])
    assert result["paired_tasks"] == 1
    assert result["arms"]["moseac (a)"]["time_per_task_s"] == pytest.approx(0.5)
    assert result["arms"]["seac (b)"]["holds_per_task"] == pytest.approx(2.0)
    assert list(result["per_goal"]) == ["0"]  # goal 1's tasks were each solved by one run only
    assert result["clean_success"] == {"moseac (a)": pytest.approx(2 / 3), "seac (b)": pytest.approx(2 / 3)}
