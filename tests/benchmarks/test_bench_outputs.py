"""Where the benchmark commands write, and what the GPU check says about the device (no benchmark runs)."""

import json
from pathlib import Path

import pytest

bench_main = pytest.importorskip("benchmarks.__main__")

ROOT = Path(__file__).resolve().parents[2]
FAKE = {"row": {"series": "kinematic", "num_envs": 256, "steps_per_s": 1e6}}


def test_the_default_report_is_a_new_folder_and_the_committed_one_is_kept(tmp_path, monkeypatch):
    committed = {p.name: p.read_bytes() for p in (ROOT / "benchmarks" / "results").glob("report.*")}
    monkeypatch.setattr(bench_main, "REGISTRY", {"fake": lambda quick: FAKE})
    monkeypatch.chdir(tmp_path)
    assert bench_main.main(["--only", "fake"]) == 0
    (folder,) = (tmp_path / "runs").glob("bench-*")
    assert json.loads((folder / "report.json").read_text())["results"]["fake"] == FAKE
    assert {p.name: p.read_bytes() for p in (ROOT / "benchmarks" / "results").glob("report.*")} == committed
    assert set(committed) == {"report.md", "report.json"}


def test_a_benchmark_that_writes_files_gets_the_report_folder(tmp_path, monkeypatch):
    seen = []

    def writes(quick, out):
        seen.append(out)
        (out / "extra.md").write_text("x")
        return FAKE

    monkeypatch.setattr(bench_main, "REGISTRY", {"writes": writes})
    assert bench_main.main(["--only", "writes", "--out", str(tmp_path / "r")]) == 0
    assert seen == [tmp_path / "r"] and (tmp_path / "r" / "extra.md").exists()


def test_scaling_in_the_report_writes_into_the_report_folder(tmp_path, monkeypatch):
    from benchmarks import bench_scaling

    seen = []
    monkeypatch.setattr(bench_scaling, "bench_scaling", lambda quick, out=None: seen.append(out) or {"rows": FAKE})
    assert bench_main.main(["--only", "scaling", "--quick", "--out", str(tmp_path)]) == 0
    assert seen == [tmp_path]


def test_scaling_alone_defaults_to_a_new_folder(tmp_path, monkeypatch):
    from benchmarks import bench_scaling

    def fake(quick, out=None):
        out.mkdir(parents=True)
        (out / "scaling-quick.md").write_text("table")
        return {"rows": FAKE}

    monkeypatch.setattr(bench_scaling, "bench_scaling", fake)
    monkeypatch.chdir(tmp_path)
    assert bench_scaling.main(["--quick"]) == 0
    (folder,) = (tmp_path / "runs").glob("scaling-*")
    assert (folder / "scaling-quick.md").read_text() == "table"


# --- the GPU check ---------------------------------------------------------------------------------------

gpu = pytest.importorskip("benchmarks.gpu")


class _Device:
    def __init__(self, platform, name):
        self.platform, self.name = platform, name

    def __str__(self):
        return self.name


def test_device_line_names_the_platform():
    import jax

    line = gpu.device_line(jax.devices())
    assert line.startswith(jax.devices()[0].platform + ": ")
    assert gpu.device_line([_Device("gpu", "cuda:0"), _Device("gpu", "cuda:1")]) == "gpu: cuda:0, cuda:1"


def test_without_a_gpu_the_check_names_the_device_and_the_install():
    cpu = [_Device("cpu", "TFRT_CPU_0")]
    plain = gpu.no_gpu_message(cpu, nvidia=False)
    assert plain.startswith("no GPU found: JAX would run on cpu: TFRT_CPU_0") and "GPU=1" in plain
    driver_only = gpu.no_gpu_message(cpu, nvidia=True)
    assert "NVIDIA GPU" in driver_only and "no CUDA backend" in driver_only and ".[gpu]" in driver_only


def test_bench_gpu_on_a_cpu_machine_says_so(capsys, monkeypatch):
    import jax

    if any(d.platform == "gpu" for d in jax.devices()):
        pytest.skip("this machine has a GPU")
    monkeypatch.setattr(gpu, "nvidia_gpu_present", lambda: False)
    assert gpu.main([]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"no GPU found: JAX would run on {jax.devices()[0].platform}: ")


def test_the_gpu_extra_is_jax_cuda_at_the_pinned_jax():
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    (jax_pin,) = [d for d in project["dependencies"] if d.startswith("jax")]
    (cuda,) = project["optional-dependencies"]["gpu"]
    assert cuda.startswith("jax[cuda") and cuda.split("]", 1)[1] == jax_pin[len("jax") :]
    # not installed by default: make venv installs dev and export only, unless GPU=1
    makefile = (ROOT / "Makefile").read_text()
    assert "EXTRAS := dev,export$(if $(GPU),$(comma)gpu)" in makefile
