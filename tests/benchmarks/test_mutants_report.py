"""make mutants' bookkeeping (no mutation run): the slow tests' pass over the survivors and the
report's counts."""

import json
import subprocess
import sys

from benchmarks import mutants

STATUSES = {
    "vtsrl.learner.x_a__mutmut_1": "killed",
    "vtsrl.learner.x_a__mutmut_2": "timeout",
    "vtsrl.learner.x_a__mutmut_3": mutants.SLOW_KILLED,
    "vtsrl.learner.x_a__mutmut_4": "survived",
    "vtsrl.sac.x_b__mutmut_1": "killed",
    "vtsrl.sac.x_b__mutmut_2": "no tests",
    "vtsrl.sac.x_b__mutmut_3": "not checked",
}


def test_the_report_counts_slow_kills_as_kills_and_names_them_apart(tmp_path):
    """4 killed of 5 tested (80 %), 3 by the fast tests (60 %); learner 3 of 4, sac 1 of 1. Catches
    a slow kill counted as a survivor or left out of the tested, and the modules' rows mixed up."""
    path = tmp_path / "report.md"
    summary = mutants.write_report(
        path,
        STATUSES,
        {"vtsrl.learner.x_a__mutmut_4": "- a\n+ b"},
        ["learner", "sac"],
        ["tests/t.py"],
        120.0,
        {"vtsrl.learner.x_a__mutmut_4": "Equivalent: because."},
        workers=2,
        slow_tests=["tests/slow.py"],
    )
    assert (summary["killed"], summary["tested"], summary["survived"]) == (4, 5, ["vtsrl.learner.x_a__mutmut_4"])
    text = path.read_text()
    assert "**Score: 4 of 5 tested mutants killed (80.0 %)**, 3 (60.0 %) by the fast tests, 1 more by the slow" in text
    assert "| learner | 4 | 1 | 1 | 1 | 1 | 0 | 0 | 0 | 75.0 % | yes |" in text
    assert "| sac | 3 | 1 | 0 | 0 | 0 | 1 | 1 | 0 | 100.0 % | no |" in text
    assert "2 worker(s), 2 min" in text and "`tests/slow.py`" in text
    assert "Equivalent: because." in text and "+ b" in text


def test_a_report_of_an_earlier_runs_survivors_says_so_and_credits_no_fast_test(tmp_path):
    """A copy made only to give an earlier run's survivors to the slow tests: the header says they
    went to the slow tests alone, without a fast-test share (no fast test ran on that copy)."""
    path = tmp_path / "report.md"
    statuses = {"vtsrl.learner.x_a__mutmut_3": mutants.SLOW_KILLED, "vtsrl.learner.x_a__mutmut_4": "survived"}
    summary = mutants.write_report(
        path, statuses, {}, ["learner"], ["tests/t.py"], 60.0, {}, slow_tests=["tests/slow.py"], survivors_only=True
    )
    text = path.read_text()
    assert (summary["killed"], summary["tested"]) == (1, 2)
    assert "only the survivors of an earlier run's fast tests" in text and "given to `tests/slow.py` alone" in text
    assert "by the fast tests" not in text and "`tests/t.py`" not in text


def test_slow_tests_run_once_per_survivor_with_it_switched_on_and_the_results_kept(tmp_path):
    """A slow test that fails only when MUTANT_UNDER_TEST names the 'bad' mutant: it is killed,
    the other survives, two at a time; a second pass reuses the stored results instead of running them
    again. Catches the mutant's name not reaching the test's process, results not kept, and results
    of parallel runs crossed (each mutant's status is its own)."""
    (tmp_path / "work" / "mutants").mkdir(parents=True)
    (tmp_path / "work" / "mutants" / "test_slow.py").write_text(
        "import os\n\ndef test_slow():\n    assert os.environ['MUTANT_UNDER_TEST'] != 'm.bad'\n"
    )
    (tmp_path / "tool").mkdir()
    results_file = tmp_path / "work" / "slow.json"
    out = mutants.run_slow_tests(
        tmp_path / "work", tmp_path / "tool", ["m.bad", "m.good"], ["test_slow.py"], results_file, workers=2
    )
    assert {k: v["status"] for k, v in out.items()} == {"m.bad": "killed", "m.good": "survived"}
    assert json.loads(results_file.read_text()) == out
    results_file.write_text(json.dumps({k: {**v, "status": "kept"} for k, v in out.items()}))
    again = mutants.run_slow_tests(
        tmp_path / "work", tmp_path / "tool", ["m.bad", "m.good"], ["test_slow.py"], results_file
    )
    assert {v["status"] for v in again.values()} == {"kept"}


