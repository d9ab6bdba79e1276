"""The README's Python example runs as written (in a folder of its own): it builds the env, trains a
tiny run and loads the policy, and its action is the policy file's, in robot units."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def example() -> str:
    text = (ROOT / "README.md").read_text()
    (block,) = re.findall(r"<!-- python-example -->\n```python\n(.*?)^```", text, re.S | re.M)
    return block


def test_the_example_is_short():
    assert len(example().strip().splitlines()) <= 15


@pytest.mark.slow
def test_the_readme_example_runs(tmp_path):
    code = example() + "\nassert act(state.obs[None]).shape == (1, 3)\n"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                            timeout=1200)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert (tmp_path / "runs" / "example" / "policy.npz").exists()
    hold, speed, steering = (float(v) for v in re.findall(r"[-\d.e]+", result.stdout.strip().splitlines()[-1])[:3])
    assert 0.02 <= hold <= 0.5 and -1 <= speed <= 1 and -1 <= steering <= 1
