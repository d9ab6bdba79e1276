"""A run stopped before its first checkpoint (killed while compiling, say) is continued by the
README's resume command with no cleanup: nothing was kept, so the same run starts over."""

import json

import tiny_config

from vtsrl.config import Config
from vtsrl.trainer import train

TINY = dict(
    tiny_config.TINY,
    hidden_sizes=(16, 16),
    chunk_iterations=10,
    eval_tasks=8,
    eval_every_chunks=2,
    checkpoint_every_chunks=2,
    k_update=50,
    max_episode_steps=40,
    total_steps=8 * (8 + 20),
)


def test_resume_of_a_run_without_a_checkpoint_starts_it_over(tmp_path):
    config = Config(algo="moseac", **TINY)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps({"config": config.to_dict()}))
    (run_dir / "metrics.jsonl").write_text('{"iteration": 999, "env_steps": 7992}\n{"iteration": 10')  # torn
    result = train(config, run_dir=run_dir, resume=True, progress=False, tensorboard=False)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == sorted({r["iteration"] for r in rows})  # no row twice
    assert 999 not in [r["iteration"] for r in rows] and rows[-1]["iteration"] == 28
    assert (run_dir / "policy.npz").exists() and result.evaluation is not None
