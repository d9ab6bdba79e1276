"""Where the time of one SAC update goes: XLA's own per-op trace of the compiled update, beside
the matmul rate measured in the same run.

    python -m benchmarks.update_profile [--out DIR] [--batch 256] [--calls 50]

One update of the default config (the default networks, batch 256) is compiled alone and called
`--calls` times under `jax.profiler`; the trace's XLA op events (each a thunk of the compiled
program: a matmul, a fusion of elementwise ops, a copy...) are summed per op, and each op's
floating-point work is read from the optimized HLO (2 M N K per dot), so the table says per op how
long it took, what share of the update that is, and at what rate it ran against the roofline.
Writes update_profile.md and update_profile.json into --out (default: a new runs/profile-<time>/).
"""

import argparse
import collections
import dataclasses
import glob
import gzip
import json
import re
import statistics
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.roofline import Roofline
from vtsrl.config import Config, HParams
from vtsrl.replay import Transition
from vtsrl.sac import init_sac, make_sac, update

# Host-side runtime events of a call (argument handling, buffer bookkeeping, waits): not ops.
RUNTIME = re.compile(
    r"^(\$|PjitFunction|CommonPjRt|PythonRefManager|ParseArguments|Handle |AllocateOutput|ThreadpoolListener|"
    r"Wait for|ThunkExecutor|end: )"
)


def _batch(rows: int, obs_size: int, action_size: int, key=None) -> Transition:
    k = jax.random.split(jax.random.key(0) if key is None else key, 4)
    fields = dict(
        obs=jax.random.normal(k[0], (rows, obs_size)),
        action=jax.random.uniform(k[1], (rows, action_size), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (rows,)),
        next_obs=jax.random.normal(k[3], (rows, obs_size)),
        duration=jnp.full((rows,), 0.1),
    )
    for field in dataclasses.fields(Transition):
        fields.setdefault(field.name, jnp.zeros((rows,)))
    return Transition(**fields)


