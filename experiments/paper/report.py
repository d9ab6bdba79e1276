"""Tables and figures of the paper reproduction from finished sweeps (experiments.paper.run):
the descriptive table and the paired tests of the 100-task evaluation beside the paper's numbers,
learning curves with seed bands, the MOSEAC vs MOSEAC-without-alpha_max pair, actions per second of
driving, and the trajectory figure of each algorithm.
"""

import math
from pathlib import Path

import numpy as np

from envs.limo import LimoEnv
from envs.limo.render import render_paths
from experiments.learnability.levers import BAR, BAR_GOAL
from experiments.learnability.trajectories import rollouts
from experiments.paper import compute, fidelity, missed_tasks, stats
from experiments.paper.arms import COMPARISON, LABELS, TRAINING, clean_as_success
from experiments.paper.sac_discount import LAST, evaluations_by_seed, seed_summary
from vtsrl.algorithms import env_config
from vtsrl.checkpoint import write_json_atomic
from vtsrl.config import config_from_dict
from vtsrl.evaluation import goal_paths, summarize_evaluation
from vtsrl.planner import make_planner, planner_tasks
from vtsrl.sweep import read_rows

# docs/reference.md, "Published results": mean ± SD over 100 tasks, Wilcoxon MOSEAC - SEAC
PAPER = {
    "moseac": {"energy": (10.13, 4.733), "time": (4.341, 2.038)},
    "seac": {"energy": (11.66, 4.740), "time": (4.456, 2.044)},
}
PAPER_TESTS = {
    ("seac", "energy"): {"W": 35.0, "z": -7.904, "p": "< .001"},
    ("seac", "time"): {"W": 502.0, "z": -6.956, "p": "< .001"},
}
MEASURES = (("energy", "steps", "actions per task"), ("time", "time", "seconds per task"))


# The map-aware planner drives each env a learner drives (variable-time, and each fixed rate), on
# the same evaluation tasks: the reference the learners' energy and time are held against.
PLANNER_ARMS = (
    ("planner", "moseac", "map-aware planner (variable-time)"),
    ("planner_10hz", "sac_10hz", "map-aware planner at 10 Hz"),
    ("planner_20hz", "sac_20hz", "map-aware planner at 20 Hz"),
    ("planner_60hz", "sac_60hz", "map-aware planner at 60 Hz"),
)


def planner_arms(configs: dict) -> tuple:
    """-> ({arm: [(0, evaluation with per_task, None, None)]}, {arm: label}, {arm: env}) of the planner
    on the env of each sweep in `configs` ({sweep name: Config dict}) that PLANNER_ARMS names."""

    arms, labels, envs = {}, {}, {}
    for arm, sweep, label in PLANNER_ARMS:
        if sweep not in configs:
            continue
        fields = {k: v for k, v in configs[sweep].items() if k not in ("swept", "values", "seeds")}
        config = config_from_dict(fields)
        env = LimoEnv(env_config(config))
        per_task = planner_tasks(env, config.eval_seed, config.eval_tasks)
        evaluation = summarize_evaluation(per_task, env.goals)
        per_task = clean_as_success(per_task)
        arms[arm], labels[arm], envs[arm] = [(0, {**evaluation, "per_task": per_task}, None, None)], label, env
    return arms, labels, envs


def pooled(runs: list) -> dict:
    """Per-task arrays of every seed end to end (seed-major). Every seed is evaluated on the same
    tasks, so two arms pair up as (seed i, task t) with (seed i, task t)."""
    keys = runs[0][1]["per_task"].keys()
    return {k: np.concatenate([np.asarray(r[1]["per_task"][k], np.float64) for r in runs]) for k in keys}


def _f(x, digits=3):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _p(p):
    return "-" if math.isnan(p) else ("< .001" if p < 0.001 else f"{p:.3f}")


