"""The paper reproduction's statistics against independent computations, and its pipeline on a
tiny budget: one vmapped sweep holds MOSEAC and MOSEAC without alpha_max, told apart by value."""

import math

import numpy as np
import pytest
from scipy import stats as scipy_stats
from tiny_config import TINY

from experiments.paper import report, run, stats
from experiments.paper.arms import SAC_RETURNS
from vtsrl.config import Config
from vtsrl.sweep import Sweep


def test_descriptives_match_numpy_and_scipy():
    x = np.random.default_rng(0).gamma(3.0, 2.0, size=57)
    d = stats.descriptives(x)
    assert d["N"] == 57
    assert d["mean"] == pytest.approx(np.mean(x))
    assert d["SD"] == pytest.approx(np.std(x, ddof=1))
    assert d["SE"] == pytest.approx(scipy_stats.sem(x))
    assert d["COV"] == pytest.approx(scipy_stats.variation(x, ddof=1))
    assert math.isnan(stats.descriptives([])["mean"])


def _brute_force_w_plus(d):
    """Sum of the ranks (1-based, ties averaged) of |d| over the positive d, by counting."""
    d = d[d != 0]
    a = np.abs(d)
    ranks = np.array([np.sum(a < v) + (np.sum(a == v) + 1) / 2 for v in a])
    return ranks[d > 0].sum()


@pytest.mark.parametrize("ties", [False, True])
def test_wilcoxon_w_z_and_p_agree_with_independent_forms(ties):
    rng = np.random.default_rng(1)
    a = rng.normal(10, 4, size=80)
    b = a + rng.normal(0.8, 2.0, size=80)
    if ties:  # integer energies, like actions per task: many equal |differences| and some zeros
        a, b = np.round(a), np.round(b)
    result = stats.wilcoxon_signed_rank(a, b)
    d = a - b
    assert result["n"] == int(np.sum(d != 0))
    assert result["W"] == pytest.approx(_brute_force_w_plus(d))
    # scipy's one-sided statistic is the positive rank sum too
    assert result["W"] == pytest.approx(scipy_stats.wilcoxon(a, b, alternative="greater").statistic)
    # a is smaller: the positive ranks are few, z is negative and its two-sided p is scipy's
    assert result["z"] < -2
    assert 2 * scipy_stats.norm.sf(abs(result["z"])) == pytest.approx(result["p"], rel=1e-6)


def test_shapiro_wilk_is_on_the_differences_and_paired_keeps_tasks_both_solved():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=40), rng.normal(size=40)
    assert stats.shapiro_wilk(a, b)["W"] == pytest.approx(scipy_stats.shapiro(a - b).statistic)
    first = {"success": np.array([1, 1, 0, 1]), "steps": np.array([5.0, 6.0, 7.0, 8.0])}
    second = {"success": np.array([1, 0, 1, 1]), "steps": np.array([9.0, 9.0, 9.0, 3.0])}
    x, y = stats.paired(first, second, "steps")
    np.testing.assert_array_equal(x, [5.0, 8.0])
    np.testing.assert_array_equal(y, [9.0, 3.0])


def _fake_run(seed, success, steps, time, rate):
    return (
        seed,
        {
            "clean_success_rate": rate,
            "clean_min_goal_success": 0.5,
            "per_task": {"success": success, "steps": steps, "time": time},
        },
        "policies/x.npz",
        None,
    )


def test_tables_pool_seeds_and_pair_by_seed_and_task():
    rng = np.random.default_rng(3)
    arms = {}
    for arm, shift in (("moseac", 0.0), ("seac", 2.0)):
        arms[arm] = [
            _fake_run(s, np.ones(10), rng.integers(5, 15, 10) + shift, rng.uniform(2, 6, 10), 1.0) for s in (0, 1)
        ]
    lines, data = report.tables(arms, run.LABELS)
    pooled_moseac = np.concatenate([r[1]["per_task"]["steps"] for r in arms["moseac"]])
    pooled_seac = np.concatenate([r[1]["per_task"]["steps"] for r in arms["seac"]])
    assert data["descriptives"]["moseac_energy"]["N"] == 20
    assert data["descriptives"]["moseac_energy"]["mean"] == pytest.approx(pooled_moseac.mean())
    test = data["tests"]["energy_moseac_vs_seac"]["wilcoxon"]
    assert test["W"] == pytest.approx(_brute_force_w_plus(pooled_moseac - pooled_seac))
    times = np.concatenate([r[1]["per_task"]["time"] for r in arms["moseac"]])
    assert data["actions_per_second"]["moseac"] == pytest.approx(pooled_moseac.sum() / times.sum())
    assert any("35, -7.904" in line for line in lines)  # the paper's figures stand beside ours


