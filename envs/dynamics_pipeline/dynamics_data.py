"""Recorded dynamics data: CSV reading and writing, 10-step windows, the 70/15/15 split.

Two CSV formats, told apart by their header:
- the original's: PosX, PosY, LinearSpeed, AngularSpeed, ControlDuration, LineSpeed, YawSpeed,
  NextPosX, NextPosY. It has no heading; we reconstruct the heading at the start of each row by
  inverting the Ackermann step on that row's own displacement (the chord of an arc of curvature
  tan(delta) / L points along the mean heading: `reconstruct_heading`). Where the robot moved less than
  `MIN_MOVE_FOR_HEADING` the direction is noise, so the previous row's end heading is carried.
  Rows continue one another when a row's PosX/PosY is within `CONTINUITY_TOL` of the previous row's
  NextPosX/NextPosY (the original records the same OptiTrack reading as both).
- ours: the same columns plus Heading (rad) and Episode (an integer; a new value starts a new
  history).
Model inputs are (X, Y, V, theta, dt, V_target, delta) = (PosX, PosY, LinearSpeed, Heading,
ControlDuration, LineSpeed, YawSpeed); YawSpeed is read as the steering command delta, as the
paper's model does.
"""

import csv
import math

import numpy as np
from flax import struct

from envs.limo.dynamics import HISTORY_LEN
from envs.limo.kinematics import WHEELBASE_M

ORIGINAL_COLUMNS = (
    "PosX",
    "PosY",
    "LinearSpeed",
    "AngularSpeed",
    "ControlDuration",
    "LineSpeed",
    "YawSpeed",
    "NextPosX",
    "NextPosY",
)
OUR_COLUMNS = ORIGINAL_COLUMNS + ("Heading", "Episode")
CONTINUITY_TOL = 0.005  # m
MIN_MOVE_FOR_HEADING = 0.002  # m


class DataError(ValueError):
    """A malformed dynamics CSV; the message names the file, row and column."""


@struct.dataclass
class DynamicsData:
    """N recorded steps, in time order. Host-side NumPy (float64: positions differ by millimetres)."""

    inputs: np.ndarray  # (N, 7): X, Y, V, theta, dt, V_target, delta
    next_pos: np.ndarray  # (N, 2): position after the step
    yaw_rate: np.ndarray  # (N,): the recorded AngularSpeed (not a model input)
    segment: np.ndarray  # (N,) int: rows of one segment continue one another

    def __len__(self):
        return len(self.inputs)

    def take(self, start: int, stop: int) -> "DynamicsData":
        return DynamicsData(
            self.inputs[start:stop], self.next_pos[start:stop], self.yaw_rate[start:stop], self.segment[start:stop]
        )


def concatenate(parts) -> DynamicsData:
    """Recordings pooled in the order given, each segment its own history."""
    parts = list(parts)
    offsets = np.cumsum([0] + [int(p.segment.max()) + 1 if len(p) else 0 for p in parts[:-1]])
    return DynamicsData(
        inputs=np.concatenate([p.inputs for p in parts]),
        next_pos=np.concatenate([p.next_pos for p in parts]),
        yaw_rate=np.concatenate([p.yaw_rate for p in parts]),
        segment=np.concatenate([p.segment + o for p, o in zip(parts, offsets)]),
    )


def write_csv(path, data: DynamicsData, fmt: str = "ours") -> None:
    if fmt not in ("ours", "original"):
        raise ValueError(f"fmt={fmt!r}; allowed: 'ours', 'original'")
    x = data.inputs
    table = [
        x[:, 0],
        x[:, 1],
        x[:, 2],
        data.yaw_rate,
        x[:, 4],
        x[:, 5],
        x[:, 6],
        data.next_pos[:, 0],
        data.next_pos[:, 1],
    ]
    columns = ORIGINAL_COLUMNS
    if fmt == "ours":
        table += [x[:, 3], data.segment]
        columns = OUR_COLUMNS
    fmts = ["%.9g"] * 9 + (["%.9g", "%d"] if fmt == "ours" else [])
    np.savetxt(path, np.stack(table, axis=1), delimiter=",", header=",".join(columns), comments="", fmt=fmts)


