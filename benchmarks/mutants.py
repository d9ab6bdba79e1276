"""Mutation testing of the learner: `make mutants` (or `python benchmarks/mutants.py`).

mutmut 3 mutates the modules named below one small change at a time (an operator, a constant, a
comparison, an argument dropped) and runs the fast tests that reach the mutated function against
each; a mutant the tests do not fail on "survives". The score is killed / tested, and every
survivor is written to the report with its diff, for a person to judge (an equivalent mutant, or a
gap to close with a test).

It works on a copy of the committed tree (`git archive HEAD`), never in the checkout, so the
checkout's files are never mutated. mutmut is installed into a folder of its own inside that copy
and appended to sys.path (the project's venv, its pytest included, stays first). Workers are
forked from mutmut's fork server after `jax` is imported but before any computation: a process
that has run XLA is not safe to fork. One worker by default (`--workers`).
"""

import argparse
import concurrent.futures
import configparser
import json
import os
import re
import shutil
import subprocess
import sys
import time
from fnmatch import fnmatch
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MUTMUT = "mutmut==3.10.0"
MODULES = ("sac", "networks", "scheduler", "replay", "learner", "algorithms", "evaluation")
# The fast tests of the learner. Left out (-k): whole training runs (train() end to end, resume,
# learning, stop signals), each minutes per mutant on one core; the learning tests run in make test.
# Fastest first does not matter (mutmut orders each mutant's tests by their measured time); a file
# here costs its run time twice at the start (stats and clean run), and then only for the mutants of
# functions its tests reach.
TESTS = (
    "tests/vtsrl/test_replay.py",
    "tests/vtsrl/test_algorithms.py",
    "tests/vtsrl/test_evaluation_mutants.py",
    "tests/vtsrl/test_learner_parts.py",
    "tests/vtsrl/test_learner_chunk.py",
    "tests/vtsrl/test_learner_keys.py",
    "tests/vtsrl/test_sac_update.py",
    "tests/vtsrl/test_scheduler.py",
    "tests/vtsrl/test_evaluator.py",
    "tests/vtsrl/test_learner.py",
    "tests/vtsrl/test_learner_batches.py",
    "tests/vtsrl/test_clean_success.py",
    "tests/vtsrl/test_update_order.py",
)
LEFT_OUT = (
    "end_to_end",
    "resume_is_bit_exact",
    "another_config",
    "relabeling_learner",
    # whole names where a word would match more (-k takes substrings): the learning tests
    "test_learns_an_easy_variant",
    "test_probe_the_update_learns_a_one_step_task",
    "stop_signal",
    # the env's own checks in those files (they reach none of the modules mutated here), tens
    # of seconds each in the stats and clean runs
    "clips_a_region",
    "reproduces_the_env_reward",
)
# Slow tests run only against the mutants the fast tests leave alive, one process per mutant, after
# mutmut: the multi-device learner (two virtual host devices in a child process, minutes), which the
# fast tests on one device cannot reach.
SLOW_TESTS = ("tests/vtsrl/test_multidevice.py::test_two_devices_match_and_devices_1_is_the_plain_program",)
# What the mutated copy imports (mutmut's trampoline) without mutmut's own pytest shadowing the venv's:
# a folder of links to these packages alone goes on the slow tests' PYTHONPATH (a child process the
# test starts imports the mutated code too, so it must find the trampoline from the environment).
TRAMPOLINE_PACKAGES = ("mutmut", "libcst")
# Imported by the fork server before it forks workers (imports only: no XLA computation yet).
PRELOAD = ("numpy", "scipy.stats", "jax", "jax.numpy", "flax.linen", "optax", "hypothesis", "orbax.checkpoint")


def left_out_keyword() -> str:
    """pytest's -k expression that leaves LEFT_OUT out of the fast set."""
    return " and ".join(f"not {name}" for name in LEFT_OUT)