def dot_flops(hlo_text: str) -> dict:
    """({dot: 2 M N K} for the optimized HLO's f32 dots, {op: flops} with each fusion given the dots
    of the computation it calls, since the trace names a fused matmul by its fusion)."""
    shapes, computation, in_computation, calls = {}, {}, None, {}
    lines = hlo_text.splitlines()
    for line in lines:
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = f32\[([\d,]*)\]", line)
        if m:
            shapes[m.group(1)] = [int(d) for d in m.group(2).split(",") if d]
    flops = {}
    for line in lines:
        head = re.match(r"^(?:ENTRY )?%?([\w.\-]+) \(.*\{$", line)
        if head:
            in_computation = head.group(1)
            continue
        called = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = .* calls=%?([\w.\-]+)", line)
        if called:
            calls[called.group(1)] = called.group(2)
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = f32\[([\d,]*)\]\S* dot\(%?([\w.\-]+)", line)
        contract = re.search(r"lhs_contracting_dims=\{([\d,]*)\}", line)
        if not (m and contract and m.group(3) in shapes):
            continue
        out, lhs = [int(d) for d in m.group(2).split(",") if d], shapes[m.group(3)]
        k = int(np.prod([lhs[int(d)] for d in contract.group(1).split(",") if d]))
        flops[m.group(1)] = 2 * int(np.prod(out)) * k
        computation[in_computation] = computation.get(in_computation, 0) + flops[m.group(1)]
    per_op = dict(flops)
    for fusion, callee in calls.items():
        if callee in computation:
            per_op[fusion] = computation[callee]
    return flops, per_op


OBS_SIZE, ACTION_SIZE = 49, 3  # the default env's observation and MOSEAC's action


def _default_update(batch_size: int) -> tuple:
    """(config, sac, hp, state) of the default config's update at this batch size."""
    config = Config(batch_size=batch_size)
    sac = make_sac(config)
    hp = HParams.from_config(config)
    return config, sac, hp, init_sac(sac, jax.random.key(1), OBS_SIZE, ACTION_SIZE, hp)


def profile(batch_size: int, calls: int) -> dict:
    config, sac, hp, state = _default_update(batch_size)
    batch = _batch(batch_size, OBS_SIZE, ACTION_SIZE)
    step = jax.jit(lambda s, b, k: update(sac, s, b, k, hp)[0])
    compiled = step.lower(state, batch, jax.random.key(2)).compile()
    hlo = compiled.as_text()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    total_flops = float(cost.get("flops", 0.0))
    dots, op_flops = dot_flops(hlo)

    for _ in range(5):  # warm
        state = jax.block_until_ready(step(state, batch, jax.random.key(3)))
    roofline = Roofline()
    rates = [roofline.sample() for _ in range(3)]
    wall = []
    trace_dir = tempfile.mkdtemp(prefix="vtsrl-profile-")
    jax.profiler.start_trace(trace_dir)
    for i in range(calls):
        t = time.perf_counter()
        state = jax.block_until_ready(step(state, batch, jax.random.key(4 + i)))
        wall.append(time.perf_counter() - t)
    jax.profiler.stop_trace()
    rates += [roofline.sample() for _ in range(3)]

    (trace_file,) = glob.glob(f"{trace_dir}/plugins/profile/*/*.trace.json.gz")
    events = [e for e in json.load(gzip.open(trace_file))["traceEvents"] if e.get("ph") == "X"]
    per_op = collections.defaultdict(float)
    counts = collections.Counter()
    for e in events:
        if not RUNTIME.match(e["name"]):
            per_op[e["name"]] += e["dur"] / 1e6 / calls  # seconds per update
            counts[e["name"]] += 1
    update_s = statistics.median(wall)
    gflops = statistics.median(rates)
    op_seconds = sum(per_op.values())
    # an op event names its thunk; a dot's thunk carries the dot's (or its fusion's) name
    ops = []
    for name, seconds in sorted(per_op.items(), key=lambda kv: -kv[1]):
        flops = op_flops.get(name, 0)
        ops.append(
            {
                "op": name,
                "seconds_per_update": seconds,
                "share_of_ops": seconds / op_seconds if op_seconds else float("nan"),
                "calls_per_update": counts[name] / calls,
                "dot_flops": flops,
                "gflops": flops / seconds / 1e9 if flops and seconds else None,
            }
        )
    dot_seconds = sum(o["seconds_per_update"] for o in ops if o["dot_flops"])
    return {
        "config": {"batch_size": batch_size, "hidden_sizes": list(config.hidden_sizes), "calls": calls},
        "update_seconds": update_s,
        "op_seconds": op_seconds,
        "xla_flops": total_flops,
        "dot_flops": sum(dots.values()),
        "update_gflops": total_flops / update_s / 1e9,
        "roofline_gflops": gflops,
        "update_over_roofline": total_flops / update_s / 1e9 / gflops,
        "dot_seconds": dot_seconds,
        "dots_gflops": sum(dots.values()) / dot_seconds / 1e9 if dot_seconds else None,
        "ops": ops,
    }


def update_chunk(sac, hp: HParams, updates: int):
    """(state, batches, key) -> state after `updates` updates in one `lax.scan`, the i-th on
    batches[i] with the i-th of `updates` keys split from `key`."""

    def chunk(state, batches, key):
        def body(state, xs):
            batch, k = xs
            return update(sac, state, batch, k, hp)[0], None

        return jax.lax.scan(body, state, (batches, jax.random.split(key, updates)))[0]

    return chunk


def in_a_chunk(batch_size: int, flops: float, updates: int = 20, repeats: int = 7) -> dict:
    """One update's time and share of the matmul rate as training runs it: `updates` updates in one
    compiled `lax.scan` (a training chunk's shape, so no call is dispatched per update), each on a
    batch of its own; `flops` is one update's (XLA's count, from `profile`). Every timed chunk is
    followed by a matmul sample; the ratio is the median of the per-pair ratios, so a machine that
    slows down mid-run slows both sides of a pair."""
    _, sac, hp, state = _default_update(batch_size)
    batches = jax.vmap(lambda k: _batch(batch_size, OBS_SIZE, ACTION_SIZE, k))(
        jax.random.split(jax.random.key(5), updates)
    )
    run = jax.jit(update_chunk(sac, hp, updates), donate_argnums=0)
    state = jax.tree.map(jnp.copy, state)  # init_sac's target critics share the critics' buffers: donate each once
    holder = [jax.block_until_ready(run(state, batches, jax.random.key(3)))]  # compile and warm up

    def timed():
        start = time.perf_counter()
        holder[0] = jax.block_until_ready(run(holder[0], batches, jax.random.key(4)))
        return time.perf_counter() - start

    pairs = Roofline().paired(timed, repeats=repeats)
    return {
        "updates_per_chunk": updates,
        "repeats": repeats,
        "xla_flops": flops,
        "update_seconds": statistics.median(s for s, _ in pairs) / updates,
        "roofline_gflops": statistics.median(g for _, g in pairs),
        "update_over_roofline": statistics.median(flops * updates / s / 1e9 / g for s, g in pairs),
    }


def markdown(r: dict, command: str) -> str:
    lines = [
        "# One SAC update, per op",
        "",
        f"`{command}`",
        "",
        f"- One update ({r['config']['batch_size']} rows, networks {r['config']['hidden_sizes']}): "
        f"{r['update_seconds'] * 1e3:.2f} ms (median of {r['config']['calls']} profiled calls), "
        f"{r['xla_flops'] / 1e6:.0f} MFLOP by XLA's count ({r['dot_flops'] / 1e6:.0f} in dots): "
        f"{r['update_gflops']:.1f} GFLOP/s, **{r['update_over_roofline']:.2f} of the matmul rate** "
        f"({r['roofline_gflops']:.1f} GFLOP/s, sampled before and after).",
        f"- The ops of the trace add up to {r['op_seconds'] * 1e3:.2f} ms per update; the dots take "
        f"{r['dot_seconds'] * 1e3:.2f} ms of it"
        + (f" at {r['dots_gflops']:.1f} GFLOP/s" if r["dots_gflops"] else "")
        + "; the rest is everything between them.",
    ]
    if "in_a_chunk" in r:
        c = r["in_a_chunk"]
        lines.append(
            f"- As training runs it ({c['updates_per_chunk']} updates in one compiled `lax.scan`, each on a "
            f"batch of its own, median of {c['repeats']} chunks, each followed by a matmul sample): "
            f"{c['update_seconds'] * 1e3:.2f} ms per update, **{c['update_over_roofline']:.2f} of the matmul "
            f"rate** ({c['roofline_gflops']:.1f} GFLOP/s beside it). A call of its own (above) also pays "
            "the call's dispatch, which a chunk pays once for all its updates."
        )
    lines += [
        "",
        "| op | ms per update | share of the ops | events per update | dot MFLOP | GFLOP/s |",
        "|---|---|---|---|---|---|",
    ]
    for o in r["ops"][:40]:
        lines.append(
            f"| `{o['op']}` | {o['seconds_per_update'] * 1e3:.3f} | {o['share_of_ops']:.1%} | "
            f"{o['calls_per_update']:g} | {o['dot_flops'] / 1e6:.1f} | "
            + (f"{o['gflops']:.1f}" if o["gflops"] else "-")
            + " |"
        )
    if len(r["ops"]) > 40:
        lines.append(f"| ({len(r['ops']) - 40} more, in the JSON) | | | | | |")
    return "\n".join(lines) + "\n"


def bench_update_profile(quick: bool = False, out: Path | None = None) -> dict:
    """`make bench`'s row; the per-op table goes to out/update_profile.md (and .json)."""
    result = profile(256, 5 if quick else 50)
    result["in_a_chunk"] = in_a_chunk(256, result["xla_flops"], repeats=3 if quick else 7)
    if out is not None:
        write(result, Path(out), "python -m benchmarks --only update_profile")
    return {
        "one SAC update (default networks, batch 256), per op": {
            "ms_per_update": result["update_seconds"] * 1e3,
            "mflop_xla": result["xla_flops"] / 1e6,
            "update_over_roofline": result["update_over_roofline"],
            "ms_per_update_in_a_chunk": result["in_a_chunk"]["update_seconds"] * 1e3,
            "in_a_chunk_over_roofline": result["in_a_chunk"]["update_over_roofline"],
            "dot_share_of_op_time": result["dot_seconds"] / result["op_seconds"],
            "dots_gflops": result["dots_gflops"],
            "roofline_gflops": result["roofline_gflops"],
        }
    }


def write(result: dict, out: Path, command: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "update_profile.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "update_profile.md").write_text(markdown(result, command))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="folder for the report (default: runs/profile-<time>)")
    parser.add_argument("--batch", type=int, default=256, help="rows per update (default: 256)")
    parser.add_argument("--calls", type=int, default=50, help="profiled updates (default: 50)")
    args = parser.parse_args(argv)
    out = args.out or Path("runs") / f"profile-{time.strftime('%Y%m%d-%H%M%S')}"
    result = profile(args.batch, args.calls)
    result["in_a_chunk"] = in_a_chunk(args.batch, result["xla_flops"])
    command = "python -m benchmarks.update_profile" + (f" --batch {args.batch}" if args.batch != 256 else "")
    write(result, out, command)
    print(markdown(result, command))


if __name__ == "__main__":
    main()
