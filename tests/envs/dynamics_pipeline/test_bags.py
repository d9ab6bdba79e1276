"""ROS bags in: real bags (ROS 2 with sqlite3 and mcap storage, ROS 1) written with the rosbags
writer from the ground-truth robot simulator's drives, read back by the reader a user runs."""

import jax
import numpy as np
import pytest

pytest.importorskip("rosbags")

from envs.dynamics_pipeline import recording, robot_sim  # noqa: E402
from envs.dynamics_pipeline.bags import (  # noqa: E402
    DEFAULT_CMD_TOPIC,
    DEFAULT_POSE_TOPIC,
    BagWriter,
    _typestore,
    message_builders,
    read_bag,
    read_recording,
    write_messages,
)
from envs.dynamics_pipeline.bags import write_recording as write_bag  # noqa: E402
from envs.dynamics_pipeline.dynamics_data import DataError  # noqa: E402


@pytest.fixture(scope="module")
def drives():
    return robot_sim.generate_recording(240, seed=3, num_robots=3)


@pytest.fixture(scope="module")
def rows(drives):
    return recording.rows(drives)


def bag_path(tmp_path, storage, name="drive"):
    return tmp_path / (f"{name}.bag" if storage == "ros1" else name)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap", "ros1"])
@pytest.mark.parametrize("pose_type", ["Odometry", "PoseStamped"])
def test_a_recorded_drive_reads_back_as_its_rows(tmp_path, drives, rows, storage, pose_type):
    """The bag's rows are the recording's: every column, the measured speed of each interval too."""
    path = bag_path(tmp_path, storage)
    write_bag(path, drives, storage=storage, pose_type=pose_type)
    back = read_bag(path)
    assert len(back) == len(rows) == 240
    np.testing.assert_allclose(back.inputs, rows.inputs, atol=1e-6)
    np.testing.assert_allclose(back.next_pos, rows.next_pos, atol=1e-9)
    np.testing.assert_array_equal(back.segment, rows.segment)  # one drive per simulated episode, in order
    assert (back.inputs[np.r_[True, np.diff(back.segment) != 0], 2] == 0).all()  # each from rest
    np.testing.assert_allclose(read_recording(path).poses[:, :4], drives.poses[:, :4], atol=1e-9)


@pytest.mark.parametrize("storage", ["sqlite3", "ros1"])
def test_ackermann_commands_read_as_the_same_rows_as_twists(tmp_path, drives, rows, storage):
    """Catches speed and steering swapped (or not read) for an AckermannDriveStamped command topic:
    its float32 speed and steering_angle are the rows' V_target and steering."""
    twist, ackermann = bag_path(tmp_path, storage, "twist"), bag_path(tmp_path, storage, "ackermann")
    write_bag(twist, drives, storage=storage)
    write_bag(ackermann, drives, storage=storage, cmd_type="AckermannDriveStamped")
    a, b = read_bag(twist), read_bag(ackermann)
    assert len(a) == len(b) == len(rows)
    np.testing.assert_allclose(b.inputs[:, 5:7], rows.inputs[:, 5:7].astype(np.float32), atol=1e-7)
    np.testing.assert_allclose(b.inputs[:, [0, 1, 2, 3, 4]], a.inputs[:, [0, 1, 2, 3, 4]], atol=1e-12)


def test_a_missing_topic_is_named_with_what_the_bag_has(tmp_path, drives, rows):
    path = bag_path(tmp_path, "sqlite3")
    write_bag(path, drives, cmd_topic="/limo/cmd")
    with pytest.raises(DataError, match=f"no command topic {DEFAULT_CMD_TOPIC}; the bag has: .*/limo/cmd"):
        read_bag(path)
    assert len(read_bag(path, cmd_topic="/limo/cmd")) == len(rows)  # the flag names it


def test_a_topic_of_another_type_is_refused(tmp_path):
    types = _typestore().types
    text = types["std_msgs/msg/String"](data="forward")
    pose = types["geometry_msgs/msg/PoseStamped"]
    path = bag_path(tmp_path, "mcap")
    write_messages(path, "mcap", {DEFAULT_CMD_TOPIC: "std_msgs/msg/String", DEFAULT_POSE_TOPIC: pose.__msgtype__},
                   [(10**9, DEFAULT_CMD_TOPIC, text)])  # fmt: skip
    with pytest.raises(DataError, match=f"topic {DEFAULT_CMD_TOPIC} carries std_msgs/msg/String"):
        read_bag(path)