def setup_cfg(modules, tests) -> str:
    lines = "\n    ".join
    keyword = left_out_keyword()
    return f"""[mutmut]
source_paths = vtsrl/
only_mutate =
    {lines(f"vtsrl/{m}.py" for m in modules)}
also_copy =
    envs/
    train/
    benchmarks/
    experiments/
pytest_add_cli_args_test_selection =
    {lines(tests)}
pytest_add_cli_args =
    -x
    -q
    -p
    no:cacheprovider
    -k
    {keyword}
process_isolation = forkserver
forkserver_warmup = import
preload_modules =
    {lines(PRELOAD)}
"""


def extract_head(into: Path, *paths: str) -> None:
    """HEAD's committed files (all, or only `paths`) written into `into`."""
    archive = subprocess.run(["git", "archive", "HEAD", *paths], cwd=ROOT, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)


def _run_setting(work: Path, option: str) -> list:
    """One list option of the setup.cfg a run in `work` gave mutmut (empty if there is none)."""
    parser = configparser.ConfigParser()
    parser.read(work / "setup.cfg")
    return parser.get("mutmut", option, fallback="").split()


def fast_tests_of(work: Path) -> list:
    """The fast tests a run in `work` gave mutmut, read from the setup.cfg it ran with."""
    return _run_setting(work, "pytest_add_cli_args_test_selection")


def mutated_modules_of(work: Path) -> list:
    """The modules a run in `work` mutated, read from the setup.cfg it ran with."""
    return [Path(p).stem for p in _run_setting(work, "only_mutate")]


def new_work_copy(work: Path, head: str) -> None:
    """`work` emptied and filled with HEAD's committed files, the commit named in it."""
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    extract_head(work)
    (work / ".mutated-commit").write_text(head)


def install_mutmut(tool_dir: Path) -> None:
    if not (tool_dir / "mutmut").exists():
        subprocess.run(
            [sys.executable, "-m", "pip", "install", "--quiet", "--target", str(tool_dir), MUTMUT], check=True
        )


def compile_cache_env(work: Path) -> dict:
    """JAX's persistent compilation cache, shared by every mutant's tests: a program whose HLO a
    mutant leaves unchanged (the env, the references, every branch the mutant is not in) is loaded,
    not compiled again. A mutant that changes a program changes its HLO, so it is always compiled.
    tests/conftest.py sets the same, but too late here: mutmut's workers import jax before it runs,
    and jax reads these when it is imported."""
    return {
        "JAX_COMPILATION_CACHE_DIR": str(work / ".jax-compilation-cache"),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
        "JAX_COMPILATION_CACHE_MAX_SIZE": "-1",
    }


def mutmut(work: Path, tool_dir: Path, *args, capture=False):
    # appended, not prepended: the venv's own pytest and friends stay the ones imported
    code = f"import sys; sys.path.append({str(tool_dir)!r}); from mutmut.__main__ import cli; cli()"
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", **compile_cache_env(work))
    return subprocess.run(
        [sys.executable, "-c", code, *args], cwd=work, env=env, check=not capture, capture_output=capture, text=True
    )


def generate_mutants(work: Path, tool_dir: Path, workers: int) -> None:
    """mutmut's mutants of `work` written into work/mutants, none of them tested: the first steps of
    `mutmut run` (its command line has no way to stop there; mutmut is pinned to one version)."""
    code = (
        f"import os, sys; sys.path.append({str(tool_dir)!r}); from mutmut import __main__ as m; "
        "m.set_mutant_under_test('mutant_generation'); m.config(); "
        "os.makedirs(m.get_mutants_dir(), exist_ok=True); m.copy_src_dir(); m.copy_also_copy_files(); "
        f"m.setup_source_paths(); m.store_lines_covered_by_tests(); m.create_mutants({workers})"
    )
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    subprocess.run([sys.executable, "-c", code], cwd=work, env=env, check=True)


def trampoline_path(tool_dir: Path) -> Path:
    """A folder holding links to TRAMPOLINE_PACKAGES (and their metadata) from tool_dir."""
    folder = tool_dir.parent / "vtsrl-mutmut-trampoline"
    folder.mkdir(exist_ok=True)
    for package in TRAMPOLINE_PACKAGES:
        for source in [tool_dir / package, *tool_dir.glob(f"{package}-*.dist-info")]:
            link = folder / source.name
            if source.exists() and not link.is_symlink():
                link.symlink_to(source)
    return folder


