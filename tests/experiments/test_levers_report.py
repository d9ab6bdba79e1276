"""The lever screen's report reads run folders as the trainer writes them: the bar is clean success
>= 0.9 with every goal >= 0.75 on the same evaluation, and rows past the budget are not counted."""

import json

from experiments.learnability import levers


def _run(folder, evaluations):
    folder.mkdir(parents=True)
    rows = []
    for steps, clean, worst in evaluations:
        rows.append({"iteration": steps // 16, "env_steps": steps - 2000})  # a chunk row between evaluations
        rows.append(
            {
                "iteration": steps // 16,
                "env_steps": steps,
                "eval_clean_success": clean,
                "eval_clean_min_goal_success": worst,
                "eval_energy": 5.0,
            }
        )
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_the_table_counts_the_bar_per_seed_within_the_budget(tmp_path):
    runs = tmp_path / "runs"
    # seed 0 reaches the bar at 50,000; seed 1 has 0.95 overall but a goal at 0.5 (not the bar), then
    # reaches it only after the budget
    _run(runs / "default-s0", [(34_000, 0.5, 0.0), (50_000, 0.9, 0.75), (66_000, 0.97, 0.9)])
    _run(runs / "default-s1", [(34_000, 0.6, 0.0), (66_000, 0.95, 0.5), (98_000, 1.0, 1.0)])
    _run(runs / "no_demonstrations-s0", [(34_000, 0.2, 0.0), (66_000, 0.3, 0.0)])
    table = levers.report(out_dir=tmp_path / "out", runs=runs, horizon=82_000)
    rows = {line.split(" | ")[0].strip("| "): line for line in table.splitlines() if line.startswith("| ")}
    assert "| 0.97, 0.95 | 0.90, 0.50 |" in rows["default"]
    assert "| 50,000, -- | 1 of 2 |" in rows["default"]
    assert "| 0.30 | 0.00 |" in rows["no_demonstrations"] and "| -- | 0 of 1 |" in rows["no_demonstrations"]
    assert "no_layer_norm" not in rows  # a lever without runs is left out
    assert (tmp_path / "out" / "curves.png").stat().st_size > 0
