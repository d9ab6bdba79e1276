"""Every command the README and the docs show exists as shown: each `make TARGET VAR=...` names a
Makefile target and variables the Makefile reads, each `python -m MODULE [sub ...] --flag` is a module
whose --help lists every flag shown (also the flags passed through make's ARGS), and the brax block
of docs/brax.md runs as written. A renamed flag or target fails here, not for a newcomer."""

import contextlib
import importlib
import io
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "experiments").glob("*/README.md"))]

# make target -> the command line it runs (Makefile), so the flags in ARGS='...' are checked there
MAKE_COMMANDS = {
    "train": ["train", "train"],
    "sweep": ["train", "sweep"],
    "export": ["train", "export"],
    "demo": ["train", "demo"],
    "dynamics": ["experiments.dynamics.studies"],
    "bench": ["benchmarks"],
    "bench-gpu": ["benchmarks.gpu"],
    "paper": ["experiments.paper.run"],
}
PLACEHOLDER_FLAGS = {"--field"}  # "ARGS='--field value'": any config field
PACKAGES = {"train", "benchmarks", "experiments", "envs", "vtsrl"}  # `python -m venv` and the like are not ours
VTSRL_COMMANDS = ("train", "sweep", "export", "dynamics", "demo", "demos", "maps")  # `vtsrl <command>`


def _snippets(text: str):
    """The code of a markdown file: fenced blocks (line continuations joined) and inline code spans."""
    out = []
    fenced = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
    for block in fenced.findall(text):
        out += [line for line in block.replace("\\\n", " ").splitlines() if line.strip()]
    prose = fenced.sub("", text)
    out += re.findall(r"`([^`\n]+)`", prose)
    return out


def _strip_comment(line: str) -> str:
    return re.split(r"\s#\s", line, maxsplit=1)[0]


def _tokens(text: str) -> list:
    text = text.replace("[", " ").replace("]", " ").replace("\\|", "|")
    try:
        return shlex.split(text)
    except ValueError:
        return text.split()


def _flags(tokens) -> list:
    return [t.split("=", 1)[0] for t in tokens if re.fullmatch(r"--[a-z][\w-]*(=.*)?", t)]


def _head(tokens) -> list:
    """The subcommand words before the first flag (not paths, placeholders or values)."""
    head = []
    for t in tokens:
        if not re.fullmatch(r"[a-z][a-z0-9_-]*", t):
            break
        head.append(t)
    return head


def doc_commands():
    """(doc, kind, payload) for every make and python -m command in the docs."""
    found = []
    for doc in DOCS:
        name = doc.relative_to(ROOT).as_posix()
        for snippet in _snippets(doc.read_text()):
            line = _strip_comment(snippet)
            for m in re.finditer(
                r"(?:^|[\s(;:])make ([a-z][\w-]*)((?:\s+\[?[A-Z_]+=(?:'[^']*'|\"[^\"]*\"|[^\s\]]+)\]?)*)", line
            ):
                target, assigns = m.group(1), m.group(2)
                variables = dict(re.findall(r"([A-Z_]+)=('[^']*'|\"[^\"]*\"|[^\s\]]+)", assigns))
                found.append((name, "make", (target, {k: v.strip("'\"") for k, v in variables.items()})))
            for m in re.finditer(r"python3? -m ([\w.]+)([^|;&)]*)", line):
                if m.group(1).split(".")[0] in PACKAGES:
                    module = "train" if m.group(1) == "vtsrl" else m.group(1)  # python -m vtsrl: the same CLI
                    found.append((name, "python", (module, _tokens(m.group(2)))))
            for m in re.finditer(rf"(?:^|[\s(;:])vtsrl ((?:{'|'.join(VTSRL_COMMANDS)})\b[^|;&)]*)", line):
                found.append((name, "python", ("train", _tokens(m.group(1)))))  # the vtsrl console command
    return found


COMMANDS = doc_commands()
MAKE = [c for c in COMMANDS if c[1] == "make"]
PYTHON = [c for c in COMMANDS if c[1] == "python"]


