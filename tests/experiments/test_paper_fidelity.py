"""The paper's fidelity and compute figures: each metric against an independent computation
(DTW against a memoised recursion, ATE against known offsets and time shifts, control errors
against direct numpy), the compute schedule's windows and CPU-% with a fake clock, and one end-to-
end check that the robot loop builds the env's observations and follows the env's rules: a robot
that is exactly the nominal model reproduces the kinematic env."""

import functools
import statistics

import numpy as np
import pytest
from tiny_config import TINY

from experiments.paper import compute, fidelity

# DTW ---------------------------------------------------------------------------------------------


def _dtw_recursive(a, b):
    """(total, path length) by the textbook recursion, same tie order (diagonal, up, left)."""

    @functools.cache
    def best(i, j):
        local = float(np.linalg.norm(a[i] - b[j]))
        if i == 0 and j == 0:
            return local, 1
        options = [best(*p) for p in ((i - 1, j - 1), (i - 1, j), (i, j - 1)) if p[0] >= 0 and p[1] >= 0]
        cost, length = min(options, key=lambda o: o[0])  # min keeps the first of equal costs
        return local + cost, length + 1

    return best(len(a) - 1, len(b) - 1)


def test_dtw_equals_the_memoised_recursion_on_random_small_inputs():
    rng = np.random.default_rng(0)
    for _ in range(60):
        n, m = rng.integers(1, 8, 2)
        a, b = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
        total, length = fidelity.dtw(a, b)
        want_total, want_length = _dtw_recursive(a, b)
        assert total == pytest.approx(want_total, abs=1e-12)
        assert length == want_length


def test_dtw_hand_examples():
    # b repeats a's first point: the warping absorbs the repeat at no cost, path of 4 pairs
    a = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    b = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert fidelity.dtw(a, b) == (0.0, 4)
    assert fidelity.dtw([[0.0, 0.0]], [[3.0, 4.0]]) == (5.0, 1)
    # one point against three: every pair is on the path
    assert fidelity.dtw([[0.0, 0.0]], [[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]]) == (3.0, 3)


def test_dtw_refuses_bad_input_naming_it():
    with pytest.raises(ValueError, match="b must be a non-empty"):
        fidelity.dtw([[0.0, 0.0]], np.zeros((0, 2)))
    with pytest.raises(ValueError, match="same point size"):
        fidelity.dtw([[0.0, 0.0]], [[0.0, 0.0, 0.0]])


# ATE and time matching --------------------------------------------------------------------------


def _line(times, speed=0.5, offset=(0.0, 0.0)):
    times = np.asarray(times, float)
    return np.stack([speed * times + offset[0], np.full_like(times, offset[1])], 1)


def test_constant_offset_gives_that_ate():
    t = np.array([0.0, 0.1, 0.35, 0.5, 0.9])
    diff = fidelity.time_matched_differences(t, _line(t, offset=(0.0, 0.1)), t, _line(t))
    assert diff.shape == (4, 2)  # the shared start time is left out
    assert fidelity.absolute_trajectory_error([diff]) == pytest.approx(0.1)


def test_tasks_are_pooled_point_by_point_not_averaged_per_task():
    t1, t2 = np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.0, 1.0])
    d1 = fidelity.time_matched_differences(t1, _line(t1, offset=(0.1, 0.0)), t1, _line(t1))  # 3 points of 0.1
    d2 = fidelity.time_matched_differences(t2, _line(t2, offset=(0.0, 0.3)), t2, _line(t2))  # 1 point of 0.3
    want = np.sqrt((3 * 0.1**2 + 0.3**2) / 4)
    assert fidelity.absolute_trajectory_error([d1, d2]) == pytest.approx(want)
    assert want != pytest.approx(np.mean([0.1, 0.3]))  # the two definitions differ on this case


def test_time_matching_interpolates_the_real_path_and_sees_a_time_shift():
    real_t = np.array([0.0, 0.13, 0.4, 0.41, 0.8, 1.3, 2.0])  # irregular steps, as variable durations give
    sim_t = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 1.5])
    # same path in time, sampled at other instants: interpolation makes them agree exactly
    same = fidelity.time_matched_differences(sim_t, _line(sim_t), real_t, _line(real_t))
    assert np.abs(same).max() < 1e-12
    # the sim runs `lag` s behind on a 0.5 m/s line: every matched point is 0.5 * lag behind
    lag = 0.2
    behind = fidelity.time_matched_differences(sim_t, _line(sim_t - lag), real_t, _line(real_t))
    assert behind[:, 0] == pytest.approx(np.full(5, -0.5 * lag))
    assert fidelity.absolute_trajectory_error([behind]) == pytest.approx(0.5 * lag)