def read_csv(path) -> DynamicsData:
    """Either format; raises DataError naming the row (file line) and column of the first fault."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise DataError(f"{path}: empty file; expected a header with columns {', '.join(ORIGINAL_COLUMNS)}")
        header = [h.strip() for h in header]
        missing = [c for c in ORIGINAL_COLUMNS if c not in header]
        if missing:
            raise DataError(f"{path}: line 1 (header) lacks column(s) {', '.join(missing)}; found {', '.join(header)}")
        ours = "Heading" in header
        if ours and "Episode" not in header:
            raise DataError(f"{path}: line 1 (header) has Heading but lacks column Episode")
        wanted = OUR_COLUMNS if ours else ORIGINAL_COLUMNS
        index = [header.index(c) for c in wanted]
        rows = []
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            values = []
            for col, i in zip(wanted, index):
                cell = row[i].strip() if i < len(row) else ""
                try:
                    value = float(cell)
                except ValueError:
                    raise DataError(f"{path}: line {line_no}, column {col}: {cell!r} is not a number") from None
                if not math.isfinite(value):
                    raise DataError(f"{path}: line {line_no}, column {col}: {cell!r} is not finite")
                if col == "ControlDuration" and value <= 0:
                    raise DataError(f"{path}: line {line_no}, column ControlDuration: {cell} s; durations must be > 0")
                values.append(value)
            rows.append(values)
    if len(rows) < HISTORY_LEN:
        raise DataError(
            f"{path}: {len(rows)} data row(s) (lines 2-{len(rows) + 1}); a window needs at least {HISTORY_LEN}"
        )
    table = np.asarray(rows, dtype=np.float64)
    col = {c: table[:, k] for k, c in enumerate(wanted)}
    pos = np.stack([col["PosX"], col["PosY"]], axis=1)
    next_pos = np.stack([col["NextPosX"], col["NextPosY"]], axis=1)
    if ours:
        heading, segment = col["Heading"], col["Episode"].astype(np.int64)
    else:
        segment = segments_by_continuity(pos, next_pos)
        heading = reconstruct_heading(
            pos, next_pos, col["LinearSpeed"], col["LineSpeed"], col["ControlDuration"], col["YawSpeed"], segment
        )
    inputs = np.stack(
        [
            col["PosX"],
            col["PosY"],
            col["LinearSpeed"],
            heading,
            col["ControlDuration"],
            col["LineSpeed"],
            col["YawSpeed"],
        ],
        axis=1,
    )
    return DynamicsData(inputs=inputs, next_pos=next_pos, yaw_rate=col["AngularSpeed"], segment=segment)


def segments_by_continuity(pos, next_pos, tol: float = CONTINUITY_TOL) -> np.ndarray:
    jump = np.linalg.norm(pos[1:] - next_pos[:-1], axis=1) > tol
    return np.concatenate([[0], np.cumsum(jump)]).astype(np.int64)


def reconstruct_heading(pos, next_pos, speed, v_target, dt, delta, segment) -> np.ndarray:
    """Start heading of each row from its displacement: the row's path is an arc of curvature
    tan(delta) / L, whose chord points along the mean heading, so the start heading is the chord's
    direction less half the turn, 2 arcsin(chord * curvature / 2) (the branch of turns up to a half
    circle; a longer turn in one row cannot be told from its displacement alone)."""
    d = next_pos - pos
    dist = np.linalg.norm(d, axis=1)
    # Reversing, travel points opposite the heading. Whether the robot reversed is the sign of its
    # speed over the step (the next row's LinearSpeed): the motor lags, so the command's sign can
    # differ. The last row of a segment has no next row and falls back on the command.
    v_after = np.concatenate([speed[1:], [0.0]])
    same_segment = np.concatenate([segment[1:] == segment[:-1], [False]])
    sign = np.where(same_segment & (v_after != 0), np.sign(v_after), np.where(v_target < 0, -1.0, 1.0))
    chord_direction = np.arctan2(sign * d[:, 1], sign * d[:, 0])
    curvature = np.tan(delta) / WHEELBASE_M
    turn = sign * 2.0 * np.arcsin(np.clip(0.5 * dist * curvature, -1.0, 1.0))
    theta = chord_direction - 0.5 * turn
    theta_end = theta + turn
    out = np.zeros(len(pos))
    carried = 0.0
    for i in range(len(pos)):  # a carry from row to row: a short host loop, once per file
        if i > 0 and segment[i] != segment[i - 1]:
            carried = 0.0
        out[i] = theta[i] if dist[i] >= MIN_MOVE_FOR_HEADING else carried
        carried = theta_end[i] if dist[i] >= MIN_MOVE_FOR_HEADING else carried
    return np.mod(out + math.pi, 2.0 * math.pi) - math.pi


@struct.dataclass
class Windows:
    """Model-ready samples, one per row: its 10-step window and the displacement it produced."""

    window: np.ndarray  # (N, 10, 7) float32, oldest first, zero rows where not valid
    valid: np.ndarray  # (N, 10) bool
    target: np.ndarray  # (N, 2) float32: next position - position of the window's last row

    def __len__(self):
        return len(self.window)

    def take(self, idx) -> "Windows":
        return Windows(self.window[idx], self.valid[idx], self.target[idx])


def make_windows(data: DynamicsData, history: int = HISTORY_LEN) -> Windows:
    """Row i's window holds rows i-9..i of its segment, as the env's history does (zeros before a reset).

    The target is the displacement, computed in float64 here so that float32 keeps its millimetres.
    """
    n = len(data)
    seg = data.segment
    change = np.concatenate([[True], seg[1:] != seg[:-1]])
    starts = np.flatnonzero(change)
    seg_start = starts[np.cumsum(change) - 1]
    idx = np.arange(n)[:, None] - np.arange(history - 1, -1, -1)[None, :]  # (N, 10), oldest first
    valid = idx >= seg_start[:, None]
    window = np.where(valid[..., None], data.inputs[np.clip(idx, 0, None)], 0.0)
    target = data.next_pos - data.inputs[:, :2]
    return Windows(window.astype(np.float32), valid, target.astype(np.float32))


def split(windows: Windows, fractions=(0.7, 0.15, 0.15)) -> tuple[Windows, Windows, Windows]:
    """Contiguous 70/15/15 split in time order.

    Not random: neighbouring windows share 9 rows, so a random split would put near-copies of the
    test samples into training. A window near a boundary may read the previous split's rows as
    history (inputs only; no target crosses).
    """
    n = len(windows)
    a = int(round(fractions[0] * n))
    b = int(round((fractions[0] + fractions[1]) * n))
    return windows.take(slice(0, a)), windows.take(slice(a, b)), windows.take(slice(b, n))
