"""The benchmarks `python -m benchmarks` runs: name -> fn(quick) -> {row: {column: scalar}}
(fn(quick, out) if it writes files of its own: out is the report's folder)."""

from benchmarks.report import dynamics_rows


def _env(quick):
    from benchmarks.bench_env import bench_env

    return bench_env(quick=quick)


def _dynamics(quick):
    from benchmarks.bench_dynamics import bench_dynamics

    kwargs = dict(env_counts=(256,), chunk_sizes=(None,), min_seconds=0.5) if quick else {}
    return dynamics_rows(bench_dynamics(**kwargs))


def _learner(quick):
    from benchmarks.bench_learner import bench_learner

    return bench_learner(quick)


def _sweep(quick):
    from benchmarks.bench_sweep import bench_sweep

    # the small-network setting always: the default networks' K runs take many minutes on 2 cores
    result = bench_sweep(quick=True)
    return {
        f"K={result['k']} sweep vs K sequential runs": {
            k: v for k, v in result.items() if isinstance(v, (int, float, str))
        }
    }


def _peer(quick):  # brax's own SAC beside ours, same task and budget
    from benchmarks.bench_brax_peer import bench_brax_peer

    # the one-goal task both learn within the budget, so that speed is compared at equal success
    return bench_brax_peer(quick, easy=True)


def _scaling(quick, out):  # memory and time vs num_envs, replay size, sweep width; also writes out/scaling.md
    from benchmarks.bench_scaling import bench_scaling

    return bench_scaling(quick, out=out)["rows"]


def _update_profile(quick, out):  # one update's time per XLA op; also writes out/update_profile.md
    from benchmarks.update_profile import bench_update_profile

    return bench_update_profile(quick, out=out)


def _soak(quick):  # random, extreme and NaN actions: no NaN or inf anywhere in the env's outputs
    from benchmarks.bench_soak import bench_soak

    return bench_soak(quick)


# name -> fn(quick) -> rows, in report order. Each imports its module when run, so a broken one is
# reported as failed without keeping the others from running.
REGISTRY = {
    "env": _env,
    "dynamics": _dynamics,
    "learner": _learner,
    "update_profile": _update_profile,
    "sweep": _sweep,
    "peer": _peer,
    "scaling": _scaling,
    "soak": _soak,
}