def slow_test_candidates(statuses: dict, reasons: dict) -> list:
    """The survivors a slow test could still kill: those not already shown equivalent (no test can
    tell an equivalent mutant apart, and each slow run costs minutes)."""
    return sorted(
        n for n, st in statuses.items() if st == "survived" and not reasons.get(n, "").startswith("Equivalent")
    )


def listed_survivors(names, reasons: dict, patterns) -> list:
    """Of `names`, the survivors of an earlier run as `reasons` lists them (it holds a reason for
    every survivor), that `patterns` name, less those shown equivalent."""
    return sorted(
        n
        for n in names
        if n in reasons and any(fnmatch(n, p) for p in patterns) and not reasons[n].startswith("Equivalent")
    )


def run_slow_tests(work: Path, tool_dir: Path, names, tests, results_file: Path, workers: int = 1) -> dict:
    """{mutant: "killed" | "survived"} of `tests` run against each of `names` in the mutated copy,
    one pytest process each (mutmut's switch: MUTANT_UNDER_TEST names the active mutant), `workers`
    at a time. Results are written as each mutant ends and kept: a stopped pass goes on where it was."""
    results = json.loads(results_file.read_text()) if results_file.exists() else {}
    env = dict(
        os.environ, PYTHONPATH=str(trampoline_path(tool_dir)), PYTHONDONTWRITEBYTECODE="1", **compile_cache_env(work)
    )
    command = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
    # the unmutated code must pass, or a failure would say nothing about a mutant
    clean = subprocess.run(command, cwd=work / "mutants", env=dict(env, MUTANT_UNDER_TEST=""), capture_output=True)
    if clean.returncode:
        sys.exit(f"the slow tests fail on the unmutated copy:\n{clean.stdout.decode()[-3000:]}")

    def run_one(name):
        started = time.perf_counter()
        proc = subprocess.run(command, cwd=work / "mutants", env=dict(env, MUTANT_UNDER_TEST=name), capture_output=True)
        return name, proc.returncode, time.perf_counter() - started

    with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
        pending = [pool.submit(run_one, name) for name in names if name not in results]
        for done in concurrent.futures.as_completed(pending):  # written here only: one writer
            name, returncode, seconds = done.result()
            results[name] = {"status": "survived" if returncode == 0 else "killed", "seconds": round(seconds, 1)}
            results_file.write_text(json.dumps(results, indent=2, sort_keys=True))
            print(f"{name}: {results[name]['status']} by the slow tests ({results[name]['seconds']} s)", flush=True)
    return results


def parse_results(text: str) -> dict:
    """{mutant name: status} from `mutmut results --all true`."""
    out = {}
    for line in text.splitlines():
        m = re.match(r"\s+(\S+): (.+)$", line)
        if m:
            out[m.group(1)] = m.group(2).strip()
    return out


SLOW_KILLED = "killed by slow tests"  # a fast-test survivor that a slow test fails on


