"""The GPU check: on a machine whose `jax.devices()` has a GPU, the benchmark report on a short
budget and a short MOSEAC training at 1,024 envs, one table, in under 5 minutes; on a machine
without one it says that no GPU was found and exits 0.

    python -m benchmarks.gpu            # make bench-gpu
    python -m benchmarks.gpu --report-seconds 100 --train-seconds 150 --out benchmarks/results/gpu

Every part runs in its own process with a time limit, so one slow or failing part costs only its
own figures: each registered benchmark (`python -m benchmarks --only NAME --quick`, in report
order, until the report's time is spent), then `vtsrl.trainer.train` on
`Config(algo="moseac", num_envs=1024)` (the bundled dynamics) stopped after `--train-seconds` of
wall-clock (compile included, as the trainer's `max_seconds` counts), or sooner if the 290 s in
all would be passed. Writes report.md, report.json and throughput.png under --out (default: a new
runs/bench-gpu-<time>/), and prints the table. Every part's row names the device it ran on (from
its own jax.devices()), so a part that fell back to the CPU shows.

JAX runs on a GPU only with its CUDA plugin: `make venv GPU=1` (or `pip install -e '.[gpu]'`). On a
machine where NVIDIA's driver sees a GPU but JAX does not, the message says so and how to install it.
"""

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GPU_INSTALL = "make venv GPU=1 (or: pip install -e '.[gpu]')"
ORDER = ("env", "dynamics", "learner", "peer", "sweep")  # most wanted first: the report stops when its time is spent
TOTAL_SECONDS = 290.0  # everything, the GPU check included: under 5 minutes
REPORT_SECONDS = 100.0
TRAIN_SECONDS = 180.0  # at most: the trainer's limit (compile included), cut to what TOTAL_SECONDS leaves
TRAIN_SLACK = 40.0  # after the limit, for the last chunk, the final evaluation and the save, then it is killed
MIN_PART_SECONDS = 15.0  # a benchmark is not started with less time than this left


def gpu_devices() -> list:
    """The GPU devices jax sees here (without claiming most of their memory for this process)."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    import jax

    try:
        return [d for d in jax.devices() if d.platform in ("gpu", "cuda", "rocm")]
    except RuntimeError:
        return []


def nvidia_gpu_present() -> bool:
    """Whether NVIDIA's driver shows a GPU on this machine, whatever JAX sees."""
    return shutil.which("nvidia-smi") is not None or Path("/dev/nvidia0").exists()


def device_line(devices) -> str:
    """The device(s) as one phrase: platform and names, e.g. 'gpu: cuda:0' or 'cpu: TFRT_CPU_0'."""
    platforms = sorted({d.platform for d in devices})
    return f"{'/'.join(platforms) or 'none'}: {', '.join(str(d) for d in devices)}"


def no_gpu_message(devices, nvidia: bool) -> str:
    """What bench-gpu says where JAX has no GPU, naming the device it would run on."""
    message = f"no GPU found: JAX would run on {device_line(devices)}; nothing to run."
    if nvidia:
        message += (
            f" This machine has an NVIDIA GPU (nvidia-smi or /dev/nvidia0), but JAX has no CUDA backend: "
            f"install it with {GPU_INSTALL}, then run make bench-gpu again."
        )
    else:
        message += f" On a GPU machine, install JAX's CUDA plugin first: {GPU_INSTALL}."
    return message


_ENVIRON = dict(os.environ)  # before gpu_devices() sets XLA_PYTHON_CLIENT_PREALLOCATE for this process


