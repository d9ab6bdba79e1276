"""How memory and time grow with num_envs, the replay size and the sweep width.

    python -m benchmarks --only scaling            # the report rows (and the files below)
    python -m benchmarks.bench_scaling [--quick]   # the same, alone

Every configuration runs in a fresh subprocess, so its peak RSS (the kernel's ru_maxrss of that
child, from os.wait4, beside the child's own /proc VmHWM) is its own, compilation included. The
config is `Config()` (MOSEAC, the bundled Transformer dynamics, `make train`'s defaults) except for
the field being varied:

  (a) num_envs, a geometric series: the env step alone (jit(vmap(env.step)), random actions, the
      env the learner builds) and one learner chunk (env step, policy, replay write, G updates,
      scheduler); peak RSS, the carry size (vtsrl.sweep.carry_bytes), seconds per env step and per
      learner iteration after compile. Peak RSS = a + b * num_envs by least squares; the largest
      num_envs that fits 24 GiB follows from the line, and the line is checked by running the env
      step near the largest num_envs that fits 12 GiB (this machine's per-process cap).
  (b) buffer_capacity (the replay size): peak RSS, carry bytes, seconds per update.
  (c) sweep width K: K psi values vmapped through vtsrl.sweep.programs (the programs run_sweep
      uses), seconds per chunk and per run-iteration.

A child whose RSS passes `cap_bytes` (12 GiB) is killed and reported as such. Speeds sit beside the
float32 matmul rate measured in the same run (benchmarks/roofline.py), before and after.
Writes scaling.md and scaling.json (--quick: scaling-quick.*) into --out DIR: by default a new
runs/scaling-<time>/ (alone) or the report's folder (python -m benchmarks); the committed
benchmarks/results/scaling.* are replaced only with --out benchmarks/results.
"""

import argparse
import dataclasses
import gc
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.roofline import Roofline
from envs.limo import LimoEnv
from vtsrl.algorithms import env_config
from vtsrl.config import Config, HParams
from vtsrl.learner import jit_chunk, make_learner
from vtsrl.replay import buffer_capacity as rounded_capacity
from vtsrl.sweep import Sweep, carry_bytes, programs, run_configs, stack, static_config

GIB = 2**30
CAP_BYTES = 12 * GIB  # per measurement process, on this shared machine
HOST_BYTES = 24 * GIB  # the question: the largest num_envs for 24 GiB of host memory
RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parents[1]
MARK = "SCALING_RESULT "
PSIS = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2)


