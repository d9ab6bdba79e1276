"""benchmarks/bench_scaling.py: the memory line and the "largest that fits" arithmetic against
independent computations, and a --quick end-to-end run (kinematic model, one subprocess per size)."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.bench_scaling import GIB, fit_line, largest_fitting

ROOT = Path(__file__).resolve().parents[2]


def test_fit_line_matches_polyfit():
    rng = np.random.default_rng(0)
    x = np.array([16, 64, 256, 1024, 4096, 16384], np.float64)
    y = 6e8 + 1.65e5 * x + rng.normal(0, 1e6, x.shape)
    a, b, worst = fit_line(x, y)
    slope, intercept = np.polyfit(x, y, 1)
    assert a == pytest.approx(intercept, rel=1e-9) and b == pytest.approx(slope, rel=1e-9)
    assert worst == pytest.approx(np.max(np.abs(intercept + slope * x - y) / y), rel=1e-6)
    # exact points: the line itself, residual 0
    a, b, worst = fit_line([1, 2, 3], [5, 7, 9])
    assert (a, b) == pytest.approx((3.0, 2.0)) and worst == pytest.approx(0.0, abs=1e-12)


def test_largest_fitting_by_hand():
    # 500 MiB + 160 KiB per env in 24 GiB: (24 * 1024 - 500) MiB / 160 KiB = 154,086 envs
    a, b = 500 * 2**20, 160 * 1024
    assert largest_fitting(a, b, 24 * GIB) == (24 * 1024 - 500) * 1024 // 160 == 154_086
    n = largest_fitting(a, b, 24 * GIB)
    assert a + b * n <= 24 * GIB < a + b * (n + 1)
    assert largest_fitting(a, b, 24 * GIB, multiple=128) == 153_984
    assert largest_fitting(a, b, 100 * 2**20) == 0  # the intercept alone does not fit
    assert largest_fitting(a, 0.0, GIB) == -1  # flat: no limit from this line
    # a non-integer case against math.floor directly
    assert largest_fitting(10.0, 3.0, 100.0) == math.floor(90 / 3) == 30
    assert largest_fitting(10.0, 7.0, 100.0) == 12


@pytest.mark.slow
def test_quick_end_to_end(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks.bench_scaling", "--quick", "--out", str(tmp_path)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    text = (tmp_path / "scaling-quick.md").read_text()
    for heading in (
        "## (a) num_envs",
        "## (b) replay size",
        "## (c) sweep width K",
        "Largest num_envs that fits 24 GiB",
    ):
        assert heading in text
    data = json.loads((tmp_path / "scaling-quick.json").read_text())
    env_rows = sorted(data["env"], key=lambda r: r["num_envs"])
    assert len(env_rows) >= 2 and all(r["status"] == "ok" for r in env_rows)
    assert all(f"| {r['num_envs']:,} | ok |" in text for r in env_rows)
    # memory grows with num_envs, and so does the env state
    assert env_rows[-1]["peak_rss_bytes"] > env_rows[0]["peak_rss_bytes"] + 100 * 2**20
    assert env_rows[-1]["env_state_bytes"] > env_rows[0]["env_state_bytes"]
    fit = data["fits"]["env step"]
    assert fit["b_bytes_per_env"] > 0 and fit["largest_num_envs_24GiB"] > fit["largest_num_envs_12GiB"] > 0
    assert (
        data["learner"][0]["status"] == "ok" and data["learner"][0]["carry_bytes"] > data["learner"][0]["replay_bytes"]
    )
    assert data["replay"] and data["sweep"] and all(r["status"] == "ok" for r in data["sweep"])
    assert data["sweep"][0]["carry_bytes"] == data["sweep"][0]["k"] * data["sweep"][0]["carry_bytes_per_run"]
