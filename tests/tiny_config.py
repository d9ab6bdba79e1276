"""The one small learner config the tests share (each test names what it changes): kinematic
model, no demonstrations, 8 envs, 32-unit networks, 20-iteration chunks, short episodes."""

TINY = dict(
    dynamics="kinematic",
    demo_fraction=0.0,
    num_envs=8,
    updates_per_iteration=1,
    hidden_sizes=(32, 32),
    batch_size=32,
    random_steps=64,
    chunk_iterations=20,
    eval_tasks=16,
    eval_every_chunks=1,
    checkpoint_every_chunks=1,
    k_update=4,
    max_episode_steps=60,
)