@pytest.mark.slow
def test_tiny_moseac_sweep_gives_both_arms(tmp_path):
    # the shared tiny config, with the default's demonstrations: the arms' own settings stand
    tiny = dict(TINY, demo_fraction=Config().demo_fraction, total_steps=8 * 60)
    run.train_all("quick", tmp_path, only=["moseac"], extra=tiny, progress=False)
    arms = run.arm_runs(tmp_path)
    assert sorted(arms) == ["moseac", "moseac_no_alpha_max"]
    assert [r[0] for r in arms["moseac"]] == list(run.SEEDS)
    assert all(len(r[1]["per_task"]["success"]) == 16 for r in arms["moseac_no_alpha_max"])
    # a second call finds the sweep finished and trains nothing
    assert run.train_all("quick", tmp_path, only=["moseac"], extra=tiny, progress=False) == {}
    # nor does it take the finished sweep for an arm declared otherwise now
    with pytest.raises(SystemExit, match="batch_size = 32"):
        run.train_all("quick", tmp_path, only=["moseac"], extra=dict(tiny, batch_size=64), progress=False)


def test_a_finished_sweep_stands_for_its_arm_only_with_the_arms_config(tmp_path):
    """Catches a comparison that reuses sweeps trained with an earlier config of their arm (the
    report would name today's config beside yesterday's runs)."""
    import json

    config = run.base_config("sac", {"hz": 20.0, **SAC_RETURNS[20.0]}, 200_000)
    recorded = dict(config.to_dict(), n_step=1)
    (tmp_path / "config.json").write_text(json.dumps({"config": recorded, "sweep": {}}))
    with pytest.raises(SystemExit, match=r"n_step = 1 \(the arm now: 3\)"):
        run.check_same_config(tmp_path, config)
    (tmp_path / "config.json").write_text(json.dumps({"config": config.to_dict(), "sweep": {}}))
    run.check_same_config(tmp_path, config)
    # a config recorded before a field existed reads with the value it ran with (config_from_dict)
    older = {k: v for k, v in config.to_dict().items() if k != "n_step"}
    (tmp_path / "config.json").write_text(json.dumps({"config": older, "sweep": {}}))
    with pytest.raises(SystemExit, match="n_step"):
        run.check_same_config(tmp_path, config)
    # nor does a sweep over other values of the swept field, or other seeds
    swept = {"field": "gamma", "values": [0.85], "seeds": [0, 1, 2], "groups": 1, "group_size": 3}
    (tmp_path / "config.json").write_text(json.dumps({"config": config.to_dict(), "sweep": swept}))
    run.check_same_config(tmp_path, config, Sweep("gamma", (0.85,), (0, 1, 2)))
    with pytest.raises(SystemExit, match=r"sweep values = \[0.85\] \(the arm now: \[0.9\]\)"):
        run.check_same_config(tmp_path, config, Sweep("gamma", (0.9,), (0, 1, 2)))
    with pytest.raises(SystemExit, match=r"sweep seeds = \[0, 1, 2\] \(the arm now: \[0, 1\]\)"):
        run.check_same_config(tmp_path, config, Sweep("gamma", (0.85,), (0, 1)))


def test_the_planner_stands_beside_the_learners_in_the_tables_unpaired():
    """The report's planner arm: the map-aware planner on the sweep's env and evaluation tasks, its
    success counted clean (a line touched on the chord or the arc fails the task), in the success
    and descriptive tables, and left out of the paired tests (it has no seeds to pair by)."""
    from vtsrl.config import Config

    config = {
        **Config(dynamics="kinematic", eval_tasks=16).to_dict(),
        "swept": "alpha_max",
        "values": [3.0],
        "seeds": [0],
    }
    planners, labels, _ = report.planner_arms({"moseac": config})
    assert list(planners) == ["planner"]
    ((seed, evaluation, _, _),) = planners["planner"]
    per_task = evaluation["per_task"]
    clean = (
        (np.asarray(per_task["plain_success"]) > 0)
        & (np.asarray(per_task["line_steps"]) == 0)
        & (np.asarray(per_task["arc_line_steps"]) == 0)
    )
    np.testing.assert_array_equal(np.asarray(per_task["success"]) > 0, clean)
    assert len(per_task["success"]) == 16 and evaluation["clean_success_rate"] == pytest.approx(clean.mean())
    assert evaluation["clean_success_rate"] >= 0.9  # it knows the map: a broken score or judge fails here
    rng = np.random.default_rng(4)
    arms = {
        "moseac": [_fake_run(s, np.ones(16), rng.integers(3, 9, 16), rng.uniform(1, 3, 16), 1.0) for s in (0, 1)],
        **planners,
    }
    lines, data = report.tables(arms, {**run.LABELS, **labels})
    assert data["descriptives"]["planner_energy"]["N"] == int(clean.sum())
    assert data["descriptives"]["planner_energy"]["mean"] == pytest.approx(
        np.asarray(per_task["steps"], float)[clean].mean()
    )
    assert not any("planner" in name for name in data["tests"])
    assert any(line.startswith("| map-aware planner (variable-time) |") for line in lines)


