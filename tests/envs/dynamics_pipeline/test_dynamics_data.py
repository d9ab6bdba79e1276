"""Dynamics CSVs (both formats), their errors, windows and the split."""

import dataclasses

import numpy as np
import pytest

from envs.dynamics_pipeline import dynamics_data as dd
from envs.dynamics_pipeline import robot_sim


@pytest.fixture(scope="module")
def data():
    return robot_sim.generate(600, seed=3, num_robots=4)


def test_our_format_round_trips(tmp_path, data):
    path = tmp_path / "ours.csv"
    dd.write_csv(path, data, "ours")
    back = dd.read_csv(path)
    np.testing.assert_allclose(back.inputs, data.inputs, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(back.next_pos, data.next_pos, rtol=1e-8, atol=1e-9)
    np.testing.assert_array_equal(back.segment, data.segment)
    assert open(path).readline().strip() == ",".join(dd.OUR_COLUMNS)


def test_original_format_reconstructs_heading_and_segments(tmp_path):
    quiet = dataclasses.replace(robot_sim.DEFAULT_ROBOT, position_noise=0.0, heading_noise=0.0, speed_noise=0.0)
    data = robot_sim.generate(800, seed=4, robot=quiet, num_robots=4)
    path = tmp_path / "original.csv"
    dd.write_csv(path, data, "original")
    assert open(path).readline().strip() == ",".join(dd.ORIGINAL_COLUMNS)
    back = dd.read_csv(path)
    # Episodes become segments by position continuity: the same partition of the rows.
    same_as_prev = lambda seg: seg[1:] == seg[:-1]
    np.testing.assert_array_equal(same_as_prev(back.segment), same_as_prev(data.segment))
    # The heading from each row's displacement equals the true one wherever the robot moved enough
    # and the next row tells the direction of travel (a segment's last row falls back on the command).
    moved = np.linalg.norm(data.next_pos - data.inputs[:, :2], axis=1) >= dd.MIN_MOVE_FOR_HEADING
    moved &= np.concatenate([data.segment[1:] == data.segment[:-1], [False]])
    err = np.angle(np.exp(1j * (back.inputs[moved, 3] - data.inputs[moved, 3])))
    assert moved.mean() > 0.8
    assert np.abs(err).max() < 1e-5
    np.testing.assert_allclose(back.inputs[:, [0, 1, 2, 4, 5, 6]], data.inputs[:, [0, 1, 2, 4, 5, 6]], atol=1e-8)


def _write(path, header, rows):
    path.write_text("\n".join([",".join(header)] + [",".join(str(v) for v in r) for r in rows]) + "\n")


def _good_rows(n=12):
    return [[0.01 * i, 0.0, 0.1, 0.0, 0.1, 0.2, 0.0, 0.01 * (i + 1), 0.0] for i in range(n)]


@pytest.mark.parametrize(
    "fault, line, column",
    [
        ("nan", 5, "LinearSpeed"),
        ("text", 7, "PosY"),
        ("zero_duration", 9, "ControlDuration"),
        ("negative_duration", 3, "ControlDuration"),
        ("short", 12, "NextPosY"),
    ],
)
def test_malformed_values_name_line_and_column(tmp_path, fault, line, column):
    rows = _good_rows()
    col = dd.ORIGINAL_COLUMNS.index(column)
    r = rows[line - 2]
    if fault == "nan":
        r[col] = "nan"
    elif fault == "text":
        r[col] = "abc"
    elif fault == "zero_duration":
        r[col] = 0.0
    elif fault == "negative_duration":
        r[col] = -0.1
    else:
        del r[col:]
    path = tmp_path / "bad.csv"
    _write(path, dd.ORIGINAL_COLUMNS, rows)
    with pytest.raises(dd.DataError) as info:
        dd.read_csv(path)
    assert f"line {line}" in str(info.value) and f"column {column}" in str(info.value)


def test_missing_columns_and_too_few_rows_are_named(tmp_path):
    path = tmp_path / "cols.csv"
    header = [c for c in dd.ORIGINAL_COLUMNS if c not in ("YawSpeed", "NextPosX")]
    _write(path, header, [[0.0] * len(header)] * 12)
    with pytest.raises(dd.DataError, match="lacks column.*YawSpeed, NextPosX"):
        dd.read_csv(path)
    _write(path, dd.ORIGINAL_COLUMNS, _good_rows(9))
    with pytest.raises(dd.DataError, match="9 data row.*at least 10"):
        dd.read_csv(path)
    _write(path, dd.ORIGINAL_COLUMNS, _good_rows(10))
    assert len(dd.read_csv(path)) == 10


def test_windows_hold_the_segment_history_like_the_env(data):
    w = dd.make_windows(data)
    seg = data.segment
    for i in [0, 1, 5, 9, 10, 57, 123, len(data) - 1] + list(np.flatnonzero(seg[1:] != seg[:-1])[:3] + 1):
        expected_valid = [
            i - k >= 0 and seg[i - k] == seg[i] and (seg[i - k : i + 1] == seg[i]).all() for k in range(9, -1, -1)
        ]
        np.testing.assert_array_equal(w.valid[i], expected_valid)
        for j, ok in enumerate(expected_valid):
            row = data.inputs[i - 9 + j] if ok else np.zeros(7)
            np.testing.assert_allclose(w.window[i, j], row, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(w.target[i], data.next_pos[i] - data.inputs[i, :2], atol=1e-7)
        assert w.valid[i, -1]


def test_split_is_contiguous_70_15_15(data):
    w = dd.make_windows(data)
    train, val, test = dd.split(w)
    assert (len(train), len(val), len(test)) == (420, 90, 90)
    np.testing.assert_array_equal(val.target, w.target[420:510])
    np.testing.assert_array_equal(test.window, w.window[510:])
