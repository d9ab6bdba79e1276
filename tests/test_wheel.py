"""The wheel works on its own: built from this tree (`pip wheel .`, not an editable install) and
installed into a new virtual environment, the `vtsrl` command trains a small run with the bundled
Transformer, exports it and draws the demo from a folder outside the repository, with the models
and maps as package data.

The new environment takes the third-party dependencies (jax, flax, torch, ...) from this one's
site-packages, as a plain path entry (so this tree's editable install is not on its path), to spare
a download of them; vtsrl itself comes only from the wheel, which the test checks."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    work = tmp_path_factory.mktemp("wheel")
    source = work / "source"  # the tracked files only: a build writes build/ and *.egg-info beside them
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, check=True, capture_output=True, text=True).stdout.split()
    for name in tracked:
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        if (ROOT / name).is_file():
            shutil.copy2(ROOT / name, source / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(work / "dist"), str(source)], check=True, cwd=work)  # fmt: skip
    (wheel,) = (work / "dist").glob("vtsrl-*.whl")
    venv = work / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True)
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()  # fmt: skip
    (Path(site) / "dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return wheel, venv, work


def test_the_wheel_carries_the_bundled_models_and_maps(installed):
    wheel, _, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for asset in ("envs/limo/assets/transformer.msgpack", "envs/limo/assets/mlp.msgpack",
                  "envs/limo/assets/maps/paper.json", "envs/limo/assets/maps/hallway.json"):  # fmt: skip
        assert asset in names, asset
    assert not any(n.startswith(("tests/", "experiments/", "benchmarks/")) for n in names)


@pytest.mark.slow
def test_the_installed_command_trains_exports_and_draws_outside_the_repository(installed):
    _, venv, work = installed
    outside = work / "elsewhere"
    outside.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"MPLBACKEND": "Agg"}

    def vtsrl(*args):
        result = subprocess.run([str(venv / "bin" / "vtsrl"), *args], cwd=outside, env=env, capture_output=True,
                                text=True, timeout=1200)  # fmt: skip
        assert result.returncode == 0, result.stderr[-3000:]
        return result.stdout

    code = "import vtsrl, envs.limo; print(vtsrl.__file__, envs.limo.__file__)"
    python = str(venv / "bin" / "python")
    where = subprocess.run([python, "-c", code], cwd=outside, env=env, capture_output=True, text=True, check=True)
    assert str(ROOT) not in where.stdout and str(venv) in where.stdout  # the wheel's code, not this tree's
    assert "train" in vtsrl("--help")
    vtsrl("train", "--algo", "moseac", "--total-steps", "4000", "--demo-tasks-per-goal", "1", "--eval-tasks", "8",
          "--run-dir", "runs/small")  # fmt: skip
    config = json.loads((outside / "runs" / "small" / "config.json").read_text())
    assert config["config"]["dynamics"] == "default"  # the bundled Transformer, read from the installed package
    vtsrl("export", "--run", "runs/small")
    assert (outside / "runs" / "small" / "policy.onnx").stat().st_size > 0
    vtsrl("demo", "--run", "runs/small")
    assert (outside / "runs" / "demo.png").stat().st_size > 0
