"""Step 4 on the simulated robot: a policy drives it through the ROS node's controller and the drive
is recorded as a bag that the dynamics reader takes as it is."""

import json
import math

import numpy as np
import pytest

pytest.importorskip("rosbags")

from envs.dynamics_pipeline import policy_drives  # noqa: E402
from envs.dynamics_pipeline.bags import read_bag  # noqa: E402
from envs.limo import map_data  # noqa: E402
from envs.limo.arena import points_in_polygon, segment_distance  # noqa: E402
from vtsrl.controller import POSITION_SCALE  # noqa: E402


class Pursuit:
    """A hand-written policy with an exported policy's interface: it steers toward the goal (read
    from the observation, as the network does) at half speed, each command held 0.25 s."""

    d_min, d_max, fixed_duration = 0.02, 0.5, None

    def act(self, obs):
        x, y, gx, gy = obs[0, :4] * POSITION_SCALE
        heading = obs[0, 5] * math.pi
        error = (math.atan2(gy - y, gx - x) - heading + math.pi) % (2 * math.pi) - math.pi
        return np.array([[0.25, 0.5, float(np.clip(1.5 * error, -1.0, 1.0))]], np.float32)


def _path_touches_a_line(poses) -> bool:
    """Independent of the module's judge: every consecutive pair of true positions, through the
    arena's helpers on plain tuples."""
    for (x0, y0), (x1, y1) in zip(poses[:-1], poses[1:]):
        if any(segment_distance((x0, y0, x1, y1), tuple(s)) == 0.0 for s in map_data.PAPER.inner_segments):
            return True
        if any(points_in_polygon(x1, y1, p) for p in map_data.PAPER.region_polygons):
            return True
    return False


def test_a_drive_is_recorded_as_the_rows_the_reader_takes(tmp_path):
    """Catches a recorder whose commands, holds or poses do not line up with what the controller
    decided: every decision comes back as one row, its command, its hold and its start pose."""
    drives = policy_drives.drive_tasks(Pursuit(), tasks_per_goal=1, seed=3)
    assert len(drives) == len(map_data.PAPER.goals)
    path = tmp_path / "drive"
    policy_drives.write_drives(path, drives, storage="sqlite3")
    back = read_bag(path)
    assert len(back) == sum(d.decisions for d in drives)
    assert len(np.unique(back.segment)) == len(drives)  # the pause between drives ends each history
    commands = np.concatenate([np.asarray(d.commands[:-1]) for d in drives])
    np.testing.assert_allclose(back.inputs[:, 5:7], commands[:, 1:], atol=1e-12)
    # each command held for its 0.25 s, but a drive's last: the robot stops on the pose at the goal
    last = np.r_[np.diff(back.segment) != 0, True]
    np.testing.assert_allclose(back.inputs[~last, 4], 0.25, atol=1e-6)
    assert (back.inputs[last, 4] <= 0.25 + 1e-6).all()
    starts = {(round(p[0], 6)): p for p in drives[0].poses}
    first = drives[0]
    for k, (t, _, _) in enumerate(first.commands[:-1]):
        np.testing.assert_allclose(back.inputs[k, [0, 1, 3]], np.asarray(starts[round(t, 6)])[[1, 2, 3]], atol=1e-9)
    # the tracker's pose at 100 Hz: 25 poses per 0.25 s decision, one more where the dead time ends
    assert first.decisions * 25 + 1 <= len(first.poses) <= first.decisions * 27 + 1


def test_the_pursuit_reaches_goals_and_the_judge_agrees_with_an_independent_one():
    """Catches a judge that calls a path through a region clean (or a clean one not): straight
    pursuit from the start pocket cuts through regions to some goals and not to others."""
    rng = np.random.default_rng(0)
    verdicts = []
    for goal in map_data.PAPER.goals:
        drive = policy_drives.drive_one(Pursuit(), goal, np.random.default_rng(rng.integers(1 << 30)))
        truth = drive.path
        # the tracked poses are the true ones plus the tracker's noise (0.3 mm per axis)
        assert np.abs(np.asarray([p[1:3] for p in drive.poses]) - np.asarray(truth)).max() < 6 * 0.0003
        reached = drive.reason == "goal reached"
        verdicts.append(drive.clean)
        assert drive.clean == (reached and not _path_touches_a_line(truth))
        assert 0.25 * (drive.decisions - 1) < drive.seconds <= 0.25 * drive.decisions + 1e-9
    assert any(verdicts) and not all(verdicts)