def test_only_the_overlap_in_time_is_matched():
    real_t, sim_t = np.array([0.0, 0.5, 1.0]), np.array([0.0, 0.4, 0.8, 1.2, 1.6])
    diff = fidelity.time_matched_differences(sim_t, _line(sim_t), real_t, _line(real_t))
    assert len(diff) == 2  # 0.4 and 0.8; 1.2 and 1.6 lie past the real episode's end


def test_bad_paths_are_refused_naming_the_field():
    t = np.array([0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match="real_xy must have shape"):
        fidelity.time_matched_differences(t, _line(t), t, _line(t)[:2])
    with pytest.raises(ValueError, match="sim_time must be strictly increasing"):
        fidelity.time_matched_differences(np.array([0.0, 0.2, 0.2]), _line(t), t, _line(t))
    with pytest.raises(ValueError, match="no matched points"):
        fidelity.absolute_trajectory_error([np.zeros((0, 2))])


# control errors ---------------------------------------------------------------------------------


def test_control_errors_over_the_common_prefix_against_numpy():
    rng = np.random.default_rng(3)
    sim = [rng.normal(size=(5, 3)), rng.normal(size=(2, 3))]
    real = [rng.normal(size=(3, 3)), rng.normal(size=(4, 3))]
    pooled = np.concatenate([sim[0][:3] - real[0], sim[1] - real[1][:2]])
    got = fidelity.control_errors(sim, real)
    assert got["steps"] == 5
    assert got["mae"] == pytest.approx(np.abs(pooled).mean())
    assert got["mse"] == pytest.approx((pooled**2).mean())
    assert got["mae_per_component"] == pytest.approx(np.abs(pooled).mean(axis=0))
    with pytest.raises(ValueError, match="task 1"):
        fidelity.control_errors(sim, [real[0], rng.normal(size=(4, 2))])


# compute ----------------------------------------------------------------------------------------


def test_actions_per_second_counts_solved_tasks_only():
    got = compute.actions_per_second(steps=[4, 10, 6], time_s=[2.0, 9.0, 1.0], success=[1, 0, 1])
    assert got["actions_per_s"] == pytest.approx(10 / 3.0) and got["tasks"] == 2
    none_solved = compute.actions_per_second([4, 10], [2.0, 3.0], [0, 0])
    assert none_solved["actions_per_s"] == pytest.approx(14 / 5.0) and none_solved["over"].startswith("all")
    with pytest.raises(ValueError, match="equal non-empty"):
        compute.actions_per_second([1, 2], [1.0], [1, 1])


def test_windows_hold_just_enough_driving_and_follow_each_other():
    durations = np.array([0.5, 0.02, 0.3, 0.11, 0.45])
    windows = compute.windows_of_driving(durations, window_s=2.0, num_windows=7)
    flat = np.concatenate(windows)
    assert np.array_equal(flat, np.arange(flat.size) % durations.size)  # consecutive, cycling
    for idx in windows:
        assert durations[idx].sum() >= 2.0 - 1e-9
        assert durations[idx[:-1]].sum() < 2.0  # one decision fewer would not fill the window
    fixed = compute.windows_of_driving(np.full(13, 1 / 60), window_s=1.0, num_windows=30)
    assert [len(w) for w in fixed] == [60] * 30  # float sums of 1/60 do not add or lose a decision


def test_measure_turns_clock_seconds_into_cpu_percent():
    ticks = iter(np.arange(0, 1000, 0.001))  # the fake clock advances 1 ms per reading
    calls = []

    def clock():
        return next(ticks)

    def infer(obs):
        calls.append(obs.shape)
        clock()  # each inference "costs" one extra tick

    obs = np.zeros((4, 49), np.float32)
    durations = np.full(4, 0.1)
    windows = compute.windows_of_driving(durations, 1.0, 3)  # 10 decisions, 1 s of driving each
    got = compute.measure(infer, obs, durations, windows, clock=clock)
    assert calls == [(1, 49)] * 30
    # per window: 10 inference ticks + the closing reading = 11 ms of clock over 1 s of driving
    assert got["cpu_percent"]["mean"] == pytest.approx(1.1) and got["cpu_percent"]["sd"] == pytest.approx(0, abs=1e-9)
    assert got["cpu_us_per_inference"]["mean"] == pytest.approx(1100.0)


def test_mean_sd_se_against_statistics():
    values = [1.0, 2.5, 4.0, 4.5]
    got = compute.mean_sd_se(values)
    assert got["mean"] == pytest.approx(statistics.mean(values))
    assert got["sd"] == pytest.approx(statistics.stdev(values))
    assert got["se"] == pytest.approx(statistics.stdev(values) / 2.0)


# end to end on a tiny run -----------------------------------------------------------------------

# evaluations and checkpoints only at the end, 40-step episodes, the trend checks at the default k_update
TINY = dict(TINY, eval_every_chunks=100, checkpoint_every_chunks=100, max_episode_steps=40, k_update=50)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from vtsrl.config import Config
    from vtsrl.trainer import train

    run_dir = tmp_path_factory.mktemp("fidelity") / "moseac"
    train(Config(algo="moseac", total_steps=320, **TINY), run_dir=run_dir, progress=False, tensorboard=False)
    return run_dir


@pytest.mark.slow
def test_a_nominal_robot_reproduces_the_kinematic_env_and_the_default_robot_does_not(tiny_run):
    from envs.dynamics_pipeline.robot_sim import DEFAULT_ROBOT, RobotParams
    from vtsrl.evaluation import task_set
    from vtsrl.onnx_evaluation import run_jax

    # no friction, an instant motor of gain 1, no dead time, no noise: V_new = V_target, the nominal model
    nominal = RobotParams(
        base_friction=0.0,
        patches=(),
        motor_tau=1e-6,
        motor_gain=1.0,
        dead_time=0.0,
        position_noise=0.0,
        heading_noise=0.0,
        speed_noise=0.0,
    )
    config, env, meta, act = fidelity.load_policy(tiny_run)
    keys, goals = task_set(config.eval_seed, 8, env.num_goals)
    # A smooth policy of small gain for the equivalence: a trained net can amplify the float32 vs
    # float64 rounding of the two simulators (1e-7 m a step) into millimetres over 40 closed-loop
    # steps, which says nothing about the robot model.
    gentle = lambda obs: np.stack(
        [0.3 * np.tanh(obs[:, 0]), 0.4 + 0.1 * np.tanh(obs[:, 1]), 0.3 * np.sin(obs[:, 5] * np.pi)], axis=1
    ).astype(np.float32)
    sim = fidelity.drive_env(env, meta, gentle, keys, goals)
    same = fidelity.drive_robot(env, meta, gentle, keys, goals, robot=nominal)
    assert max(e["steps"] for e in sim) >= 5  # the drives are long enough to show a drift
    # The env's episode ends where a move touches a line; the robot drives on to the goal (or off
    # the map), its drive judged unclean: the same decisions up to the env's end, the same verdict.
    assert all(r["steps"] >= s["steps"] for s, r in zip(sim, same))
    assert any(r["steps"] > s["steps"] for s, r in zip(sim, same)) or all(s["success"] for s in sim)
    assert [e["success"] for e in same] == [e["success"] for e in sim]
    # The poses at the decisions compared: the robot stops where it reaches the goal, mid-hold, the
    # env at the end of the hold that reached it.
    cut = lambda r, n: {**r, "time": r["time"][:n], "xy": r["xy"][:n], "actions": r["actions"][:n],
                        "obs": r["obs"][:n], "steps": n}  # fmt: skip
    same = [cut(r, s["steps"]) for s, r in zip(sim, same)]
    sim = [cut(s, s["steps"]) for s in sim]
    for s, r in zip(sim, same):
        assert np.abs(s["obs"] - r["obs"]).max() < 1e-4  # the env's observation, built from the robot's pose
    m = fidelity.fidelity_metrics(sim, same)
    assert m["ate_m"] < 1e-4 and m["dtw_combined_per_pair_m"] < 1e-4 and m["control_mae"] < 1e-4

    real = fidelity.drive_robot(env, meta, gentle, keys, goals, robot=DEFAULT_ROBOT)
    assert fidelity.fidelity_metrics(sim, real)["ate_m"] > 1e-3  # the lagging motor and friction show

    # the recorded drive counts steps and time as the evaluator does (on the run's evaluation tasks)
    keys, goals = task_set(config.eval_seed, config.eval_tasks, env.num_goals)
    drive = compute.decisions(fidelity.drive_env(env, meta, act, keys, goals))
    tasks = {k: np.asarray(v) for k, v in run_jax(tiny_run).items()}
    rate = compute.actions_per_second(drive["steps"], drive["time_s"], drive["success"])
    over = tasks["success"] > 0.5 if (tasks["success"] > 0.5).any() else np.ones(len(tasks["success"]), bool)
    assert rate["actions_per_s"] == pytest.approx(tasks["steps"][over].sum() / tasks["time"][over].sum(), rel=1e-5)
    assert len(drive["obs"]) == len(drive["durations"]) == int(rate["steps"])


@pytest.mark.slow
def test_the_cli_writes_a_report_with_every_metric(tiny_run, tmp_path, capsys):
    out = tmp_path / "fidelity.json"
    assert fidelity.main([str(tiny_run), "--tasks", "4", "--out", str(out)]) == 0
    import json

    report = json.loads(out.read_text())
    assert report["tasks"] == 4 and report["algorithm"] == "moseac"
    assert set(fidelity.PAPER) == {"ate_m", "dtw", "control_mae", "control_mse"}
    for key in ("ate_m", "dtw_combined_total_m", "dtw_combined_per_pair_m", "control_mae", "control_mse"):
        assert np.isfinite(report["metrics"][key]) and report["metrics"][key] >= 0
    assert "| ATE (m), all tasks pooled |" in capsys.readouterr().out