def write_report(
    path: Path,
    statuses: dict,
    diffs: dict,
    modules,
    tests,
    seconds: float,
    reasons: dict,
    notes: str = "",
    commit: str = "?",
    workers: int = 1,
    slow_tests=(),
    survivors_only: bool = False,
) -> dict:
    by_module = {}
    for name, status in statuses.items():
        module = name.split(".")[1] if name.startswith("vtsrl.") else name.split(".")[0]
        by_module.setdefault(module, {}).setdefault(status, 0)
        by_module[module][status] += 1
    fast_killed = sum(1 for s in statuses.values() if s in ("killed", "timeout"))
    slow_killed = sum(1 for s in statuses.values() if s == SLOW_KILLED)
    killed = fast_killed + slow_killed
    survived = sorted(n for n, s in statuses.items() if s == "survived")
    untested = sorted(n for n, s in statuses.items() if s == "no tests")
    tested = killed + len(survived)
    score = 100.0 * killed / tested if tested else float("nan")
    fast_score = 100.0 * fast_killed / tested if tested else float("nan")
    lines = [
        "# Mutation testing of the learner (`make mutants`)",
        "",
        f"mutmut 3 ({MUTMUT}) over `vtsrl/{{{','.join(modules)}}}.py` at commit `{commit}`"
        + (
            ": only the survivors of an earlier run's fast tests (listed with their reasons in "
            f"mutants-reasons.json), given to {', '.join(f'`{t}`' for t in slow_tests)} alone"
            if survivors_only
            else f", tests: {', '.join(f'`{t}`' for t in tests)} without whole training runs (`-k` leaves "
            f"out {', '.join(LEFT_OUT)})"
            + (
                f"; then, against the fast tests' survivors only, {', '.join(f'`{t}`' for t in slow_tests)}"
                if slow_tests
                else ""
            )
        )
        + f". {time.strftime('%Y-%m-%d')}, {workers} worker(s)"
        + (f", {seconds / 60:.0f} min." if seconds == seconds else "."),
        "",
        f"**Score: {killed} of {tested} tested mutants killed ({score:.1f} %)**"
        + (
            f", {fast_killed} ({fast_score:.1f} %) by the fast tests, {slow_killed} more by the slow tests"
            if slow_tests and not survivors_only
            else ""
        )
        + f"; {len(untested)} mutants reached by no selected test (not in the score).",
        "",
        "| module | mutants | killed | killed by slow tests | survived | timeout | no tests | not run | other | score "
        "| complete |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for module in sorted(by_module):
        c = by_module[module]
        known = ("killed", SLOW_KILLED, "survived", "timeout", "no tests", "not checked")
        other = sum(v for k, v in c.items() if k not in known)
        done = c.get("killed", 0) + c.get("timeout", 0) + c.get(SLOW_KILLED, 0)
        tried = done + c.get("survived", 0)
        lines.append(
            f"| {module} | {sum(c.values())} | {c.get('killed', 0)} | {c.get(SLOW_KILLED, 0)} | "
            f"{c.get('survived', 0)} | "
            f"{c.get('timeout', 0)} | {c.get('no tests', 0)} | {c.get('not checked', 0)} | {other} | "
            + (f"{100.0 * done / tried:.1f} %" if tried else "-")
            + " | "
            + ("yes" if not c.get("not checked", 0) else "no")
            + " |"
        )
    not_run = sum(1 for st in statuses.values() if st == "not checked")
    if not_run:
        lines += [
            "",
            f"**{not_run} mutants were not run** (the run was stopped before them): the score is of "
            "the mutants tested so far.",
        ]
    if notes:
        lines += ["", notes.strip()]
    lines += ["", "## Survivors", ""]
    for name in survived:
        lines += [
            f"### `{name}`",
            "",
            reasons.get(name, "*(not yet judged)*"),
            "",
            "```diff",
            diffs.get(name, "").strip(),
            "```",
            "",
        ]
    if untested:
        lines += ["## Reached by no selected test", "", *[f"- `{n}`" for n in untested], ""]
    path.write_text("\n".join(lines))
    return {"killed": killed, "tested": tested, "score": score, "survived": survived, "untested": untested}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modules", nargs="+", default=list(MODULES), choices=MODULES)
    parser.add_argument("--tests", nargs="+", default=list(TESTS))
    parser.add_argument(
        "--work", type=Path, default=Path("/tmp/vtsrl-mutants"), help="the copy mutated and tested (deleted first)"
    )
    parser.add_argument(
        "--workers", type=int, default=1, help="mutants tested at a time, by mutmut and by the slow-test pass"
    )
    parser.add_argument("--report", type=Path, default=ROOT / "benchmarks" / "results" / "mutants.md")
    parser.add_argument(
        "--reasons",
        type=Path,
        default=ROOT / "benchmarks" / "results" / "mutants-reasons.json",
        help="JSON {mutant: why it survives} written beside each survivor in the report",
    )
    parser.add_argument(
        "--notes",
        type=Path,
        default=ROOT / "benchmarks" / "results" / "mutants-notes.md",
        help="markdown put in the report before the survivors (how the run went, checks by hand)",
    )
    parser.add_argument("--report-only", action="store_true", help="rewrite the report from the last run in --work")
    parser.add_argument(
        "--slow-tests",
        nargs="*",
        default=list(SLOW_TESTS),
        metavar="TEST",
        help="run after mutmut against each survivor, one process per mutant (default: the two-device "
        "learner test; none: skip)",
    )
    parser.add_argument(
        "--slow-only",
        action="store_true",
        help="only run --slow-tests against the survivors of the last run in --work (kept results are "
        "kept); on a new --work, against the survivors listed in --reasons that --only names",
    )
    parser.add_argument(
        "--refresh-tests",
        action="store_true",
        help="with --slow-only: first copy HEAD's tests/ into the mutated copy, so tests written since "
        "the run (named in --slow-tests) can be run against its survivors (those the older tests left "
        "alive are run again)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep --work and its results: refresh only its tests/ from HEAD (mutmut then re-tests "
        "the survivors of functions a changed test reaches) and go on with the mutants not run",
    )
    parser.add_argument(
        "--keep-tests",
        action="store_true",
        help="with --resume: keep the copy's tests as they are (a changed test file resets the "
        "results of every function its tests reach)",
    )
    parser.add_argument(
        "--only",
        nargs="+",
        default=(),
        metavar="PATTERN",
        help="run only these mutants (fnmatch patterns, e.g. 'vtsrl.replay.*'); they are re-run "
        "even if they have a result; with --slow-only, the survivors given to the slow tests",
    )
    return parser


def _checked_run(args, work: Path) -> tuple:
    """The run's fast tests and whether its survivors come from --reasons on a new copy; exits with
    a message on a combination that has nothing to work on. A run that reuses --work reads its
    modules and tests back from it (the report names what mutmut ran, not today's lists)."""
    if ROOT == work or ROOT in work.parents:
        sys.exit("--work must lie outside the checkout: mutants are never written into it")
    tests = [t for t in args.tests if (ROOT / t).exists()]
    # the slow tests against survivors of a run whose copy is gone: they are read from --reasons
    slow_on_new_copy = args.slow_only and not (work / "mutants").exists()
    if slow_on_new_copy and not args.only:
        sys.exit(
            f"--slow-only: no earlier run in {work}; to give survivors listed in --reasons to the slow "
            "tests on a new copy, name them with --only"
        )
    if (args.report_only or args.resume) and not (work / "mutants").exists():
        sys.exit(f"no earlier run in {work}")
    if args.report_only or args.resume or (args.slow_only and not slow_on_new_copy):
        args.modules = mutated_modules_of(work) or args.modules
        tests = fast_tests_of(work) or tests
    return tests, slow_on_new_copy


def _run_fast_tests(args, work: Path, tool_dir: Path, tests: list, head: str) -> None:
    """mutmut's pass: a new copy (or the resumed one, its tests refreshed unless kept), then every
    mutant not yet run against the fast tests."""
    install_mutmut(tool_dir)
    if args.resume and args.keep_tests:
        pass
    elif args.resume:
        # the tests as committed now (the mutated sources stay those of the first run)
        extract_head(work, "tests")
        (work / ".tests-commit").write_text(head)
    else:
        new_work_copy(work, head)
    # the same setup.cfg on a resume (the same modules, tests and options), so mutmut keeps its results
    (work / "setup.cfg").write_text(setup_cfg(args.modules, tests))
    # the report names the run's workers, also when it is rewritten later by --report-only
    (work / ".workers").write_text(str(args.workers))
    mutmut(work, tool_dir, "run", "--max-children", str(args.workers), *args.only)


def _statuses(args, work: Path, tool_dir: Path, reasons: dict, slow_on_new_copy: bool) -> tuple:
    """-> ({mutant: status} the report is of, the file naming survivors taken from --reasons)."""
    statuses = parse_results(mutmut(work, tool_dir, "results", "--all", "true", capture=True).stdout)
    from_reasons = work / ".survivors-from-reasons"
    if slow_on_new_copy:
        # fixed here: a reason judged later (say, equivalent) must not drop a mutant from this report
        from_reasons.write_text("\n".join(listed_survivors(statuses, reasons, args.only)))
    if from_reasons.exists():
        # this copy's mutants were never given to the fast tests: its report is of the survivors of
        # the earlier run it was made for alone (the same commit's code: mutmut names mutants by position)
        statuses = {n: "survived" for n in from_reasons.read_text().split() if n in statuses}
        if not statuses:
            sys.exit(f"--only matches no survivor listed in {args.reasons}")
    return statuses, from_reasons


def _refresh_slow_tests(work: Path, head: str, slow_file: Path) -> None:
    """HEAD's tests into the mutated copy; survivors of the older tests are tried again, kills stay kills."""
    extract_head(work / "mutants", "tests")
    (work / ".slow-tests-commit").write_text(head)
    if slow_file.exists():
        kept = json.loads(slow_file.read_text())
        slow_file.write_text(
            json.dumps({n: r for n, r in kept.items() if r["status"] != "survived"}, indent=2, sort_keys=True)
        )


def _report_commit(work: Path, slow: dict) -> str:
    """The mutated commit, with the commits of the tests that judged it where they differ."""
    marker, tests_marker = work / ".mutated-commit", work / ".tests-commit"
    commit = marker.read_text().strip() if marker.exists() else "?"
    if tests_marker.exists():
        commit += f" (tests as at `{tests_marker.read_text().strip()}`)"
    slow_marker = work / ".slow-tests-commit"
    if slow and slow_marker.exists():
        commit += f" (the slow tests' pass with the tests of {slow_marker.read_text().strip()})"
    return commit


def main(argv=None):
    args = build_parser().parse_args(argv)
    work, tool_dir = args.work.resolve(), args.work.resolve().parent / "vtsrl-mutmut-tool"
    tests, slow_on_new_copy = _checked_run(args, work)
    started = time.perf_counter()
    seconds_file, workers_file = work / ".run-seconds", work / ".workers"
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    if slow_on_new_copy:
        install_mutmut(tool_dir)
        new_work_copy(work, head)
        (work / "setup.cfg").write_text(setup_cfg(args.modules, tests))
        workers_file.write_text(str(args.workers))
        generate_mutants(work, tool_dir, args.workers)
    if not (args.report_only or args.slow_only):
        _run_fast_tests(args, work, tool_dir, tests, head)
        with seconds_file.open("a") as f:
            f.write(f"{time.perf_counter() - started:.0f}\n")
    reasons = json.loads(args.reasons.read_text()) if args.reasons.exists() else {}
    statuses, from_reasons = _statuses(args, work, tool_dir, reasons, slow_on_new_copy)
    slow_file = work / ".slow-test-results.json"
    if args.slow_only and args.refresh_tests:
        _refresh_slow_tests(work, head, slow_file)
    if args.slow_tests and not args.report_only:
        started = time.perf_counter()
        candidates = [
            n for n in slow_test_candidates(statuses, reasons) if not args.only or any(fnmatch(n, p) for p in args.only)
        ]
        run_slow_tests(work, tool_dir, candidates, args.slow_tests, slow_file, args.workers)
        with seconds_file.open("a") as f:
            f.write(f"{time.perf_counter() - started:.0f}\n")
    seconds = sum(float(x) for x in seconds_file.read_text().split()) if seconds_file.exists() else float("nan")
    slow = json.loads(slow_file.read_text()) if slow_file.exists() and args.slow_tests else {}
    for name, result in slow.items():
        if statuses.get(name) == "survived" and result["status"] == "killed":
            statuses[name] = SLOW_KILLED
    diffs = {
        n: mutmut(work, tool_dir, "show", n, capture=True).stdout.split("\n", 1)[-1]
        for n, s in statuses.items()
        if s == "survived"
    }
    summary = write_report(
        args.report,
        statuses,
        diffs,
        args.modules,
        tests,
        seconds,
        reasons,
        args.notes.read_text() if args.notes.exists() else "",
        _report_commit(work, slow),
        workers=int(workers_file.read_text()) if workers_file.exists() else args.workers,
        slow_tests=args.slow_tests if slow else (),
        survivors_only=from_reasons.exists(),
    )
    print(
        f"{summary['killed']} of {summary['tested']} killed ({summary['score']:.1f} %); "
        f"{len(summary['survived'])} survived; report: {args.report}"
    )


if __name__ == "__main__":
    main()