def test_slow_tests_skip_the_survivors_already_shown_equivalent():
    """Only survivors go to the slow tests, and of those only the ones no reason calls equivalent.
    Catches a killed or untested mutant sent to the slow tests, or an equivalent one run for minutes."""
    reasons = {
        "vtsrl.learner.x_a__mutmut_4": "Equivalent: because.",
        "vtsrl.learner.x_a__mutmut_5": "Not equivalent: a gap.",
    }
    statuses = {**STATUSES, "vtsrl.learner.x_a__mutmut_5": "survived", "vtsrl.learner.x_a__mutmut_6": "survived"}
    assert mutants.slow_test_candidates(statuses, reasons) == [
        "vtsrl.learner.x_a__mutmut_5",
        "vtsrl.learner.x_a__mutmut_6",
    ]


def test_survivors_of_a_gone_copy_are_read_from_the_reasons_that_only_names():
    """A new copy's mutants were never tested: the slow tests get those --reasons lists (the earlier
    run's survivors) that an --only pattern names, less the equivalent ones. Catches an unlisted
    (killed) mutant sent to the slow tests, a pattern ignored, and an equivalent one run for minutes."""
    names = ["vtsrl.learner.x_a__mutmut_1", "vtsrl.learner.x_a__mutmut_4", "vtsrl.learner.x_a__mutmut_5"]
    names += ["vtsrl.learner.x_a__mutmut_6", "vtsrl.sac.x_b__mutmut_7"]
    reasons = {
        "vtsrl.learner.x_a__mutmut_4": "Equivalent: because.",
        "vtsrl.learner.x_a__mutmut_5": "Multi-device only: a gap the slow test may see.",
        "vtsrl.learner.x_a__mutmut_6": "Multi-device only: another.",
        "vtsrl.sac.x_b__mutmut_7": "Multi-device only: a third.",
    }
    assert mutants.listed_survivors(names, reasons, ["vtsrl.learner.*"]) == [
        "vtsrl.learner.x_a__mutmut_5",
        "vtsrl.learner.x_a__mutmut_6",
    ]
    assert mutants.listed_survivors(names, reasons, ["*_6", "vtsrl.sac.*"]) == [
        "vtsrl.learner.x_a__mutmut_6",
        "vtsrl.sac.x_b__mutmut_7",
    ]


def test_a_runs_modules_and_fast_tests_are_read_back_from_the_setup_cfg_it_wrote(tmp_path):
    """A later --report-only or --slow-only names the modules and tests the run used, from the one
    setup.cfg mutmut ran with. Catches the two drifting apart (a report naming today's test list, or
    every module, for a run of one)."""
    (tmp_path / "setup.cfg").write_text(mutants.setup_cfg(["scheduler", "replay"], ["tests/a.py", "tests/b.py"]))
    assert mutants.mutated_modules_of(tmp_path) == ["scheduler", "replay"]
    assert mutants.fast_tests_of(tmp_path) == ["tests/a.py", "tests/b.py"]
    assert mutants.mutated_modules_of(tmp_path / "nowhere") == []


def test_the_fast_set_leaves_out_just_the_whole_runs_and_learning_tests():
    """The tests of TESTS that -k LEFT_OUT deselects, against a list written by hand. Catches a
    keyword that matches a test by accident (a test named '..._learns_nothing' once fell to the
    keyword 'learns', so mutmut never ran it against the function it guards)."""
    collect = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", *mutants.TESTS]
    every = subprocess.run(collect, cwd=mutants.ROOT, capture_output=True, text=True, check=True).stdout
    kept = subprocess.run(
        [*collect, "-k", mutants.left_out_keyword()], cwd=mutants.ROOT, capture_output=True, text=True
    ).stdout
    names = {line.strip() for line in every.splitlines() if "::" in line}
    left_out = names - {line.strip() for line in kept.splitlines() if "::" in line}
    assert left_out == {
        "tests/vtsrl/test_learner.py::test_learns_an_easy_variant",
        "tests/vtsrl/test_learner.py::test_relabeling_learner_trains_with_finite_losses",
        "tests/vtsrl/test_learner.py::test_relabeled_task_reward_with_the_true_goal_reproduces_the_env_reward",
        "tests/vtsrl/test_sac_update.py::test_probe_the_update_learns_a_one_step_task_in_seconds",
        "tests/vtsrl/test_clean_success.py::test_an_arc_that_clips_a_region_is_charged_only_when_arcs_are_judged",
    }
