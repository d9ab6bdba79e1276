"""Property-based fuzzing of what a user feeds in: every reader either returns something sound or
raises its own error naming what is wrong; never another exception from deep inside, and never
data that holds NaN or inf."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.dynamics_pipeline.dynamics_data import OUR_COLUMNS, DataError, read_csv
from vtsrl.config import SWEEPABLE, Config, config_from_dict
from vtsrl.sweep import Sweep

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-10, 10).map(lambda v: f"{v:.6g}"),
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1e400", "-1e400", "1e308", "abc", "0x10", "1,5", "--1", "0"]),
    st.integers(-(10**30), 10**30).map(str),
)


@st.composite
def csv_text(draw):
    """A header of some of the expected columns (shuffled, maybe extra ones) and rows of wild cells."""
    columns = list(draw(st.permutations(OUR_COLUMNS)))
    extra = draw(st.lists(st.sampled_from(["Extra", "t"]), max_size=2))
    columns = columns[: draw(st.integers(7, len(columns)))] + extra
    rows = draw(st.lists(st.lists(CELLS, min_size=len(columns) - 2, max_size=len(columns) + 1), max_size=14))
    sane = draw(st.booleans())  # half the cases: plausible numbers, so the reader's later stages run too
    if sane:
        rng = np.random.default_rng(draw(st.integers(0, 2**31)))
        rows = [[f"{v:.6g}" for v in rng.uniform(0.01, 1.0, len(columns))] for _ in range(draw(st.integers(0, 14)))]
        if rows and draw(st.booleans()):
            rows[draw(st.integers(0, len(rows) - 1))][draw(st.integers(0, len(columns) - 1))] = draw(CELLS)
    return "\n".join([",".join(columns)] + [",".join(r) for r in rows]) + "\n"


@FUZZ
@given(text=csv_text())
def test_the_dynamics_csv_reader_returns_finite_data_or_a_data_error(tmp_path, text):
    path = tmp_path / "drive.csv"
    path.write_text(text)
    try:
        data = read_csv(path)
    except DataError as error:
        assert str(path) in str(error)  # the message names the file (and the line and column)
        return
    arrays = (data.inputs, data.next_pos, data.yaw_rate)
    assert all(np.isfinite(a).all() for a in arrays), "the reader let a non-finite value through"
    assert len(data.inputs) == len(data.next_pos) == len(data.segment) and len(data) >= 10
    assert (data.inputs[:, 4] > 0).all()  # durations


def test_an_empty_dynamics_csv_is_a_data_error(tmp_path):
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(DataError, match="empty file"):
        read_csv(tmp_path / "empty.csv")


FIELDS = {f.name: f for f in dataclasses.fields(Config)}
VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.lists(st.integers(-5, 600), max_size=4),
)


@FUZZ
@given(field=st.sampled_from(sorted(FIELDS)), value=VALUES)
def test_a_config_field_with_any_value_is_accepted_or_refused_naming_the_field(field, value):
    """A run's config.json or a flag: a bad value is a ValueError whose message names the field."""
    try:
        config = config_from_dict({field: value})
    except (ValueError, TypeError) as error:
        assert field in str(error), f"the error for {field}={value!r} does not name the field: {error}"
        return
    # accepted: the config survives its own round trip and hashes (what checkpoints and resume rely on)
    assert config_from_dict(config.to_dict()) == config
    config.static_hash()


@FUZZ
@given(
    field=st.sampled_from(SWEEPABLE + ("hidden_sizes", "algo", "nonsense")),
    values=st.lists(st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True), st.integers()), max_size=5),
    seeds=st.lists(st.integers(-3, 10**6), max_size=4),
)
def test_a_sweep_spec_is_accepted_or_refused_with_a_message(field, values, seeds):
    try:
        sweep = Sweep(field, tuple(values), tuple(seeds))
    except ValueError as error:
        assert str(error)
        return
    assert field in SWEEPABLE and sweep.runs and all(v is None or math.isfinite(v) for v in sweep.values)


ARRAYS = st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), max_size=60),
    st.lists(st.lists(st.floats(-1e40, 1e40), min_size=49, max_size=49), max_size=3),
    st.lists(st.lists(st.integers(-10, 10), min_size=48, max_size=50), min_size=1, max_size=2),
    st.sampled_from([[], [[]], "0" * 49, [None] * 49, [[1.0] * 49, [1.0] * 48], [True] * 49, [1j] * 49]),
)


@FUZZ
@given(obs=ARRAYS)
def test_an_observation_is_a_finite_float32_batch_or_a_named_error(obs):
    from vtsrl.onnx_policy import ObservationError, check_observation

    try:
        checked = check_observation(obs)
    except ObservationError as error:
        assert str(error).startswith("obs")
        return
    assert checked.dtype == np.float32 and checked.ndim == 2 and checked.shape[1] == 49 and len(checked) >= 1
    assert np.isfinite(checked).all()


def test_an_observation_error_names_the_entry_and_its_part_of_the_layout():
    from vtsrl.onnx_policy import ObservationError, check_observation

    obs = np.zeros(49, np.float32)
    obs[12] = np.nan
    with pytest.raises(ObservationError, match=r"obs\[12\] \(lidar\) is nan"):
        check_observation(obs)
    obs = np.zeros((2, 49))
    obs[1, 4] = 1e39  # finite in float64, inf in the float32 the network reads
    with pytest.raises(ObservationError, match=r"obs row 1: obs\[4\] \(velocity\)"):
        check_observation(obs)