def _child_env() -> dict:
    return dict(_ENVIRON, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _run(cmd: list, timeout: float) -> subprocess.CompletedProcess:
    """subprocess.run in its own process group; past `timeout` the whole group is killed (a
    benchmark may start processes of its own) and subprocess.TimeoutExpired raised."""
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=_child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


def run_report(out: Path, seconds: float) -> tuple[dict, dict]:
    """Each benchmark in ORDER, quick, in its own process. -> (results by name, status by name)."""
    sys.path.insert(0, str(ROOT))
    from benchmarks.registry import REGISTRY

    deadline = time.perf_counter() + seconds
    results, status = {}, {}
    for name in [n for n in ORDER if n in REGISTRY] + [n for n in REGISTRY if n not in ORDER]:
        left = deadline - time.perf_counter()
        if left < MIN_PART_SECONDS:
            status[name] = "not run: the report's time was spent"
            continue
        start = time.perf_counter()
        try:
            proc = _run(
                [sys.executable, "-m", "benchmarks", "--only", name, "--quick", "--out", str(out / name)], timeout=left
            )
        except subprocess.TimeoutExpired:
            status[name] = f"stopped at the report's time limit ({left:.0f} s)"
            continue
        took = time.perf_counter() - start
        report = out / name / "report.json"
        if report.exists() and name in json.loads(report.read_text())["results"]:
            written = json.loads(report.read_text())
            results[name] = written["results"][name]
            status[name] = f"ran in {took:.0f} s on {', '.join(written['context'].get('devices', ['?']))}"
        else:
            status[name] = f"failed (exit {proc.returncode}): {proc.stderr.strip().splitlines()[-1:] or ''}"
    return results, status


def train_moseac(seconds: float, out: Path, num_envs: int = 1024, dynamics: str = "default") -> dict:
    """A short MOSEAC run (in this process), stopped after `seconds`: its figures as one row."""
    from vtsrl.config import Config
    from vtsrl.trainer import train

    config = Config(
        algo="moseac",
        num_envs=num_envs,
        dynamics=dynamics,
        total_steps=10**9,
        chunk_iterations=50,
        eval_every_chunks=10**6,
        checkpoint_every_chunks=10**6,
    )
    import jax

    result = train(config, run_dir=out / "moseac-1024", progress=False, tensorboard=False, max_seconds=seconds)
    from vtsrl.files import read_jsonl

    rows = read_jsonl(result.run_dir / "metrics.jsonl")
    later = [r["env_steps_per_second"] for r in rows[1:]]  # the first chunk carries the compile
    last = rows[-1] if rows else {"env_steps": 0, "updates": 0}
    evaluation = result.evaluation or {}
    return {
        "device": device_line(jax.devices()),
        "num_envs": config.num_envs,
        "env_steps": last["env_steps"],
        "updates": last["updates"],
        "chunks": len(rows),
        "wall_s": round(result.wall_seconds, 1),
        "steps_per_s_after_compile": sorted(later)[len(later) // 2] if later else float("nan"),
        "steps_per_s_with_compile": last["env_steps"] / result.wall_seconds,
        "clean_success_rate": evaluation.get("clean_success_rate", float("nan")),
        "eval_return": evaluation.get("return_mean", float("nan")),
    }


def run_training(out: Path, seconds: float) -> tuple[dict | None, str]:
    path = out / "train.json"
    path.unlink(missing_ok=True)
    start = time.perf_counter()
    try:
        proc = _run(
            [sys.executable, "-m", "benchmarks.gpu", "--train-only", str(seconds), "--out", str(out)],
            timeout=seconds + TRAIN_SLACK,
        )
    except subprocess.TimeoutExpired:
        return None, f"killed {seconds + TRAIN_SLACK:.0f} s after its start"
    if proc.returncode != 0 or not path.exists():
        return None, f"failed (exit {proc.returncode}): {proc.stderr.strip().splitlines()[-1:] or ''}"
    training = json.loads(path.read_text())
    return training, f"ran in {time.perf_counter() - start:.0f} s on {training.get('device', '?')}"


def main(argv=None) -> int:
    started = time.perf_counter()
    parser = argparse.ArgumentParser(description="Benchmarks and a short MOSEAC training on a GPU, if there is one.")
    parser.add_argument("--report-seconds", type=float, default=REPORT_SECONDS)
    parser.add_argument("--train-seconds", type=float, default=TRAIN_SECONDS)
    parser.add_argument("--out", type=Path, default=None, help="report folder (default: a new runs/bench-gpu-<time>/)")
    parser.add_argument("--train-only", type=float, default=None, help=argparse.SUPPRESS)  # the child process
    args = parser.parse_args(argv)
    if args.train_only is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "train.json").write_text(json.dumps(train_moseac(args.train_only, args.out), indent=2))
        return 0

    gpus = gpu_devices()
    if not gpus:
        import jax

        print(no_gpu_message(jax.devices(), nvidia_gpu_present()))
        return 0
    if args.out is None:
        from benchmarks.report import fresh_folder

        args.out = fresh_folder("bench-gpu")
    args.out.mkdir(parents=True, exist_ok=True)
    print(
        f"[gpu] running on {device_line(gpus)}: the report ({args.report_seconds:.0f} s at most), then "
        f"MOSEAC at 1,024 envs (up to {args.train_seconds:.0f} s)",
        file=sys.stderr,
        flush=True,
    )
    results, status = run_report(args.out, args.report_seconds)
    train_seconds = min(args.train_seconds, TOTAL_SECONDS - (time.perf_counter() - started) - TRAIN_SLACK)
    training, status["moseac training"] = run_training(args.out, train_seconds)
    if training is not None:
        results["moseac training"] = {"MOSEAC, 1,024 envs, bundled dynamics": training}

    from benchmarks.report import markdown_tables, plot

    drew = plot(results, args.out / "throughput.png")
    lines = [
        f"# GPU check ({time.strftime('%Y-%m-%dT%H:%M:%S')}) on {device_line(gpus)}",
        "",
        f"{time.perf_counter() - started:.0f} s in all; every benchmark --quick.",
        "",
        "| part | status |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in status.items()],
        "",
    ]
    for name, rows in results.items():
        lines += [f"## {name}", "", markdown_tables(rows), ""]
    if drew:
        lines += ["![throughput](throughput.png)", ""]
    report = "\n".join(lines)
    (args.out / "report.md").write_text(report)
    (args.out / "report.json").write_text(
        json.dumps({"status": status, "results": results, "devices": [str(d) for d in gpus]}, indent=2, default=str)
    )
    print(report)
    print(f"[gpu] wrote {args.out}/report.md, report.json", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