def test_pareto_front_is_the_points_no_other_beats_in_both():
    rng = np.random.default_rng(0)
    cloud = rng.uniform(0, 1, (40, 2))
    points = {f"p{i}": tuple(p) for i, p in enumerate(cloud)}
    points["nan"] = (float("nan"), 0.0)  # an arm with no clean task is no point at all
    front = report.pareto_front(points)
    # independent: sorted by energy, a point is on the front iff its time is below every earlier one's
    order = np.argsort(cloud[:, 0])
    expected, best = [], np.inf
    for i in order:
        if cloud[i, 1] < best:
            expected.append(f"p{i}")
            best = cloud[i, 1]
    assert front == expected


def test_per_goal_table_counts_clean_tasks_per_goal_over_seeds():
    goals = {"(1, 1)": {}, "(2, 2)": {}}
    runs = []
    for seed in (0, 1):
        goal_index = np.array([0, 0, 1, 1, 1])
        success = np.array([1, 0, 1, 1, 0]) if seed == 0 else np.array([1, 1, 0, 0, 0])
        steps = np.arange(5) + 10 * seed
        runs.append(
            (
                seed,
                {
                    "per_goal": goals,
                    "per_task": {"goal_index": goal_index, "success": success, "steps": steps, "time": steps / 4},
                },
                None,
                None,
            )
        )
    _, data = report.per_goal_table({"moseac": runs}, run.LABELS)
    g0, g1 = data["moseac"]["(1, 1)"], data["moseac"]["(2, 2)"]
    assert g0["tasks"] == 4 and g0["clean_success"] == pytest.approx(3 / 4)
    assert g0["actions"] == pytest.approx(np.mean([0, 10, 11]))
    assert g1["clean_success"] == pytest.approx(2 / 6) and g1["seconds"] == pytest.approx(np.mean([2, 3]) / 4)


def test_bar_table_says_which_seeds_stay_at_the_bar_over_their_last_five_evaluations():
    """Catches a comparison that counts a seed's peak as its result: a seed that dips once in its
    last five evaluations does not stay, one whose five are all at the bar does, and rows of other
    arms or without an evaluation are not read."""

    def evaluation(seed, steps, clean, worst):
        return {"seed": seed, "env_steps": steps, "eval_clean_success": clean, "eval_clean_min_goal_success": worst}

    steady = [evaluation(0, 1000 * k, c, 1.0) for k, c in enumerate([0.5, 0.92, 0.95, 1.0, 0.97, 0.99, 1.0])]
    dips = [(0.6, 0.5), (0.95, 0.8), (1.0, 1.0), (0.93, 0.0), (1.0, 1.0), (0.99, 1.0)]  # one goal missed whole
    dipping = [evaluation(1, 1000 * k, c, w) for k, (c, w) in enumerate(dips)]
    training_row = {"seed": 0, "env_steps": 500, "train_return": 1.0}
    metrics = {"sac_60hz": steady + dipping[::-1] + [training_row], "moseac_psi1e-2": steady}
    lines, data = report.bar_table(metrics, run.LABELS)
    assert set(data) == {"sac_60hz"}
    assert data["sac_60hz"]["0"]["stays_at_bar"] and data["sac_60hz"]["0"]["first_at_bar"] == 1000
    assert not data["sac_60hz"]["1"]["stays_at_bar"]
    assert data["sac_60hz"]["1"]["first_at_bar"] == 1000  # read in env-step order, not file order
    assert data["sac_60hz"]["1"]["last_clean_min"] == 0.93 and data["sac_60hz"]["1"]["final_clean"] == 0.99
    assert "| SAC 60 Hz | 1 | 0.99 (1.00) | 0.93 | 1,000 | no |" in lines
