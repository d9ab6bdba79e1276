"""The layout holds itself: no import cycle anywhere (function-local imports included), each layer
imports only the layers below it, and the repository cites nothing outside itself."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "vtsrl", "train", "experiments", "benchmarks")
# Lower layers first: a module may import its own layer and those before it, never one after.
# The dynamics pipeline is an offline tool above the learner's library (it writes files through
# vtsrl.files); the env below both knows neither.
LAYERS = (("envs.limo",), ("vtsrl",), ("envs.dynamics_pipeline",), ("experiments", "train"), ("benchmarks",))
# `python -m vtsrl` is the command line, whose home is train/: run, never imported
COMMAND_LINES = {"vtsrl.__main__": "train"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict:
    return {module_name(p): p for package in PACKAGES for p in (ROOT / package).rglob("*.py")}


def imports_of(name: str, path: Path, known: set) -> set:
    """The repository modules `path` imports anywhere in it (top level or inside functions)."""
    found = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(
                    package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else [])
                )
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # "from a.b import name": the module a.b
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def graph() -> dict:
    mods = modules()
    known = set(mods)
    return {name: imports_of(name, path, known) for name, path in mods.items()}


def cycles(edges: dict) -> list:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def layer_of(name: str) -> int:
    name = COMMAND_LINES.get(name, name)
    for i, prefixes in enumerate(LAYERS):
        if any(name == p or name.startswith(p + ".") for p in prefixes):
            return i
    return len(LAYERS)  # the top-level package folders themselves (envs/__init__)


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_anywhere():
    assert cycles(graph()) == []


def test_each_layer_imports_only_layers_below():
    upward = sorted(f"{a} -> {b}" for a, targets in graph().items() for b in targets if layer_of(b) > layer_of(a))
    assert upward == []


def test_the_env_imports_nothing_of_the_dynamics_pipeline():
    env = {a: t for a, t in graph().items() if a.startswith("envs.limo")}
    assert env, "no env modules found"
    assert sorted(f"{a} -> {b}" for a, t in env.items() for b in t if not b.startswith("envs.limo")) == []


def test_nothing_cites_files_outside_the_repository():
    tracked = [
        p
        for p in ROOT.rglob("*")
        if p.suffix in (".py", ".md", ".toml", ".cfg")
        and p.is_file()
        and ".venv" not in p.parts
        and "results" not in p.parts
        and "runs" not in p.parts
    ]
    outside = "../" + "shared"  # spelled in two parts so that this file does not cite it
    assert [str(p.relative_to(ROOT)) for p in tracked if outside in p.read_text(errors="ignore")] == []