def _makefile():
    text = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z][\w-]*):", text, re.M))
    variables = set(re.findall(r"\$\(([A-Z_]+)\)", text))
    return targets, variables


def _main_of(module: str):
    if module == "train":
        from train.cli import main

        return main
    mod = importlib.import_module("benchmarks.__main__" if module == "benchmarks" else module)
    return getattr(mod, "main", None)


_HELP = {}


def help_text(module: str, head: list) -> str:
    """--help of `python -m module head...`, run in this process (its parser exits after printing)."""
    key = (module, tuple(head))
    if key not in _HELP:
        main = _main_of(module)
        assert main is not None, f"python -m {module}: the module has no main()"
        buffer = io.StringIO()
        with contextlib.redirect_stdout(buffer), pytest.raises(SystemExit) as exit_info:
            main([*head, "--help"])
        assert exit_info.value.code in (0, None), f"python -m {module} {' '.join(head)} --help failed"
        _HELP[key] = buffer.getvalue()
    return _HELP[key]


def _check_flags(module: str, tokens: list, where: str):
    head = _head(tokens)
    text = help_text(module, head)
    missing = [
        f
        for f in _flags(tokens)
        if f not in PLACEHOLDER_FLAGS and not re.search(rf"(?<![\w-]){re.escape(f)}(?![\w-])", text)
    ]
    assert not missing, f"{where}: `python -m {module} {' '.join(head)}` has no {missing}"


def test_the_docs_show_commands():
    # the scan itself works: the README's own table is found, and its `vtsrl` commands
    assert {"train", "export", "dynamics", "bench", "bench-gpu", "paper", "sweep", "demo"} <= {c[2][0] for c in MAKE}
    assert any(c[2][0] == "train" and "--resume" in c[2][1] for c in PYTHON)
    assert any(c[0] == "README.md" and c[2][0] == "train" and c[2][1][:1] == ["export"] for c in PYTHON)
    assert any(c[0] == "docs/export.md" for c in COMMANDS)


@pytest.mark.parametrize(
    "doc,target,variables", [(d, *p) for d, _, p in MAKE], ids=[f"{d}:make {p[0]}" for d, _, p in MAKE]
)
def test_make_targets_and_variables_exist(doc, target, variables):
    targets, known = _makefile()
    assert target in targets, f"{doc}: `make {target}` is not a Makefile target ({sorted(targets)})"
    unknown = sorted(set(variables) - known)
    assert not unknown, f"{doc}: `make {target}` sets {unknown}, which the Makefile never reads"
    if "ARGS" in variables and target in MAKE_COMMANDS:
        module, *head = MAKE_COMMANDS[target]
        _check_flags(module, head + _tokens(variables["ARGS"]), f"{doc}: make {target} ARGS={variables['ARGS']!r}")


@pytest.mark.parametrize(
    "doc,module,tokens",
    [(d, *p) for d, _, p in PYTHON],
    ids=[f"{d}:python -m {p[0]} {' '.join(p[1][:2])}" for d, _, p in PYTHON],
)
def test_python_commands_accept_the_flags_shown(doc, module, tokens):
    _check_flags(module, tokens, doc)


def test_a_renamed_flag_would_be_caught():
    with pytest.raises(AssertionError, match="--no-such-flag"):
        _check_flags("train", ["train", "--no-such-flag", "1"], "self-check")
    targets, variables = _makefile()
    assert "no-such-target" not in targets and {"export", "bench-gpu"} <= targets
    assert {"BEST", "GPU", "ARGS", "RUN"} <= variables and "BESTX" not in variables


@pytest.mark.slow
def test_the_brax_block_of_docs_brax_runs_as_written():
    text = (ROOT / "docs" / "brax.md").read_text()
    (block,) = re.findall(r"<!-- brax-example -->\n```python\n(.*?)^```", text, re.S | re.M)
    assert "wrap_env_fn=wrap_for_brax" in block and "device_put_replicated_shim()" in block
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    result = subprocess.run(
        [sys.executable, "-c", block], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (value,) = re.findall(r"brax SAC on LimoEnv: eval return (\S+)", result.stdout)
    assert float(value) == float(value)  # a number, not NaN
