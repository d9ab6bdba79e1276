"""experiments/paper/sac_discount.py: a seed counts as staying at the bar only when its last five
evaluations all pass both thresholds (clean overall and on every goal), and the first evaluation
at the bar is the first that passes both."""

from experiments.paper.sac_discount import seed_summary


def _rows(pairs):
    return [
        {"env_steps": 1000 * i, "eval_clean_success": c, "eval_clean_min_goal_success": g}
        for i, (c, g) in enumerate(pairs)
    ]


def test_a_peak_is_not_a_plateau():
    rows = _rows([(0.5, 0.0), (1.0, 1.0), (0.95, 0.8), (0.6, 0.0), (0.92, 0.8), (0.97, 0.9), (0.99, 1.0)])
    s = seed_summary(rows)
    assert s["first_at_bar"] == 1000 and s["stays_at_bar"] is False and s["last_clean_min"] == 0.6
    assert (s["final_clean"], s["final_worst_goal"], s["env_steps"]) == (0.99, 1.0, 6000)


def test_the_worst_goal_counts_and_five_at_the_bar_stay():
    goal_short = _rows([(0.95, 0.5)] * 6)
    assert seed_summary(goal_short)["first_at_bar"] is None and not seed_summary(goal_short)["stays_at_bar"]
    steady = _rows([(0.2, 0.0)] + [(0.9, 0.75)] * 5)
    assert seed_summary(steady)["stays_at_bar"] and seed_summary(steady)["first_at_bar"] == 1000
    assert not seed_summary(steady[2:])["stays_at_bar"]  # four evaluations are not five


def test_the_report_names_each_arms_n_step(tmp_path):
    """An arm trained with n-step returns says so in its row; one recorded before the field existed
    reads as 1-step."""
    import json

    from experiments.paper.sac_discount import markdown, study

    for name, extra in (("sac_20hz", {"n_step": 3}), ("sac_60hz", {})):
        folder = tmp_path / name
        folder.mkdir()
        config = {"hz": float(name[4:6]), "discount": "per_second", "gamma": 0.95, "total_steps": 5000, **extra}
        sweep = {"field": "gamma", "values": [0.85]}
        (folder / "config.json").write_text(json.dumps({"config": config, "sweep": sweep}))
        rows = [{"seed": 0, **r} for r in _rows([(0.5, 0.0), (0.95, 0.8)])]
        (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    result = study(tmp_path)
    assert (result["sac_20hz"]["n_step"], result["sac_60hz"]["n_step"]) == (3, 1)
    text = markdown(result)
    assert "| sac_20hz | per_second, 0.85, 3 |" in text and "| sac_60hz | per_second, 0.85, 1 |" in text