def test_the_command_refuses_an_existing_bag_and_prints_its_figures(tmp_path, capsys, monkeypatch):
    from train import dynamics

    monkeypatch.setattr(dynamics, "OnnxPolicy", lambda path: _named(Pursuit(), map="paper", trained_maps=[]))
    out = tmp_path / "drive"
    assert dynamics.main(["drive", "--policy", "p.onnx", "--out", str(out), "--tasks-per-goal", "1"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["tasks"] == 8 and 0.0 <= figures["clean_success_rate"] <= figures["goal_reached_rate"]
    assert len(read_bag(out)) == figures["commands"]
    written = sorted(p.name for p in out.iterdir())
    assert dynamics.main(["drive", "--policy", "p.onnx", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == written  # the first recording untouched


def _named(policy, **attributes):
    for name, value in attributes.items():
        setattr(policy, name, value)
    return policy


@pytest.mark.parametrize("successes,trials", [(0, 128), (104, 128), (128, 128), (3, 7), (1, 1)])
def test_the_wilson_interval_is_scipys(successes, trials):
    from scipy.stats import binomtest

    expected = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="wilson")
    got = policy_drives.wilson_interval(successes, trials)
    assert got == pytest.approx((expected.low, expected.high), abs=1e-12)


def test_the_summary_counts_per_goal_and_off_the_map():
    def drive(goal, clean, reason, decisions):
        return policy_drives.Drive(goal, reason, clean, decisions, 1.0, [], [], [])

    drives = [drive((1.2, 0.0), True, "goal reached", 5), drive((1.2, 0.0), False, "left the map", 9),
              drive((0.0, 1.2), True, "goal reached", 4), drive((0.0, 1.2), True, "goal reached", 6)]  # fmt: skip
    figures = policy_drives.summary(drives)
    assert figures["clean_success_rate"] == 0.75 and figures["left_the_map"] == 1
    assert figures["clean_success_per_goal"] == {"1.2,0": 0.5, "0,1.2": 1.0}
    assert figures["actions_mean"] == 5.0 and figures["commands_per_drive"] == 6.0
    assert figures["clean_success_interval"][0] < 0.75 < figures["clean_success_interval"][1]


def test_the_line_guard_flag_is_checked_and_cuts_holds_only_when_on(tmp_path, capsys, monkeypatch):
    """--line-guard out of its range, or on a fixed-rate policy, is one clear line (exit 2, nothing
    written); on the hand-written policy it cuts some holds (its 0.25 s straight-line holds pass
    near the regions) and off it cuts none."""
    from train import dynamics

    monkeypatch.setattr(dynamics, "OnnxPolicy", lambda path: _named(Pursuit(), map="paper", trained_maps=[]))
    assert dynamics.main(["drive", "--policy", "p.onnx", "--out", str(tmp_path / "a"), "--line-guard", "0.5"]) == 2
    assert "--line-guard 0.5; allowed: [0, 0.3] m" in capsys.readouterr().err and not (tmp_path / "a").exists()
    figures = {}
    for guard in ("0", "0.05"):
        out = tmp_path / f"guard-{guard}"
        assert dynamics.main(["drive", "--policy", "p.onnx", "--out", str(out), "--tasks-per-goal", "1",
                              "--line-guard", guard]) == 0  # fmt: skip
        figures[guard] = json.loads(capsys.readouterr().out)
    assert figures["0"]["guarded_holds"] == 0 < figures["0.05"]["guarded_holds"]
    fixed = _named(Pursuit(), map="paper", trained_maps=[], fixed_duration=0.05)
    monkeypatch.setattr(dynamics, "OnnxPolicy", lambda path: fixed)
    assert dynamics.main(["drive", "--policy", "p.onnx", "--out", str(tmp_path / "b"), "--line-guard", "0.05"]) == 2
    assert "only for a policy that chooses its holds" in capsys.readouterr().err
