"""Hard kills, measured: a small training run (and a small sweep) killed with SIGKILL at many
moments, each time continued with the README's resume command and nothing else, then checked
against the same run left alone.

    python -m benchmarks.faults                  # 30 kills of a run, 30 of a sweep
    python -m benchmarks.faults --kills 40 --sweep-kills 0 --out benchmarks/results/faults

A quarter of the kills land at a time drawn uniformly over start-up and compilation (up to the
uninterrupted run's first metrics row), the rest over the time it trains, so over many kills every
phase is hit: start-up and compilation, warm-up, chunks, checkpoint writes, evaluations, policy and
metrics writes. A copy that reaches its end is kept and checked, and the next copy started, until
all the kills have landed.
What it checks, and reports as figures:
- every resume starts with no manual cleanup (its exit is 0, or the next kill);
- the work lost to a kill is at most one checkpoint interval (the last metrics row before the kill
  against the step the resume continued from);
- metrics.jsonl has no torn or repeated rows, and the same rows (timing aside) as the run left alone;
- the final policy.npz and the final checkpoint's carry equal the run left alone's, bit for bit.
Writes faults.json and faults.md into --out (default: a new runs/faults-<time>/).
"""

import argparse
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

from benchmarks.report import fresh_folder
from vtsrl import checkpoint
from vtsrl.config import HParams, config_from_dict
from vtsrl.files import read_jsonl, write_json_atomic
from vtsrl.learner import make_learner
from vtsrl.policy import POLICY_FILE
from vtsrl.sweep.run import _GROUP_STRIDE as SWEEP_GROUP_STRIDE

ROOT = Path(__file__).resolve().parents[1]
CHUNK_ITERATIONS = 10
CONFIG_FLAGS = [
    "--algo", "moseac", "--dynamics", "kinematic", "--num-envs", "8", "--updates-per-iteration", "1",
    "--hidden-sizes", "16,16", "--batch-size", "32", "--random-steps", "64", "--chunk-iterations",
    str(CHUNK_ITERATIONS), "--eval-tasks", "8", "--eval-every-chunks", "2", "--checkpoint-every-chunks", "1",
    "--max-episode-steps", "40", "--demo-fraction", "0.5", "--demo-tasks-per-goal", "1", "--k-update", "2",
    "--total-steps", str(8 * (8 + 60 * CHUNK_ITERATIONS)),
]  # fmt: skip
SWEEP_FLAGS = ["--field", "psi", "--values", "1e-4", "0.05", "--seeds", "2"]
TIMING = ("wall_seconds", "env_steps_per_second")  # the only fields of a metrics row that may differ