def tables(arms: dict, labels: dict) -> tuple:
    """-> (markdown lines, json-able dict) of success, descriptives and paired tests."""
    data = {"success": {}, "descriptives": {}, "tests": {}}
    lines = [
        "## Success on the 100 evaluation tasks",
        "",
        "| algorithm | seeds | success per seed | mean | min per-goal success (per seed) |",
        "|---|---|---|---|---|",
    ]
    for arm, runs in arms.items():
        rates = [r[1]["clean_success_rate"] for r in runs]
        data["success"][arm] = {
            "per_seed": rates,
            "seeds": [r[0] for r in runs],
            "min_goal": [r[1]["clean_min_goal_success"] for r in runs],
        }
        lines.append(
            f"| {labels[arm]} | {len(runs)} | {', '.join(f'{x:.2f}' for x in rates)} | {np.mean(rates):.3f} | "
            f"{', '.join(f'{g:.2f}' for g in data['success'][arm]['min_goal'])} |"
        )
    lines += [
        "",
        "## Descriptives (solved tasks, all seeds pooled; paper: its one model per algorithm)",
        "",
        "| | N | Mean | SD | SE | COV | paper mean ± SD |",
        "|---|---|---|---|---|---|---|",
    ]
    pools = {arm: pooled(runs) for arm, runs in arms.items()}
    for measure, key, _ in MEASURES:
        for arm, tasks in pools.items():
            d = stats.descriptives(tasks[key][tasks["success"] > 0])
            data["descriptives"][f"{arm}_{measure}"] = d
            paper = PAPER.get(arm, {}).get(measure)
            lines.append(
                f"| {labels[arm]} {measure} | {d['N']} | {_f(d['mean'])} | {_f(d['SD'])} | {_f(d['SE'])} | "
                f"{_f(d['COV'])} | {'-' if paper is None else f'{paper[0]} ± {paper[1]}'} |"
            )
    if "moseac" in pools:
        lines += [
            "",
            "## MOSEAC against each other algorithm, paired on the tasks both solved",
            "",
            "Shapiro-Wilk on the differences (MOSEAC - other); Wilcoxon signed-rank: W = sum of the ranks of "
            "the positive differences, z its normal approximation, p two-sided (scipy).",
            "",
            "| measure | MOSEAC - | pairs | Shapiro W | Shapiro p | Wilcoxon W | z | p | paper W, z, p |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for measure, key, _ in MEASURES:
            for arm, tasks in pools.items():
                if arm == "moseac" or arm.startswith("planner"):  # the planner has no seeds to pair with
                    continue
                a, b = stats.paired(pools["moseac"], tasks, key)
                normal, wilcoxon = stats.shapiro_wilk(a, b), stats.wilcoxon_signed_rank(a, b)
                data["tests"][f"{measure}_moseac_vs_{arm}"] = {
                    "pairs": int(a.size),
                    "shapiro": normal,
                    "wilcoxon": wilcoxon,
                }
                paper = PAPER_TESTS.get((arm, measure))
                paper_text = "-" if paper is None else f"{paper['W']:g}, {paper['z']}, {paper['p']}"
                lines.append(
                    f"| {measure} | {labels[arm]} | {a.size} | {_f(normal['W'])} | {_p(normal['p'])} | "
                    f"{_f(wilcoxon['W'], 1)} | {_f(wilcoxon['z'])} | {_p(wilcoxon['p'])} | {paper_text} |"
                )
    lines += [
        "",
        "## Compute per robot-second (solved tasks, all seeds pooled)",
        "",
        "| algorithm | actions per second of driving | seconds per action |",
        "|---|---|---|",
    ]
    data["actions_per_second"] = {}
    for arm, tasks in pools.items():
        solved = tasks["success"] > 0
        driving = tasks["time"][solved].sum()
        rate = tasks["steps"][solved].sum() / driving if driving > 0 else math.nan
        data["actions_per_second"][arm] = rate
        lines.append(f"| {labels[arm]} | {_f(rate, 2)} | {_f(1 / rate if rate else math.nan)} |")
    return lines, data


def seed_means(runs: list, key: str) -> np.ndarray:
    """Per seed, the mean of per-task `key` over that seed's clean successes (NaN where none)."""
    out = []
    for r in runs:
        t = {k: np.asarray(v, np.float64) for k, v in r[1]["per_task"].items()}
        solved = t["success"] > 0
        out.append(t[key][solved].mean() if solved.any() else math.nan)
    return np.asarray(out)


def per_goal_table(arms: dict, labels: dict) -> tuple:
    """-> (markdown lines, {arm: {goal: {clean_success, actions, seconds}}}): per goal, the clean
    success over all seeds' tasks to it, and actions and seconds per clean task there."""
    data, lines = {}, []
    goals = None
    for arm, runs in arms.items():
        tasks = pooled(runs)
        names = list(runs[0][1]["per_goal"])
        goals = goals or names
        data[arm] = {}
        for g, name in enumerate(names):
            at = tasks["goal_index"] == g
            solved = at & (tasks["success"] > 0)
            data[arm][name] = {
                "tasks": int(at.sum()),
                "clean_success": float(solved.sum() / max(at.sum(), 1)),
                "actions": float(tasks["steps"][solved].mean()) if solved.any() else math.nan,
                "seconds": float(tasks["time"][solved].mean()) if solved.any() else math.nan,
            }
    if not goals:
        return lines, data
    lines = [
        "",
        "## Per goal (all seeds pooled): clean success, actions / seconds per clean task",
        "",
        "| algorithm | " + " | ".join(goals) + " |",
        "|---|" + "---|" * len(goals),
    ]
    for arm, per in data.items():
        cells = [
            f"{per[g]['clean_success']:.2f}, {_f(per[g]['actions'], 1)} / {_f(per[g]['seconds'], 2)}"
            if g in per
            else "-"
            for g in goals
        ]
        lines.append(f"| {labels[arm]} | " + " | ".join(cells) + " |")
    return lines, data


def psi_table(arms: dict, labels: dict) -> tuple:
    """-> (markdown lines, data) of the psi study: per arm, clean success per seed, the final alpha_m
    per seed, and actions and seconds per clean task (mean over seeds)."""
    data = {}
    lines = [
        "",
        "## Where alpha_max binds: the psi study",
        "",
        "| arm | clean success per seed | final alpha_m per seed | actions per clean task | seconds per clean task |",
        "|---|---|---|---|---|",
    ]
    for arm, runs in arms.items():
        rates = [r[1]["clean_success_rate"] for r in runs]
        alpha = [r[1].get("alpha_m", math.nan) for r in runs]
        actions, seconds = seed_means(runs, "steps"), seed_means(runs, "time")
        data[arm] = {
            "seeds": [r[0] for r in runs],
            "clean_success": rates,
            "alpha_m": alpha,
            "actions": actions.tolist(),
            "seconds": seconds.tolist(),
        }
        mean_actions = float(np.nanmean(actions)) if np.isfinite(actions).any() else math.nan
        mean_seconds = float(np.nanmean(seconds)) if np.isfinite(seconds).any() else math.nan
        lines.append(
            f"| {labels[arm]} | {', '.join(f'{x:.2f}' for x in rates)} | "
            f"{', '.join(_f(a, 3) for a in alpha)} | {_f(mean_actions, 2)} | {_f(mean_seconds, 2)} |"
        )
    return lines, data


def pareto_front(points: dict) -> list:
    """The names in {name: (energy, time)} that no other point beats in both (lower is better), by energy."""
    finite = {k: p for k, p in points.items() if np.all(np.isfinite(p))}
    front = [
        k
        for k, (e, t) in finite.items()
        if not any(e2 <= e and t2 <= t and (e2 < e or t2 < t) for k2, (e2, t2) in finite.items() if k2 != k)
    ]
    return sorted(front, key=lambda k: finite[k][0])


def plot_energy_time(path: Path, arms: dict, labels: dict) -> list:
    """Energy (actions) against time (s) per clean task: each arm a point at its mean over seeds with
    bars of one SD over seeds, the Pareto front drawn through. -> the front's arms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points, spread = {}, {}
    for arm, runs in arms.items():
        e, t = seed_means(runs, "steps"), seed_means(runs, "time")
        ok = np.isfinite(e) & np.isfinite(t)
        if not ok.any():
            continue
        points[arm] = (float(e[ok].mean()), float(t[ok].mean()))
        spread[arm] = (
            float(e[ok].std(ddof=1)) if ok.sum() > 1 else 0.0,
            float(t[ok].std(ddof=1)) if ok.sum() > 1 else 0.0,
        )
    front = pareto_front(points)
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for i, (arm, (e, t)) in enumerate(points.items()):
        marker = "*" if arm.startswith("planner") else "o"
        ax.errorbar(
            e,
            t,
            xerr=spread[arm][0],
            yerr=spread[arm][1],
            fmt=marker,
            color=f"C{i}",
            ms=9 if marker == "*" else 6,
            capsize=3,
            label=labels[arm],
        )
    if front:
        ax.plot(
            [points[a][0] for a in front], [points[a][1] for a in front], "k--", lw=1, alpha=0.6, label="Pareto front"
        )
    ax.set_xscale("log")
    ax.set_xlabel("energy: actions per clean task (log)")
    ax.set_ylabel("time per clean task (s)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title("mean over seeds ± SD over seeds; lower-left is better", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return front


def curves(rows: list, key: str):
    """(env_steps, mean, SD) over the seeds of rows of one arm, at the steps every seed logged."""
    by_seed = {}
    for r in rows:
        if key in r and r[key] is not None and not (isinstance(r[key], float) and math.isnan(r[key])):
            by_seed.setdefault(r["seed"], {})[r["env_steps"]] = r[key]
    if not by_seed:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    steps = sorted(set.intersection(*(set(s) for s in by_seed.values())))
    values = np.array([[s[t] for t in steps] for s in by_seed.values()], np.float64)
    return np.asarray(steps), values.mean(0), values.std(0, ddof=1) if len(values) > 1 else np.zeros(len(steps))


def best_seed(runs: list):
    """The (seed, evaluation, policy file, folder) of an arm's most successful seed (lowest seed on ties)."""
    return max(runs, key=lambda r: (r[1]["clean_success_rate"], -r[0]))


def plot_curves(path: Path, arm_metrics: dict, labels: dict, panels) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.2))
    for ax, (key, ylabel) in zip(np.atleast_1d(axes), panels):
        for i, (arm, rows) in enumerate(arm_metrics.items()):
            x, mean, sd = curves(rows, key)
            if x.size == 0:
                continue
            ax.plot(x, mean, color=f"C{i}", label=labels[arm])
            ax.fill_between(x, mean - sd, mean + sd, color=f"C{i}", alpha=0.2, lw=0)
        ax.set_xlabel("env steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.suptitle("mean ± SD over seeds", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _arm_metrics(arms: dict) -> dict:
    """Each trained arm's metrics rows: one metrics.jsonl per sweep, split by the swept value."""
    metrics = {}
    for spec in TRAINING:
        present = [(value, arm) for value, arm in spec.arms if arm in arms]
        if present:
            rows = read_rows(arms[present[0][1]][0][3] / "metrics.jsonl")
            metrics.update({arm: [r for r in rows if r[spec.field] == value] for value, arm in present})
    return metrics


def bar_table(arm_metrics: dict, labels: dict) -> tuple:
    """Per compared arm and seed: its final evaluation, the least of its last LAST, where it first
    passed the bar, and whether it stays there (its last LAST evaluations all at the bar)."""
    lines = [
        "",
        f"## The learning curves at the bar (clean >= {BAR:.0%} with every goal >= {BAR_GOAL:.0%})",
        "",
        f"Per seed: the final policy's clean success (worst goal), the least of its last {LAST} evaluations, the "
        f"first env steps at the bar, and whether its last {LAST} evaluations are all at it.",
        "",
        f"| algorithm | seed | final clean (worst goal) | least of last {LAST} | first at the bar | stays at the bar |",
        "|---|---|---|---|---|---|",
    ]
    data = {}
    for arm, rows in arm_metrics.items():
        if arm not in COMPARISON:
            continue
        data[arm] = {}
        for seed, evals in evaluations_by_seed(rows).items():
            summary = seed_summary(evals)
            data[arm][str(seed)] = summary
            first = "--" if summary["first_at_bar"] is None else f"{summary['first_at_bar']:,}"
            lines.append(
                f"| {labels[arm]} | {seed} | {summary['final_clean']:.2f} ({summary['final_worst_goal']:.2f}) | "
                f"{summary['last_clean_min']:.2f} | {first} | {'yes' if summary['stays_at_bar'] else 'no'} |"
            )
    return lines, data


def _curve_figures(out: Path, arm_metrics: dict, psi_arms: dict) -> None:
    """The learning curves of the comparison, of MOSEAC with and without alpha_max, of the psi study."""
    if psi_arms:
        plot_curves(out / "psi_alpha_max.png", {a: arm_metrics[a] for a in psi_arms if a in arm_metrics}, LABELS,
                    (("eval_clean_success", "clean success on the 100 evaluation tasks"), ("alpha_m", "alpha_m"),
                     ("train_episode_steps", "energy: actions per episode")))  # fmt: skip
    compared = {a: m for a, m in arm_metrics.items() if a in COMPARISON}
    plot_curves(out / "learning_curves.png", compared, LABELS,
                (("train_return", "average task return per episode"),
                 ("train_episode_steps", "energy: actions per episode"),
                 ("eval_clean_success", "success on the 100 evaluation tasks")))  # fmt: skip
    pair = {a: m for a, m in compared.items() if a.startswith("moseac")}
    if pair:
        plot_curves(out / "moseac_alpha_max.png", pair, LABELS,
                    (("train_return", "average task return per episode"), ("alpha_m", "alpha_m"),
                     ("train_episode_steps", "energy: actions per episode")))  # fmt: skip


def _trajectory_figures(out: Path, compared: dict, planner_envs: dict, planner_labels: dict) -> list:
    """Each arm's best seed, and the planner, driven to all 8 goals: the figures' file names."""
    figures = []
    for arm, runs in compared.items():
        seed, evaluation, policy, folder = best_seed(runs)
        config, paths = rollouts(folder, policy)
        clean, actions = sum(p["clean"] for p in paths), sum(len(p["durations"]) for p in paths)
        title = f"{LABELS[arm]} (seed {seed}, its best): {clean}/8 goals clean, {actions} actions"
        render_paths(out / f"trajectories-{arm}.png", paths, config.d_min, config.d_max, title)
        figures.append(f"trajectories-{arm}.png")
    if "planner" in planner_envs:
        env = planner_envs["planner"]
        paths = goal_paths(env, make_planner(env), None)
        clean, actions = sum(p["clean"] for p in paths), sum(len(p["durations"]) for p in paths)
        title = f"{planner_labels['planner']}: {clean}/8 goals clean, {actions} actions"
        render_paths(out / "trajectories-planner.png", paths, env.config.d_min, env.config.d_max, title)
        figures.append("trajectories-planner.png")
    return figures


def _missed_sections(out: Path, arms: dict, labels: dict) -> list:
    """How each final policy that misses tasks misses them (experiments.paper.missed_tasks)."""
    report = {}
    for arm, runs in arms.items():
        misses = [(folder, Path(policy).stem) for _, evaluation, policy, folder in runs
                  if evaluation["clean_success_rate"] < 1.0]  # fmt: skip
        if misses:
            report[arm] = [missed_tasks.missed(folder, run) for folder, run in misses]
    write_json_atomic(out / "missed-tasks.json", report)
    if not report:
        return []
    lines = ["", "## The tasks the final policies miss, driven again in the env", "", *missed_tasks.HEADER]
    for arm, runs in report.items():
        lines += missed_tasks.rows(runs, labels[arm])
    return lines


def _robot_sections(out: Path, arms: dict, labels: dict) -> list:
    """The paper's sim-to-real and onboard-compute figures for every compared arm's best seed: each
    policy driven on the ground-truth robot simulator from the evaluation's starts, and its ONNX
    export timed on its own schedule (MOSEAC's network also at 10 and 60 Hz, as the paper set it)."""
    if not arms:
        return []
    fidelity_reports, compute_reports = {}, {}
    for arm, runs in arms.items():
        seed, evaluation, policy, folder = best_seed(runs)
        sim_clean = float(np.mean(evaluation["per_task"]["success"]))
        fidelity_report = fidelity.run_fidelity(folder, policy_file=policy)
        fidelity_reports[arm] = {"seed": seed, "sim_clean": sim_clean, **fidelity_report}
        sac_hz = (10.0, 60.0) if arm == "moseac" else ()
        compute_reports[arm] = {"seed": seed, **compute.run_compute(folder, sac_hz=sac_hz, policy_file=policy)}
    write_json_atomic(out / "fidelity.json", fidelity_reports)
    write_json_atomic(out / "compute.json", compute_reports)
    return _fidelity_lines(fidelity_reports, labels) + _compute_lines(compute_reports, labels)


def _fidelity_lines(reports: dict, labels: dict) -> list:
    paper = next(iter(reports.values()))["paper"]
    lines = [
        "",
        "## Fidelity: each arm's best seed in the env and on the ground-truth robot simulator",
        "",
        "Clean success in the env (the evaluation) and on the robot simulator (the driven path judged), and the "
        "paper's sim-to-real metrics between the two (experiments/paper/fidelity.py defines each).",
        "",
        "| algorithm | seed | clean, env | clean, robot | ATE (m) | DTW per matched pair (m) | control MAE | "
        "control MSE |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for arm, f in reports.items():
        m = f["metrics"]
        lines.append(
            f"| {labels[arm]} | {f['seed']} | {f['sim_clean']:.2f} | {f['robot']['success_rate']:.2f} | "
            f"{m['ate_m']:.4f} | {m['dtw_combined_per_pair_m']:.4f} | {m['control_mae']:.4g} | {m['control_mse']:.4g} |"
        )
    lines.append(
        f"| paper (MOSEAC, sim vs real Limo) | | | | {paper['ate_m']} | {paper['dtw']} (unspecified) | "
        f"{paper['control_mae']} | {paper['control_mse']:.3g} |"
    )
    return lines


def _compute_lines(reports: dict, labels: dict) -> list:
    lines = [
        "",
        "## CPU per second of driving: each arm's best seed, its ONNX policy on its own schedule",
        "",
        "onnxruntime at batch 1, one thread, this machine's CPU; decisions replayed from the arm's solved evaluation "
        "tasks in windows of driving time (experiments/paper/compute.py); mean +- SD over windows. The paper's "
        "figures are the whole ROS node on a Jetson Nano, so only ratios compare.",
        "",
        "| algorithm | seed | schedule | decisions / s of driving | CPU-% of one core | CPU us / inference | "
        "paper CPU-% (Jetson Nano) |",
        "|---|---|---|---|---|---|---|",
    ]
    for arm, report in reports.items():
        for row in report["rows"]:
            paper_arm = arm if row["hz"] is None else f"sac_{row['hz']:.0f}hz"
            schedule = "own" if row["hz"] is None else row["name"]
            cpu, us = row["cpu_percent"], row["cpu_us_per_inference"]
            lines.append(
                f"| {labels[arm]} | {report['seed']} | {schedule} | {row['decisions_per_driving_s']:.2f} | "
                f"{cpu['mean']:.5f} +- {cpu['sd']:.5f} | {us['mean']:.1f} +- {us['sd']:.1f} | "
                f"{compute.PAPER_CPU_PERCENT.get(paper_arm, '')} |"
            )
    return lines


def write_report(out: Path, arms: dict, budget: str, command: str, configs: dict, timing: dict) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    planners, planner_labels, planner_envs = planner_arms(configs)
    labels = {**LABELS, **planner_labels}
    compared = {arm: arms[arm] for arm in COMPARISON if arm in arms}
    lines, data = tables({**compared, **planners}, labels)
    goal_lines, data["per_goal"] = per_goal_table({**compared, **planners}, labels)
    lines += goal_lines
    psi_arms = {arm: runs for arm, runs in arms.items() if arm not in COMPARISON}
    if psi_arms:
        psi_lines, data["psi_study"] = psi_table(psi_arms, labels)
        lines += psi_lines
    arm_metrics = _arm_metrics(arms)
    bar_lines, data["at_the_bar"] = bar_table(arm_metrics, labels)
    lines += bar_lines
    _curve_figures(out, arm_metrics, psi_arms)
    data["pareto_front"] = front = plot_energy_time(out / "energy_time.png", {**compared, **planners}, labels)
    front_names = ", ".join(labels[a] for a in front)
    lines += ["", f"Pareto front of energy and time per clean task (neither lower in both): {front_names}", "",
              "![energy against time per task](energy_time.png)"]  # fmt: skip
    figures = _trajectory_figures(out, compared, planner_envs, planner_labels)
    first = configs[next(iter(configs))]
    header = [
        f"# Paper reproduction, {budget} budget",
        "",
        f"Command: `{command}` ({first['total_steps']:,} env steps per run, seeds "
        f"{', '.join(str(s) for s in first['seeds'])}); configs in `configs.json`.",
        "Training wall-clock per sweep (s): " + ", ".join(f"{k} {v:.0f}" for k, v in timing.items()),
        "",
    ]
    body = header + lines + _missed_sections(out, compared, labels) + _robot_sections(out, compared, labels)
    body += ["", "## Figures", "", "![learning curves](learning_curves.png)", "",
             "![MOSEAC and MOSEAC without alpha_max](moseac_alpha_max.png)", ""]  # fmt: skip
    if psi_arms:
        body += ["![the psi study, with and without alpha_max](psi_alpha_max.png)", ""]
    body += [f"![{f}]({f})" for f in figures]
    (out / "report.md").write_text("\n".join(body) + "\n")
    write_json_atomic(out / "configs.json", configs)
    write_json_atomic(out / "results.json", {"budget": budget, "command": command, "timing": timing, **data})
    print("\n".join(lines))
    return data
