"""experiments/robot/screen.py: a guarded arm drives its base arm's policy (not a new training) with
the controller's line guard on, into drive folders of its own, and carries the base's env figures."""

import json

from experiments.robot import screen


def test_a_guarded_arm_drives_the_base_policy_with_the_guard(tmp_path, monkeypatch):
    monkeypatch.setattr(screen, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(screen, "RUNS", tmp_path / "runs")
    monkeypatch.setattr(screen, "robot_file", lambda name: name)
    base = tmp_path / "runs" / "moseac-s0"
    base.mkdir(parents=True)
    for name in ("policy.npz", "policy.onnx"):
        (base / name).write_text("")
    env = {"clean_success": 1.0, "actions": 5.4, "seconds": 2.4}
    robots = {r: {"clean_success_rate": 0.9} for r in screen.ROBOTS}
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "moseac-s0.json").write_text(
        json.dumps({"arm": "moseac", "seed": 0, "env": env, "robots": robots})
    )
    commands = []

    def fake_run(command):
        commands.append(command)
        return json.dumps({"clean_success_rate": 1.0}) + "\n"

    monkeypatch.setattr(screen, "_run", fake_run)
    record = screen.run_arm("moseac_guard_0.05", 0)
    assert [c[0] for c in commands] == ["dynamics"] * len(screen.ROBOTS)  # no training, no export
    for command, robot in zip(commands, screen.ROBOTS):
        assert command[command.index("--line-guard") + 1] == "0.05"
        assert command[command.index("--out") + 1] == str(base / f"drive-{robot}-guard-0.05")
        assert command[command.index("--policy") + 1] == str(base / "policy.onnx")
    assert record["env"] == env and set(record["robots"]) == set(screen.ROBOTS)
    written = json.loads((tmp_path / "results" / "moseac_guard_0.05-s0.json").read_text())
    assert written["robots"] == record["robots"] and "--line-guard" in " ".join(written["flags"])
