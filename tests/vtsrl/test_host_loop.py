"""The one host loop on its own, with a counting stand-in for the compiled chunk: which chunks it
evaluates and checkpoints, and how each way of ending leaves the carry."""

import json

import pytest

from vtsrl.host_loop import Cadence, run_chunks, starts_over
from vtsrl.stopping import StopRequest

CADENCE = Cadence(warmup_iterations=5, chunk_iterations=10, eval_every=2, checkpoint_every=3)


def drive(start=5, total=65, stop=None, deadline=None, reach_at=None, interrupt_at=None):
    """Run the loop from iteration `start`; -> (end, evaluated iterations, checkpointed iterations,
    iterations on_chunk saw)."""
    evaluated, saved, seen = [], [], []

    def chunk(state):
        if interrupt_at is not None and state + 10 == interrupt_at:
            raise KeyboardInterrupt("SIGINT")  # a second signal inside the compiled chunk
        return min(state + 10, total), {"iterations": 10}

    def on_chunk(state, metrics, seconds, evaluation):
        seen.append(state)
        assert (evaluation is not None) == (state in evaluated)
        return reach_at is not None and state >= reach_at

    def evaluate(state):
        evaluated.append(state)
        return {"at": state}

    end = run_chunks(
        start,
        chunk,
        iteration_of=int,
        total=total,
        cadence=CADENCE,
        evaluate=evaluate,
        on_chunk=on_chunk,
        save_checkpoint=saved.append,
        stop=stop or StopRequest(),
        deadline=deadline,
    )
    return end, evaluated, saved, seen


def test_cadence_counts_chunks_from_the_end_of_the_warm_up():
    """Chunk k ends at 5 + 10 k: evaluated at even k and at the last chunk, saved at k % 3 == 0.
    Catches counting from zero (iteration // chunk) or from this process's first chunk."""
    end, evaluated, saved, seen = drive()
    assert seen == [15, 25, 35, 45, 55, 65]
    assert evaluated == [25, 45, 65]
    assert saved == [35, 65]
    assert end.reason == "done" and end.state == 65 and end.evaluation == {"at": 65}


def test_a_resumed_loop_keeps_the_uninterrupted_runs_cadence():
    """Resumed at iteration 35 (chunk 3), the same chunks are evaluated and saved as above."""
    _, evaluated, saved, seen = drive(start=35)
    assert seen == [45, 55, 65] and evaluated == [45, 65] and saved == [65]


def test_the_last_chunk_is_evaluated_off_the_cadence():
    """A total that ends at chunk 5 (odd): evaluated there anyway, so a finished run has its
    final evaluation."""
    end, evaluated, _, _ = drive(total=55)
    assert evaluated == [25, 45, 55] and end.evaluation == {"at": 55}


def test_a_target_ends_the_loop_after_that_chunks_checkpoint():
    end, _, saved, seen = drive(reach_at=35)
    assert end.reason == "target" and end.state == 35 and seen[-1] == 35 and saved == [35]


def test_a_stop_request_ends_at_the_next_chunk_boundary_with_the_last_evaluation():
    stop = StopRequest()
    stop.signal_name = "SIGTERM"
    end, evaluated, saved, seen = drive(stop=stop)
    assert end.reason == "interrupted" and end.state == 5 and seen == [] and saved == []
    assert end.evaluation is None


def test_a_second_signal_inside_a_chunk_keeps_the_last_completed_chunk():
    """KeyboardInterrupt raised inside chunk 4: the carry of chunk 3 (iteration 35) stands, with
    the last evaluation made (chunk 2's)."""
    end, evaluated, saved, seen = drive(interrupt_at=45)
    assert end.reason == "interrupted" and end.state == 35 and seen == [15, 25, 35]
    assert end.evaluation == {"at": 25}


@pytest.mark.parametrize("donated", [False, True])
def test_a_second_signal_inside_a_chunk_that_was_donated_its_carry_leaves_no_state(donated):
    """With a real compiled chunk: a donated carry is gone once the chunk starts, so the loop must
    not hand it back as the last completed chunk (saving it would fail inside the library); an
    undonated one is handed back whole."""
    import jax
    import jax.numpy as jnp

    compiled = jax.jit(lambda x: x + 10, donate_argnums=0 if donated else ())
    calls = []

    def chunk(state):
        calls.append(1)
        if len(calls) == 3:
            compiled(state)  # the chunk takes the carry; the signal comes while it runs
            raise KeyboardInterrupt("SIGINT")
        return compiled(state), {"iterations": 10}

    end = run_chunks(
        jnp.full((4,), 5),
        chunk,
        iteration_of=lambda state: int(state[0]),
        total=65,
        cadence=CADENCE,
        evaluate=lambda state: None,
        on_chunk=lambda *args: False,
        save_checkpoint=lambda state: None,
        stop=StopRequest(),
    )
    assert end.reason == "interrupted"
    if donated:
        assert end.state is None
    else:
        assert end.state.tolist() == [25] * 4


def test_a_passed_deadline_runs_no_further_chunk():
    end, _, _, seen = drive(deadline=0.0)  # time.perf_counter() is past 0 already
    assert end.reason == "deadline" and end.state == 5 and seen == []


def test_starts_over_only_when_the_folder_holds_the_runs_config_and_no_checkpoint(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="no config.json"):
        starts_over(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"config": {}}))
    assert starts_over(tmp_path, "sweep") is True
    assert "the sweep starts from the beginning" in capsys.readouterr().err