def start(run_dir: Path, resume: bool, sweep: bool) -> subprocess.Popen:
    # the README's resume commands as a user types them: a run's folder and --resume, nothing else; a
    # sweep's own command again with --resume
    if resume and not sweep:
        argv = ["train", "--run-dir", str(run_dir), "--resume"]
    else:
        argv = ["sweep", *SWEEP_FLAGS, *CONFIG_FLAGS] if sweep else ["train", *CONFIG_FLAGS]
        argv += ["--run-dir", str(run_dir)] + (["--resume"] if resume else [])
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}
    return subprocess.Popen([sys.executable, "-m", "train", *argv], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip


def finished(run_dir: Path, sweep: bool) -> bool:
    return (run_dir / ("summary.json" if sweep else "eval.json")).exists() and (
        sweep or (run_dir / POLICY_FILE).exists()
    )


def checkpoint_iteration(run_dir: Path, sweep: bool):
    """The iteration a resume continues from (the latest checkpoint's), or None."""
    manifest = run_dir / "checkpoints" / "manifest.json"
    if not manifest.exists():
        return None
    step = json.loads(manifest.read_text()).get("step")
    return None if step is None else int(step) % SWEEP_GROUP_STRIDE if sweep else int(step)


def last_row_iteration(run_dir: Path):
    rows = read_jsonl(run_dir / "metrics.jsonl")
    return max((int(r.get("iteration", 0)) for r in rows), default=None)


def reference(run_dir: Path, sweep: bool) -> tuple:
    """Run it uninterrupted. -> (seconds of the whole process, seconds until its first metrics row:
    start-up, compilation and warm-up)."""
    t0 = time.perf_counter()
    proc = start(run_dir, resume=False, sweep=sweep)
    first_row = None
    while proc.poll() is None:
        if first_row is None and (run_dir / "metrics.jsonl").exists():
            first_row = time.perf_counter() - t0
        time.sleep(0.05)
    if proc.returncode != 0:
        raise RuntimeError(f"the uninterrupted run failed ({proc.returncode}): {proc.stderr.read()[-2000:]}")
    lifetime = time.perf_counter() - t0
    return lifetime, first_row or lifetime


def killed_runs(root: Path, kills: int, lifetime: float, first_row: float, rng, sweep: bool) -> list:
    """Kill and resume copies of the run until `kills` kills have landed: a copy that finishes is
    kept and the next one started. A quarter of the kills fall in start-up and compilation, the
    rest while it trains, evaluates and writes. -> per copy: its folder, events and failures."""
    copies, kills_left = [], kills
    fresh_seconds = [lifetime]  # how long a fresh start lives now: the load changes, so it is re-measured
    while kills_left > 0:
        run_dir = root / f"killed-{len(copies)}"
        events, failures, resume = [], [], False
        while kills_left > 0 and not finished(run_dir, sweep):
            life = float(np.median(fresh_seconds))
            row = first_row * life / lifetime
            early = rng.random() < 0.25
            at = float(rng.uniform(0.0, row) if early else rng.uniform(row, 0.95 * life))
            # killed before it wrote its config.json, a run left nothing to continue: the user runs
            # the same command again, as here
            resume = resume and (run_dir / "config.json").exists()
            t0 = time.perf_counter()
            proc = start(run_dir, resume, sweep)
            try:
                proc.wait(timeout=at)
            except subprocess.TimeoutExpired:
                before = last_row_iteration(run_dir)
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                kills_left -= 1
                events.append({"killed_after_s": round(at, 2), "last_row_iteration": before,
                               "checkpoint_iteration": checkpoint_iteration(run_dir, sweep)})  # fmt: skip
            else:
                if not resume:
                    fresh_seconds.append(time.perf_counter() - t0)
                if proc.returncode != 0:
                    failures.append(f"exit {proc.returncode}: {proc.stderr.read()[-1500:]}")
                events.append({"finished_before_kill_s": round(at, 2), "returncode": proc.returncode})
            resume = True
        if not finished(run_dir, sweep):
            proc = start(run_dir, (run_dir / "config.json").exists(), sweep)  # the last one runs to the end
            _, err = proc.communicate()
            if proc.returncode != 0:
                failures.append(f"final resume exit {proc.returncode}: {err[-1500:]}")
        copies.append({"run_dir": run_dir, "events": events, "failures": failures})
    return copies


def rows_without_timing(run_dir: Path) -> list:
    """Each row as sorted JSON without its timing fields (so NaN, as in an energy with no clean
    success, compares equal to itself)."""
    rows = read_jsonl(run_dir / "metrics.jsonl")
    return [json.dumps({k: v for k, v in r.items() if k not in TIMING}, sort_keys=True) for r in rows]


def torn_or_repeated_rows(run_dir: Path) -> dict:
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    torn = 0
    for line in lines:
        try:
            json.loads(line)
        except ValueError:
            torn += 1
    keys = [
        (r.get("iteration"), r.get("run", r.get("psi")), r.get("seed")) for r in read_jsonl(run_dir / "metrics.jsonl")
    ]
    return {"torn": torn, "repeated": len(keys) - len(set(keys))}


def same_arrays(a: Path, b: Path) -> bool:
    with np.load(a) as x, np.load(b) as y:
        return sorted(x.files) == sorted(y.files) and all(np.array_equal(x[k], y[k]) for k in x.files)


def carry_digest(run_dir: Path) -> str:
    """sha256 of the final checkpoint's carry, restored into the learner's own structure."""

    config = config_from_dict(json.loads((run_dir / "config.json").read_text())["config"])
    learner = make_learner(config)
    like = jax.jit(learner.init)(jax.random.PRNGKey(config.seed), HParams.from_config(config))
    state, _ = checkpoint.restore(run_dir / "checkpoints", like, config)
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves(state):
        leaf = jax.random.key_data(leaf) if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key) else leaf
        digest.update(np.asarray(leaf).tobytes())
    return digest.hexdigest()