# --- arithmetic (tested against numpy.polyfit) -------------------------------------------------------------
def fit_line(x, y) -> tuple:
    """(a, b) of y = a + b x by least squares (numpy.linalg.lstsq), and the largest |residual| / y."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    design = np.stack([np.ones_like(x), x], axis=1)
    (a, b), *_ = np.linalg.lstsq(design, y, rcond=None)
    return float(a), float(b), float(np.max(np.abs(a + b * x - y) / y))


def largest_fitting(a: float, b: float, budget: float, multiple: int = 1) -> int:
    """The largest n (a multiple of `multiple`) with a + b n <= budget; 0 if none, -1 if b <= 0 (no limit)."""
    if b <= 0:
        return -1
    n = math.floor((budget - a) / b)
    return max(0, n // multiple * multiple)


# --- the children: one measurement each -------------------------------------------------------------------
def _vm_hwm() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


def _median_seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def child_env(num_envs: int, repeats: int, dynamics: str = "default") -> dict:
    """The env step alone at num_envs, as the learner builds the env."""

    config = _config(num_envs=num_envs, buffer_capacity=max(num_envs, Config().buffer_capacity), dynamics=dynamics)
    env = LimoEnv(env_config(config))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs))

    @jax.jit
    def step(state, key):
        action = jax.random.uniform(key, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
        return jax.vmap(env.step)(state, action)

    holder = {"state": state, "i": 0}

    def once():
        holder["i"] += 1
        holder["state"] = step(holder["state"], jax.random.key(holder["i"]))
        return holder["state"]

    t = time.perf_counter()
    jax.block_until_ready(once())
    first = time.perf_counter() - t
    seconds = _median_seconds(once, repeats)
    state_bytes = sum(x.nbytes for x in jax.tree.leaves(holder["state"]))
    return {
        "num_envs": num_envs,
        "env_state_bytes": state_bytes,
        "first_call_s": first,
        "s_per_env_step": seconds,
        "env_steps_per_s": num_envs / seconds,
        "repeats": repeats,
    }


def child_learner(
    num_envs: int, buffer_capacity: int, iterations: int, repeats: int, dynamics: str = "default"
) -> dict:
    """One learner chunk of `iterations` iterations (after the warmup), default config otherwise."""

    config = _config(num_envs=num_envs, buffer_capacity=buffer_capacity, dynamics=dynamics)
    learner = make_learner(config)
    carry, replay = carry_bytes(learner, config)
    hp = HParams.from_config(config)
    state = jax.jit(learner.init)(jax.random.PRNGKey(0), hp)
    state, _ = jit_chunk(learner, learn=False, iterations=learner.warmup_iterations)(state, hp)
    chunk = jit_chunk(learner, iterations=iterations)
    holder = {"state": state}

    def once():
        holder["state"], _ = chunk(holder["state"], hp)
        return holder["state"]

    t = time.perf_counter()
    jax.block_until_ready(once())
    first = time.perf_counter() - t
    seconds = _median_seconds(once, repeats)
    g = config.updates_per_iteration
    return {
        "num_envs": num_envs,
        "buffer_capacity": rounded_capacity(buffer_capacity, num_envs),
        "carry_bytes": carry,
        "replay_bytes": replay,
        "warmup_iterations": learner.warmup_iterations,
        "first_chunk_s": first,
        "iterations": iterations,
        "repeats": repeats,
        "s_per_iteration": seconds / iterations,
        "s_per_update": seconds / (iterations * g),
        "env_steps_per_s": iterations * num_envs / seconds,
    }


def child_sweep(k: int, chunk_iterations: int, repeats: int, dynamics: str = "default") -> dict:
    """K psi values as one vmapped program (vtsrl.sweep.programs), one chunk timed after compile."""

    config = _config(chunk_iterations=chunk_iterations, total_steps=16, dynamics=dynamics)
    progs = programs(static_config(config))
    configs = run_configs(config, Sweep("psi", PSIS[:k], (0,)))
    hps = stack([HParams.from_config(c) for c in configs])
    keys = jnp.stack([jax.random.PRNGKey(c.seed) for c in configs])
    per_run, replay = carry_bytes(progs.learner, config)
    state, _ = progs.warmup(progs.init(keys, hps), hps)
    holder = {"state": state}

    def once():
        holder["state"], _ = progs.chunk(holder["state"], hps)
        return holder["state"]

    t = time.perf_counter()
    jax.block_until_ready(once())
    first = time.perf_counter() - t
    seconds = _median_seconds(once, repeats)
    return {
        "k": k,
        "carry_bytes": k * per_run,
        "carry_bytes_per_run": per_run,
        "chunk_iterations": chunk_iterations,
        "first_chunk_s": first,
        "repeats": repeats,
        "s_per_chunk": seconds,
        "s_per_run_iteration": seconds / (k * chunk_iterations),
        "env_steps_per_s": k * chunk_iterations * config.num_envs / seconds,
    }


CHILDREN = {"env": child_env, "learner": child_learner, "sweep": child_sweep}


def _config(dynamics: str, **fields):
    """The measured config: Config() at these fields. The quick check (kinematic dynamics) leaves
    out the demonstrations, whose planner drives take longer to compile than the rest of it."""

    return Config(dynamics=dynamics, **fields, **({"demo_fraction": 0.0} if dynamics == "kinematic" else {}))


def _child_main(kind: str, kwargs: str) -> None:
    result = CHILDREN[kind](**json.loads(kwargs))
    result["vm_hwm_bytes"] = _vm_hwm()  # before the roofline's arrays, whose 50 MB come after the measured peak
    gc.collect()
    result["roofline_gflops"] = _roofline_gflops(3)  # this child's matmul rate, right after its measurement
    print(MARK + json.dumps(result), flush=True)


# --- the parent --------------------------------------------------------------------------------------------
def measure(kind: str, cap_bytes: int = CAP_BYTES, timeout_s: float = 1200.0, **kwargs) -> dict:
    """Run one child; its result plus peak_rss_bytes (os.wait4's ru_maxrss), wall_s and status.

    The child inherits this process's CPU affinity (pin the parent with taskset). Its RSS is
    polled; past cap_bytes (or timeout_s) it is killed and the row says so."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        start = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-m", "benchmarks.bench_scaling", "--child", kind, json.dumps(kwargs)],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=err,
        )
        killed, polled_peak = None, 0
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            try:
                with open(f"/proc/{proc.pid}/status") as f:
                    rss = next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmRSS:"))
                polled_peak = max(polled_peak, rss)
            except (OSError, StopIteration):
                rss = 0
            if killed is None and rss > cap_bytes:
                killed = f"killed: RSS {rss / GIB:.2f} GiB > cap {cap_bytes / GIB:.0f} GiB"
                proc.kill()
            elif killed is None and time.perf_counter() - start > timeout_s:
                killed = f"killed: over {timeout_s:.0f} s"
                proc.kill()
            time.sleep(0.05)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - start
        out.seek(0)
        err.seek(0)
        lines = [line for line in out.read().splitlines() if line.startswith(MARK)]
        row = {"kind": kind, **kwargs}
        row["ru_maxrss_bytes"] = usage.ru_maxrss * 1024
        if lines and proc.returncode == 0:
            row.update(json.loads(lines[-1][len(MARK) :]), status="ok")
            row["peak_rss_bytes"] = row["vm_hwm_bytes"]  # the child's own high-water mark at the end of its measurement
        else:
            row["status"] = killed or f"failed (exit {proc.returncode}): {err.read()[-600:].strip()}"
            row["peak_rss_bytes"] = max(row["ru_maxrss_bytes"], polled_peak)
        row["wall_s"] = round(wall, 1)
    print(
        f"[scaling] {kind} {kwargs}: {row['status']}, peak RSS {row['peak_rss_bytes'] / GIB:.3f} GiB, "
        f"{row['wall_s']} s",
        file=sys.stderr,
        flush=True,
    )
    return row


