"""A host loop whose chunk `n` is hit by a second stop signal while it runs (the tests of a run's
and a sweep's stop at once share it)."""


def loop_signalled_in_chunk(real_loop, n: int):
    """Wraps `run_chunks`: chunk `n` is started (so it takes its donated carry) and a KeyboardInterrupt
    is raised before it returns, as a second Ctrl-C would be."""

    def loop(state, chunk, **kwargs):
        calls = []

        def chunk_then_signal(state):
            calls.append(1)
            if len(calls) == n:
                chunk(state)
                raise KeyboardInterrupt("SIGINT")
            return chunk(state)

        return real_loop(state, chunk_then_signal, **kwargs)

    return loop
