"""Writing dynamics model files (the env only reads them: envs.limo.dynamics_models.load_variables):
a .msgpack file (the bundled models), or an orbax checkpoint directory for any other path."""

from pathlib import Path

import jax
import numpy as np

from vtsrl.files import write_bytes_atomic


def save_variables(path, variables, float16: bool = False) -> None:
    path = Path(path)
    host = jax.tree.map(lambda a: np.asarray(a, np.float16 if float16 else np.float32), variables)
    if path.suffix == ".msgpack":
        from flax import serialization

        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, serialization.msgpack_serialize(host))
    else:
        import orbax.checkpoint as ocp

        checkpointer = ocp.StandardCheckpointer()
        checkpointer.save(path.absolute(), host, force=True)
        checkpointer.wait_until_finished()