def _roofline_gflops(repeats: int = 5) -> float:
    return Roofline().gflops(repeats)


@dataclasses.dataclass
class Plan:
    env_sizes: tuple
    learner_sizes: tuple
    replay_sizes: tuple
    widths: tuple
    env_repeats: int
    learner_steps: int  # iterations per timed chunk = clip(learner_steps // num_envs, 2, 20)
    learner_repeats: int
    sweep_chunk_iterations: int
    check: bool
    grow_while_s: float  # keep growing num_envs (x4) while the predicted env step stays under this
    dynamics: str = "default"  # the bundled Transformer; --quick: kinematic (compiles in seconds)


# --quick checks the machinery in about a minute on one core: the kinematic model (the Transformer
# env and learner take 20-30 s each to start and compile), few sizes.
QUICK = Plan(
    env_sizes=(16, 8192),
    learner_sizes=(16,),
    replay_sizes=(100_000,),
    widths=(2,),
    env_repeats=2,
    learner_steps=32,
    learner_repeats=1,
    sweep_chunk_iterations=2,
    check=False,
    grow_while_s=0.0,
    dynamics="kinematic",
)
# Up to 16,384 envs, then x4 while the line predicts < 80 % of the cap and a step < grow_while_s.
FULL = Plan(
    env_sizes=(16, 64, 256, 1024, 4096, 16384),
    learner_sizes=(16, 64, 256, 1024, 4096, 16384),
    replay_sizes=(10_000, 100_000, 1_000_000, 4_000_000),
    widths=(1, 2, 4, 8),
    env_repeats=3,
    learner_steps=40_960,
    learner_repeats=3,
    sweep_chunk_iterations=10,
    check=True,
    grow_while_s=40.0,
)