def judge(clean: Path, copies: list, sweep: bool) -> dict:
    events = [e for c in copies for e in c["events"]]
    lost = [
        e["last_row_iteration"] - (e["checkpoint_iteration"] or 0)
        for e in events
        if e.get("last_row_iteration") is not None
    ]
    rows = [torn_or_repeated_rows(c["run_dir"]) for c in copies]
    result = {
        "kills": sum("killed_after_s" in e for e in events),
        "kills_after_first_checkpoint": sum(e.get("checkpoint_iteration") is not None for e in events),
        "copies": len(copies),
        "resumes": len(events),
        "resumes_that_failed": sum(len(c["failures"]) for c in copies),
        "failures": [f for c in copies for f in c["failures"]],
        "most_iterations_lost": max(lost, default=0),
        "checkpoint_interval_iterations": CHUNK_ITERATIONS,
        "torn": sum(r["torn"] for r in rows),
        "repeated": sum(r["repeated"] for r in rows),
        "rows_equal": all(rows_without_timing(clean) == rows_without_timing(c["run_dir"]) for c in copies),
    }
    if sweep:
        policies = sorted(p.name for p in (clean / "policies").glob("*.npz"))
        result["policies_equal"] = bool(policies) and all(
            same_arrays(clean / "policies" / p, c["run_dir"] / "policies" / p) for c in copies for p in policies
        )
    else:
        result["policy_equal"] = all(same_arrays(clean / POLICY_FILE, c["run_dir"] / POLICY_FILE) for c in copies)
        reference_carry = carry_digest(clean)
        result["carry_equal"] = all(carry_digest(c["run_dir"]) == reference_carry for c in copies)
    result["events"] = events
    return result


def markdown(report: dict) -> str:
    lines = ["| | kills (after the first checkpoint) | copies run to the end | resumes that failed | "
             "most iterations lost (checkpoint interval) | torn rows | repeated rows | rows equal | final equal |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, r in report["cases"].items():
        final = r.get("carry_equal", True) and r.get("policy_equal", r.get("policies_equal"))
        lines.append(
            f"| {name} | {r['kills']} ({r['kills_after_first_checkpoint']}) | {r['copies']} | "
            f"{r['resumes_that_failed']} | {r['most_iterations_lost']} ({r['checkpoint_interval_iterations']}) | "
            f"{r['torn']} | {r['repeated']} | {r['rows_equal']} | {final} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kills", type=int, default=30, help="SIGKILLs of the training run")
    parser.add_argument("--sweep-kills", type=int, default=30, help="SIGKILLs of the sweep (0: none)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill times")
    parser.add_argument("--out", type=Path, default=None, help="report folder (default: a new runs/faults-<time>/)")
    args = parser.parse_args(argv)
    out = args.out or fresh_folder("faults")
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    report = {"cases": {}, "command": "python -m benchmarks.faults " + " ".join(argv or sys.argv[1:])}
    for name, kills, sweep in (
        ("training run", args.kills, False),
        ("sweep (2 psi x 2 seeds)", args.sweep_kills, True),
    ):
        if kills <= 0:
            continue
        work = out / ("sweep" if sweep else "run")
        lifetime, first_row = reference(work / "left-alone", sweep)
        print(f"[faults] {name}: uninterrupted {lifetime:.1f} s ({first_row:.1f} s to the first row); {kills} kills",
              file=sys.stderr, flush=True)  # fmt: skip
        copies = killed_runs(work, kills, lifetime, first_row, rng, sweep)
        report["cases"][name] = {"uninterrupted_seconds": round(lifetime, 1),
                                 "seconds_to_first_row": round(first_row, 1),
                                 **judge(work / "left-alone", copies, sweep)}  # fmt: skip
        write_json_atomic(out / "faults.json", report)
    text = markdown(report)
    (out / "faults.md").write_text(f"# Hard kills\n\n`{report['command']}`\n\n{text}\n")
    print(text)
    ok = all(
        r["resumes_that_failed"] == 0 and r["torn"] == 0 and r["repeated"] == 0 and r["rows_equal"]
        and r["most_iterations_lost"] <= r["checkpoint_interval_iterations"]
        and r.get("carry_equal", True) and r.get("policy_equal", r.get("policies_equal", True))
        for r in report["cases"].values()
    )  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