def test_a_live_recorder_warmed_up_holds_only_the_messages_it_wrote(tmp_path):
    """The node warms the serializers before the first pose; the warm-up message is not in the bag."""
    pose, command, pose_type, cmd_type = message_builders()
    path = bag_path(tmp_path, "sqlite3")
    with BagWriter(path, "sqlite3", {DEFAULT_POSE_TOPIC: pose_type, DEFAULT_CMD_TOPIC: cmd_type}) as writer:
        writer.warm_up(DEFAULT_POSE_TOPIC, pose(0, 9.0, 9.0, 0.0, 0.0))
        writer.warm_up(DEFAULT_CMD_TOPIC, command(0, 9.0, 0.0))
        for k in range(1, 4):
            writer.write(k * 10**8, DEFAULT_POSE_TOPIC, pose(k * 10**8, 0.1 * k, 0.0, 0.0, 0.0))
            writer.write(k * 10**8 + 1, DEFAULT_CMD_TOPIC, command(k * 10**8 + 1, 0.5, 0.0))
    back = read_recording(path)
    np.testing.assert_allclose(back.poses[:, 1], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(back.commands[:, 1], [0.5, 0.5, 0.5])


def test_stamps_that_go_backwards_are_refused(tmp_path):
    """The bag delivers messages in the order they were recorded; a header stamp that goes back
    (a tracker restarted, a clock reset) must not be read as a negative interval."""
    t = _typestore().types

    def pose(stamp_s):
        header = t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp_s, nanosec=0), frame_id="map"
        )
        point, quat = (
            t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        return t["geometry_msgs/msg/PoseStamped"](
            header=header, pose=t["geometry_msgs/msg/Pose"](position=point, orientation=quat)
        )

    zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    cmd = t["geometry_msgs/msg/Twist"](linear=zero, angular=zero)
    messages = [(k * 10**8 + 1, DEFAULT_POSE_TOPIC, pose(s)) for k, s in enumerate((10, 11, 12, 5, 13))]
    messages += [(k * 10**8 + 2, DEFAULT_CMD_TOPIC, cmd) for k in range(5)]
    path = bag_path(tmp_path, "sqlite3")
    topics = {DEFAULT_POSE_TOPIC: "geometry_msgs/msg/PoseStamped", DEFAULT_CMD_TOPIC: "geometry_msgs/msg/Twist"}
    write_messages(path, "sqlite3", topics, sorted(messages, key=lambda m: m[0]))
    with pytest.raises(
        DataError, match=f"topic {DEFAULT_POSE_TOPIC}: message 3 is stamped 5.000000 s, before message 2"
    ):
        read_bag(path)


def test_a_command_without_a_pose_near_it_is_refused(tmp_path, drives):
    path = bag_path(tmp_path, "sqlite3")
    write_bag(path, drives)
    with pytest.raises(DataError, match=f"topic {DEFAULT_POSE_TOPIC}: no pose within"):
        read_bag(path, max_pose_age=-1.0)  # nothing is close enough


def _without_poses_just_before(drive, times, window=0.07):
    """The drive with the tracker silent for `window` s up to (not at) each of `times`."""
    ahead = times[None, :] - drive.poses[:, 0, None]
    silent = np.any((ahead > 0) & (ahead <= window), axis=1) | np.isin(drive.poses[:, 0], times)
    return recording.Recording(drive.poses[~silent], drive.commands)


def test_a_pose_dropped_now_and_then_leaves_out_its_intervals_and_the_next_with_a_warning(drives, rows):
    """The tracker silent for the 0.07 s up to command c's time: the intervals ending and starting
    there lack a pose (0.05 s), and the one after them would measure its V across the gap. Every
    other row is the full recording's, bit for bit, and the drive's history breaks at the gap."""
    dt = np.diff(drives.commands[:, 0])
    full_kept = np.flatnonzero((dt > 0) & (dt <= 1.0))
    # an interval inside a drive, held long enough that the silence ends within c - 1 and c
    c = next(int(k) for k in full_kept[20:] if {k - 1, k + 1} <= set(full_kept.tolist()) and dt[k - 1] > 0.1)
    gapped = _without_poses_just_before(drives, drives.commands[c : c + 1, 0])
    named = f"before the end of command {c - 1} .*; 2 of {len(full_kept)} "
    with pytest.warns(recording.MissingPoseWarning, match=named):
        left = recording.rows(gapped)
    dropped = np.isin(full_kept, [c - 1, c, c + 1])
    np.testing.assert_array_equal(left.inputs, rows.inputs[~dropped])
    np.testing.assert_array_equal(left.next_pos, rows.next_pos[~dropped])
    assert len(np.unique(left.segment)) == len(np.unique(rows.segment)) + 1


def test_a_recording_where_more_than_the_allowed_share_lacks_poses_is_refused(drives):
    gapped = _without_poses_just_before(drives, drives.commands[::10, 0])  # about 20 % of the intervals
    with pytest.raises(DataError, match=r"no pose within 0.05 s .* \(at most 2% may\)"):
        recording.rows(gapped)
    with pytest.warns(recording.MissingPoseWarning):
        allowed = recording.rows(gapped, max_missing_fraction=0.5)
    assert len(allowed.inputs) < len(recording.rows(drives).inputs) - 24


def test_a_file_that_is_not_a_bag_is_refused(tmp_path):
    path = tmp_path / "notes.bag"
    path.write_text("not a bag")
    with pytest.raises(DataError, match="not a readable ROS bag"):
        read_bag(path)


def test_the_dynamics_command_evaluates_a_model_on_a_bag(tmp_path, drives, capsys):
    import json

    from train import dynamics

    path = bag_path(tmp_path, "mcap")
    write_bag(path, drives, storage="mcap", pose_type="Odometry")
    dynamics.main(["evaluate", "--model", "mlp", "--data", str(path), "--split", "all"])
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["windows"] > 0 and 0 < report["model_rmse_mm"] < report["nominal_rmse_mm"]


def test_the_dynamics_command_reads_the_topics_its_flags_name_and_refuses_others_in_words(tmp_path, drives, capsys):
    import json

    from train import dynamics

    path = bag_path(tmp_path, "sqlite3")
    write_bag(path, drives, pose_topic="/mocap/limo", cmd_topic="/limo/cmd")
    flags = ["evaluate", "--model", "mlp", "--data", str(path), "--split", "all"]
    assert dynamics.main(flags) == 2  # the default topics are not in this bag: refused, no traceback
    assert f"no pose topic {DEFAULT_POSE_TOPIC}; the bag has" in capsys.readouterr().err
    assert dynamics.main([*flags, "--pose-topic", "/mocap/limo", "--cmd-topic", "/limo/cmd"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["windows"] > 0


def test_a_drive_recorded_as_a_bag_replays_through_the_controller_to_the_same_commands(tmp_path):
    """The robot workflow's step 4 -> 5 with no conversion: a controller drives (a bicycle model
    stands in for the robot, tracked at 100 Hz), the drive is written as a bag, and the bag's poses,
    replayed through a fresh controller, give back every recorded command and hold."""
    from envs.limo.kinematics import WHEELBASE_M
    from vtsrl.controller import Controller

    def policy(obs):  # a smooth function of the pose and speed, so a misread one changes the command
        o = np.asarray(obs, np.float64)[0]
        return np.array([[0.1 + 0.3 * abs(np.sin(2 * o[0])), 0.3 + 0.1 * np.cos(o[5] * np.pi) + 0.2 * o[4],
                          0.4 * np.sin(3 * o[1])]])  # fmt: skip

    def controller():
        return Controller(policy, goal=(1.2, 1.2), d_min=0.02, d_max=0.5, max_pose_age=0.2)

    driver, t, pose = controller(), 0.0, np.array([-0.2, -0.5, 0.05])
    poses, commands = [(t, *pose, np.nan)], []
    driver.on_pose(t, *pose)
    for _ in range(12):
        decision = driver.decide(t)
        assert not decision.stop, decision.reason
        commands.append((t, decision.v, decision.steering))
        pieces = int(np.ceil(decision.hold / 0.01))
        for _ in range(pieces):
            h = decision.hold / pieces
            pose = pose + [decision.v * np.cos(pose[2]) * h, decision.v * np.sin(pose[2]) * h,
                           decision.v / WHEELBASE_M * np.tan(decision.steering) * h]  # fmt: skip
            t += h
            poses.append((t, *pose, np.nan))
            driver.on_pose(t, *pose)
    commands.append((t, 0.0, 0.0))
    path = bag_path(tmp_path, "mcap")
    write_bag(path, recording.Recording(poses, commands), storage="mcap")

    replay, back = controller(), read_recording(path)
    assert len(read_bag(path)) == 12
    for k, (t, v_cmd, steering) in enumerate(back.commands[:-1]):
        for p in back.poses[
            (back.poses[:, 0] <= t + 1e-9) & (back.poses[:, 0] > (back.commands[k - 1, 0] if k else -1))
        ]:
            replay.on_pose(*p[:4])
        decision = replay.decide(t)
        np.testing.assert_allclose(
            [decision.v, decision.steering], [v_cmd, steering], atol=1e-6, err_msg=f"command {k}"
        )
        assert decision.hold == pytest.approx(back.commands[k + 1, 0] - t, abs=1e-8), f"hold {k}"


@pytest.mark.parametrize("fmt, name", [("ros2", "drive"), ("ros1", "drive.bag")])
def test_generate_writes_the_simulators_drive_as_a_bag_the_reader_takes(tmp_path, fmt, name):
    """`python -m train dynamics generate --format ros2|mcap|ros1`: the first of the README's robot
    steps without a robot. The bag reads back as the simulator's rows (the carried columns exactly)."""
    from train import dynamics

    out = tmp_path / name
    dynamics.main(["generate", "--rows", "60", "--seed", "5", "--format", fmt, "--out", str(out)])
    expected = robot_sim.generate(60, 5, dynamics.ROBOTS["default"])
    got = read_bag(out)
    assert len(got) == len(expected) == 60
    np.testing.assert_allclose(got.inputs, expected.inputs, atol=1e-6)
    np.testing.assert_allclose(got.next_pos, expected.next_pos, atol=1e-6)


@pytest.mark.slow
def test_a_model_is_fit_on_one_bag_and_fine_tuned_on_another_by_the_commands_a_user_runs(tmp_path, capsys):
    """Steps 2 and 5 of the robot workflow on real files: a ROS 1 bag of the robot as it was, an
    mcap bag of it changed (the shifted robot), each read by the reader a user runs. The fitted and
    the fine-tuned models are files the env loads (train --dynamics), and neither command replaces
    an existing model."""
    import json

    from envs.limo.dynamics import make_dynamics
    from envs.limo.dynamics_models import load_variables
    from train import dynamics

    def printed():
        return json.loads(capsys.readouterr().out.strip().splitlines()[-1])

    first, second = tmp_path / "drive-1.bag", tmp_path / "drive-2"
    write_bag(first, robot_sim.generate_recording(3000, seed=3, num_robots=2), storage="ros1")
    write_bag(
        second, robot_sim.generate_recording(3000, seed=4, robot=robot_sim.SHIFTED_ROBOT, num_robots=2), storage="mcap"
    )
    model, tuned = tmp_path / "model-1", tmp_path / "model-2.msgpack"

    assert dynamics.main(["fit", "--data", str(first), "--out", str(model), "--max-epochs", "1"]) == 0
    fit = printed()
    assert fit["epochs"] == 1 and fit["test_rmse_mm"] < fit["nominal_rmse_mm"]

    flags = ["--init", str(model), "--data", str(second), "--out", str(tuned), "--max-epochs-per-stage", "1"]
    assert dynamics.main(["fine-tune", *flags]) == 0
    tuned_figures = printed()
    # on the changed robot's held-out rows the fine-tuned model beats the model it started from
    assert tuned_figures["test_rmse_mm"] < tuned_figures["test_rmse_mm_before"]

    fitted, fine_tuned = load_variables(model), load_variables(tuned)
    assert jax.tree.structure(fitted) == jax.tree.structure(fine_tuned)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(fitted), jax.tree.leaves(fine_tuned)))
    assert type(make_dynamics(str(tuned))).__name__ == type(make_dynamics("transformer")).__name__

    written = tuned.read_bytes()
    assert dynamics.main(["fine-tune", *flags]) == 2  # the same command again: refused, nothing replaced
    assert "already exists" in capsys.readouterr().err and tuned.read_bytes() == written