def _ok(rows):
    return [r for r in rows if r["status"] == "ok"]


def _learner_iterations(plan, num_envs: int) -> int:
    return int(np.clip(plan.learner_steps // num_envs, 2, 20))


def _measure_env_sizes(plan, cap_bytes: int) -> list:
    """(a) the env step over num_envs, growing past the plan while it fits and stays fast."""
    env_rows = []
    sizes = list(plan.env_sizes)
    while sizes:
        n = sizes.pop(0)
        env_rows.append(measure("env", cap_bytes, num_envs=n, repeats=plan.env_repeats, dynamics=plan.dynamics))
        ok = _ok(env_rows)
        if not sizes and len(ok) >= 3 and plan.grow_while_s > 0:
            a, b, _ = fit_line([r["num_envs"] for r in ok], [r["peak_rss_bytes"] for r in ok])
            nxt = ok[-1]["num_envs"] * 4
            if (
                a + b * nxt < 0.8 * cap_bytes
                and ok[-1]["s_per_env_step"] * 4 < plan.grow_while_s
                and env_rows[-1]["status"] == "ok"
            ):
                sizes.append(nxt)
    return env_rows


def _measure_learner_sizes(plan, cap_bytes: int, default: Config) -> list:
    """(a) one learner chunk over num_envs, at the default replay size."""
    return [
        measure(
            "learner",
            cap_bytes,
            num_envs=n,
            buffer_capacity=default.buffer_capacity,
            iterations=_learner_iterations(plan, n),
            repeats=plan.learner_repeats,
            dynamics=plan.dynamics,
        )
        for n in plan.learner_sizes
        if n <= default.buffer_capacity  # Config requires buffer_capacity >= num_envs
    ]


def _num_envs_fits(env_rows: list, learner_rows: list, cap_bytes: int) -> dict:
    """Peak memory as a line in num_envs, for the env step and the learner, and what fits."""
    fits = {}
    for name, rows in (("env step", env_rows), ("learner", learner_rows)):
        ok = _ok(rows)
        if len(ok) >= 2:
            a, b, worst = fit_line([r["num_envs"] for r in ok], [r["peak_rss_bytes"] for r in ok])
            fits[name] = {
                "a_bytes": a,
                "b_bytes_per_env": b,
                "max_rel_residual": worst,
                "points": [r["num_envs"] for r in ok],
                "largest_num_envs_24GiB": largest_fitting(a, b, HOST_BYTES),
                "largest_num_envs_12GiB": largest_fitting(a, b, cap_bytes),
            }
    return fits


def _memory_check(plan, cap_bytes: int, fit, env_rows: list):
    """The env step near the largest num_envs that fits the cap, against the line; its row is
    appended to env_rows. None when the plan has no check or the line predicts nothing larger."""
    if not (plan.check and fit and fit["largest_num_envs_12GiB"] > 0):
        return None
    biggest = max(_ok(env_rows), key=lambda r: r["num_envs"])
    n = int(0.9 * fit["largest_num_envs_12GiB"]) // 128 * 128  # 90 %: room for the fit's error
    predicted_step_s = biggest["s_per_env_step"] * n / biggest["num_envs"]
    if n <= biggest["num_envs"]:
        return None
    row = measure(
        "env",
        cap_bytes,
        timeout_s=max(600.0, 6 * predicted_step_s),
        num_envs=n,
        repeats=1,
        dynamics=plan.dynamics,
    )
    predicted = fit["a_bytes"] + fit["b_bytes_per_env"] * n
    check = {"num_envs": n, "predicted_bytes": predicted, "row": row, "predicted_step_s": predicted_step_s}
    check["status"] = row["status"]
    if row["status"] == "ok":
        check["measured_bytes"] = row["peak_rss_bytes"]
        check["rel_error"] = (row["peak_rss_bytes"] - predicted) / predicted
    env_rows.append(row)
    return check


def _measure_replay_sizes(plan, cap_bytes: int, default: Config, learner_rows: list) -> tuple:
    """(b) the learner over buffer_capacity at the default num_envs -> (rows, fit or None)."""
    replay_rows = []
    for capacity in plan.replay_sizes:
        same = [r for r in learner_rows if r["num_envs"] == default.num_envs and r["buffer_capacity"] == capacity]
        replay_rows.append(
            same[0]
            if same
            # the default-config learner row is this row: not run twice
            else measure(
                "learner",
                cap_bytes,
                num_envs=default.num_envs,
                buffer_capacity=capacity,
                iterations=_learner_iterations(plan, default.num_envs),
                repeats=plan.learner_repeats,
                dynamics=plan.dynamics,
            )
        )
    ok = _ok(replay_rows)
    if len(ok) < 2:
        return replay_rows, None
    a, b, worst = fit_line([r["buffer_capacity"] for r in ok], [r["peak_rss_bytes"] for r in ok])
    times = [r["s_per_update"] for r in ok]
    fit = {
        "a_bytes": a,
        "b_bytes_per_row": b,
        "max_rel_residual": worst,
        "points": [r["buffer_capacity"] for r in ok],
        "s_per_update_max_over_min": max(times) / min(times),
    }
    return replay_rows, fit


def _measure_sweep_widths(plan, cap_bytes: int) -> tuple:
    """(c) a sweep's chunk over its width K -> (rows, fit or None)."""
    sweep_rows = [
        measure(
            "sweep",
            cap_bytes,
            k=k,
            chunk_iterations=plan.sweep_chunk_iterations,
            repeats=plan.learner_repeats,
            dynamics=plan.dynamics,
        )
        for k in plan.widths
    ]
    ok = _ok(sweep_rows)
    if len(ok) < 2:
        return sweep_rows, None
    a, b, worst = fit_line([r["k"] for r in ok], [r["peak_rss_bytes"] for r in ok])
    return sweep_rows, {"a_bytes": a, "b_bytes_per_run": b, "max_rel_residual": worst, "points": [r["k"] for r in ok]}


def bench_scaling(quick: bool = False, out: Path | None = None, cap_bytes: int = CAP_BYTES) -> dict:
    """Runs the plan; returns {"rows": report rows, "fits": ..., "check": ..., ...}; writes scaling.md/json into
    `out` if given."""

    plan = QUICK if quick else FULL
    started = time.perf_counter()
    roofline_start = _roofline_gflops()
    default = Config()
    env_rows = _measure_env_sizes(plan, cap_bytes)
    learner_rows = _measure_learner_sizes(plan, cap_bytes, default)
    fits = _num_envs_fits(env_rows, learner_rows, cap_bytes)
    check = _memory_check(plan, cap_bytes, fits.get("env step"), env_rows)
    replay_rows, fits["replay"] = _measure_replay_sizes(plan, cap_bytes, default, learner_rows)
    sweep_rows, fits["sweep"] = _measure_sweep_widths(plan, cap_bytes)
    fits = {name: fit for name, fit in fits.items() if fit is not None}
    roofline_end = _roofline_gflops()
    roofline = (roofline_start + roofline_end) / 2
    result = {
        "quick": quick,
        "dynamics": plan.dynamics,
        "cap_bytes": cap_bytes,
        "host_bytes": HOST_BYTES,
        "roofline_gflops_start": roofline_start,
        "roofline_gflops_end": roofline_end,
        "env": env_rows,
        "learner": learner_rows,
        "replay": replay_rows,
        "sweep": sweep_rows,
        "fits": fits,
        "check": check,
        "seconds": round(time.perf_counter() - started, 1),
        "load_average_end": [round(x, 2) for x in os.getloadavg()],
        "affinity": sorted(os.sched_getaffinity(0)),
    }
    result["rows"] = report_rows(result, roofline)
    if out is not None:
        write(result, Path(out))
    return result


def _mib(n):
    return n / 2**20


def _measured_row(r: dict, fields, ratio_name: str, rate) -> dict:
    """A report row: status and peak memory always; when the child ran, `fields(r)`, its roofline
    and `rate(r)` per GFLOP/s of that roofline, as `ratio_name`."""
    row = {"status": r["status"], "peak_rss_mib": _mib(r["peak_rss_bytes"])}
    if r["status"] == "ok":
        row.update(fields(r), roofline_gflops=r["roofline_gflops"], **{ratio_name: rate(r) / r["roofline_gflops"]})
    return row


def report_rows(result: dict, roofline: float) -> dict:
    """{row: {column: scalar}} for benchmarks/__main__.py's tables."""
    rows = {
        "matmul roofline (scaling run)": {
            "gflops_start": result["roofline_gflops_start"],
            "gflops_end": result["roofline_gflops_end"],
        }
    }
    env_rate = lambda r: r["env_steps_per_s"]
    for r in result["env"]:
        rows[f"env step, {r['num_envs']} envs"] = _measured_row(
            r,
            lambda r: dict(
                env_state_mib=_mib(r["env_state_bytes"]),
                s_per_env_step=r["s_per_env_step"],
                env_steps_per_s=r["env_steps_per_s"],
            ),
            "steps_per_s_per_roofline_gflops",
            env_rate,
        )
    for r in result["learner"]:
        rows[f"learner, {r['num_envs']} envs"] = _measured_row(
            r,
            lambda r: dict(
                carry_mib=_mib(r["carry_bytes"]),
                replay_rows=r["buffer_capacity"],
                s_per_iteration=r["s_per_iteration"],
                env_steps_per_s=r["env_steps_per_s"],
            ),
            "steps_per_s_per_roofline_gflops",
            env_rate,
        )
    for r in result["replay"]:
        rows[f"replay {r['buffer_capacity']:,} rows"] = _measured_row(
            r,
            lambda r: dict(
                carry_mib=_mib(r["carry_bytes"]), replay_mib=_mib(r["replay_bytes"]), s_per_update=r["s_per_update"]
            ),
            "updates_per_s_per_roofline_gflops",
            lambda r: 1 / r["s_per_update"],
        )
    for r in result["sweep"]:
        rows[f"sweep K={r['k']}"] = _measured_row(
            r,
            lambda r: dict(
                carry_mib=_mib(r["carry_bytes"]),
                s_per_chunk=r["s_per_chunk"],
                s_per_run_iteration=r["s_per_run_iteration"],
                env_steps_per_s=r["env_steps_per_s"],
            ),
            "steps_per_s_per_roofline_gflops",
            env_rate,
        )
    for name, fit in result["fits"].items():
        rows[f"fit: peak RSS vs {name}"] = {k: v for k, v in fit.items() if not isinstance(v, list)}
    if result["check"]:
        c = result["check"]
        rows["check: env step near the 12 GiB limit"] = {
            "num_envs": c["num_envs"],
            "predicted_mib": _mib(c["predicted_bytes"]),
            "status": c["status"],
            **({"measured_mib": _mib(c["measured_bytes"]), "rel_error": c["rel_error"]} if "rel_error" in c else {}),
        }
    return rows


def _table(header: list, lines: list) -> list:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join(cells) + " |" for cells in lines
    ]


def _fmt(x, digits=3):
    if isinstance(x, str):
        return x
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def _header_lines(result: dict) -> list:
    """The title and how the figures were measured (command, config, affinity, roofline, load)."""
    return [
        f"# Scaling: memory and time vs num_envs, replay size and sweep width{' (--quick)' if result['quick'] else ''}",
        "",
        "`python -m benchmarks --only scaling` (benchmarks/bench_scaling.py). Default `Config()` (MOSEAC, "
        + ("bundled Transformer dynamics" if result["dynamics"] == "default" else f"dynamics {result['dynamics']!r}")
        + ") except the varied field; each configuration in a fresh subprocess, "
        "peak RSS = that child's VmHWM at the end of its measurement (compilation included; ru_maxrss in the "
        "json); CPU affinity "
        f"{result['affinity']}; float32 matmul roofline {result['roofline_gflops_start']:.1f} GFLOP/s at the start, "
        f"{result['roofline_gflops_end']:.1f} at the end, and in each child right after its measurement (the "
        f"ratios use that one: a core shared with other work slows both alike); {result['seconds']:.0f} s in all; "
        "load average at the end "
        f"{result['load_average_end']}.",
        "",
    ]


def _num_envs_lines(result: dict) -> list:
    """(a): the env step and the learner chunk over num_envs, their memory lines and the check."""
    fits, lines = result["fits"], []
    lines += [
        "## (a) num_envs",
        "",
        "The env step alone (jit(vmap(env.step)), random actions, median of the calls after the first):",
        "",
    ]
    lines += _table(
        [
            "num_envs",
            "status",
            "peak RSS (MiB)",
            "env state (MiB)",
            "s per env step",
            "env steps/s",
            "roofline GFLOP/s (same child)",
            "steps/s per roofline GFLOP/s",
        ],
        [
            [f"{r['num_envs']:,}", r["status"], _fmt(_mib(r["peak_rss_bytes"]))]
            + (
                [
                    _fmt(_mib(r["env_state_bytes"])),
                    _fmt(r["s_per_env_step"]),
                    _fmt(r["env_steps_per_s"]),
                    _fmt(r["roofline_gflops"]),
                    _fmt(r["env_steps_per_s"] / r["roofline_gflops"]),
                ]
                if r["status"] == "ok"
                else [""] * 5
            )
            for r in result["env"]
        ],
    )
    lines += [
        "",
        "One learner chunk (default config: 4 updates per iteration, batch 256, replay 100,000 rows rounded "
        "down to a multiple of num_envs), seconds per iteration after compile:",
        "",
    ]
    lines += _table(
        [
            "num_envs",
            "status",
            "peak RSS (MiB)",
            "carry (MiB)",
            "replay rows",
            "s per iteration",
            "env steps/s",
            "per roofline GFLOP/s",
            "first chunk (s, compile incl.)",
        ],
        [
            [f"{r['num_envs']:,}", r["status"], _fmt(_mib(r["peak_rss_bytes"]))]
            + (
                [
                    _fmt(_mib(r["carry_bytes"])),
                    f"{r['buffer_capacity']:,}",
                    _fmt(r["s_per_iteration"]),
                    _fmt(r["env_steps_per_s"]),
                    _fmt(r["env_steps_per_s"] / r["roofline_gflops"]),
                    _fmt(r["first_chunk_s"]),
                ]
                if r["status"] == "ok"
                else [""] * 6
            )
            for r in result["learner"]
        ],
    )
    lines += [
        "",
        "Config requires buffer_capacity >= num_envs, so with the default 100,000 rows training stops at "
        "100,000 envs whatever the memory; the learner line is over the sizes measured.",
        "",
    ]
    for name in ("env step", "learner"):
        if name in fits:
            f = fits[name]
            lines.append(
                f"- **{name}**: peak RSS = {_mib(f['a_bytes']):,.1f} MiB + {f['b_bytes_per_env'] / 1024:,.3f} KiB "
                f"x num_envs (least squares over {f['points']}; largest residual {100 * f['max_rel_residual']:.1f} %). "
                f"Largest num_envs that fits 24 GiB: **{f['largest_num_envs_24GiB']:,}**; 12 GiB: "
                f"{f['largest_num_envs_12GiB']:,}."
            )
    c = result["check"]
    if c:
        if "rel_error" in c:
            lines.append(
                f"- **check**: the env step at {c['num_envs']:,} envs (90 % of the 12 GiB prediction) peaked at "
                f"{_mib(c['measured_bytes']):,.0f} MiB against {_mib(c['predicted_bytes']):,.0f} MiB from the line: "
                f"error {100 * c['rel_error']:+.1f} %."
            )
        else:
            lines.append(f"- **check** at {c['num_envs']:,} envs: {c['status']}")
    return lines


def _replay_lines(result: dict) -> list:
    """(b): memory and update time over the replay's size."""
    fits, lines = result["fits"], []
    lines += ["", "## (b) replay size (buffer_capacity, 16 envs)", ""]
    lines += _table(
        [
            "buffer_capacity",
            "status",
            "peak RSS (MiB)",
            "carry (MiB)",
            "replay (MiB)",
            "s per update",
            "updates/s",
            "per roofline GFLOP/s",
        ],
        [
            [f"{r['buffer_capacity']:,}", r["status"], _fmt(_mib(r["peak_rss_bytes"]))]
            + (
                [
                    _fmt(_mib(r["carry_bytes"])),
                    _fmt(_mib(r["replay_bytes"])),
                    _fmt(r["s_per_update"]),
                    _fmt(1 / r["s_per_update"]),
                    _fmt(1 / r["s_per_update"] / r["roofline_gflops"], 3),
                ]
                if r["status"] == "ok"
                else [""] * 5
            )
            for r in result["replay"]
        ],
    )
    if "replay" in fits:
        f = fits["replay"]
        lines += [
            "",
            f"- peak RSS = {_mib(f['a_bytes']):,.1f} MiB + {f['b_bytes_per_row']:,.1f} B x buffer_capacity "
            f"(largest residual {100 * f['max_rel_residual']:.1f} %); seconds per update (env step of 16 envs "
            f"included, a quarter per update) vary by a factor {f['s_per_update_max_over_min']:.2f} over the sizes.",
        ]
    return lines


def _sweep_width_lines(result: dict) -> list:
    """(c): memory and time over the sweep's width K."""
    fits, lines = result["fits"], []
    lines += ["", "## (c) sweep width K (psi values vmapped, vtsrl.sweep.programs, 16 envs each)", ""]
    lines += _table(
        [
            "K",
            "status",
            "peak RSS (MiB)",
            "carry (MiB)",
            "s per chunk",
            "s per run-iteration",
            "env steps/s (all runs)",
            "per roofline GFLOP/s",
            "first chunk (s)",
        ],
        [
            [str(r["k"]), r["status"], _fmt(_mib(r["peak_rss_bytes"]))]
            + (
                [
                    _fmt(_mib(r["carry_bytes"])),
                    _fmt(r["s_per_chunk"]),
                    _fmt(r["s_per_run_iteration"]),
                    _fmt(r["env_steps_per_s"]),
                    _fmt(r["env_steps_per_s"] / r["roofline_gflops"]),
                    _fmt(r["first_chunk_s"]),
                ]
                if r["status"] == "ok"
                else [""] * 6
            )
            for r in result["sweep"]
        ],
    )
    if "sweep" in fits:
        f = fits["sweep"]
        lines += [
            "",
            f"- peak RSS = {_mib(f['a_bytes']):,.1f} MiB + {_mib(f['b_bytes_per_run']):,.1f} MiB x K "
            f"(largest residual {100 * f['max_rel_residual']:.1f} %).",
        ]
    return lines


def write(result: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    fname = "scaling-quick" if result["quick"] else "scaling"  # a quick check never replaces the measured figures
    lines = _header_lines(result) + _num_envs_lines(result) + _replay_lines(result) + _sweep_width_lines(result)
    (out / f"{fname}.md").write_text("\n".join(lines) + "\n")
    (out / f"{fname}.json").write_text(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=2))
    print(f"[scaling] wrote {out / fname}.md, .json", file=sys.stderr)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, under a minute")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for scaling.md/.json (default: a new runs/scaling-<time>/; benchmarks/results "
        "replaces the committed files)",
    )
    parser.add_argument("--child", nargs=2, metavar=("KIND", "JSON"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child_main(*args.child)
        return 0
    if args.out is None:
        from benchmarks.report import fresh_folder

        args.out = fresh_folder("scaling")
    bench_scaling(quick=args.quick, out=args.out)
    print((args.out / ("scaling-quick.md" if args.quick else "scaling.md")).read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
