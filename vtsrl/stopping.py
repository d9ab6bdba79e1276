"""Stop requests by signal: SIGINT (Ctrl-C) and SIGTERM (a scheduler's or `kill`'s stop) ask a run
to stop at the next chunk boundary, where the carry is whole and no checkpoint is being written.

A signal handler that raised KeyboardInterrupt could land inside orbax's save and leave its
threads shut down, so the final save failed; a flag cannot. A second signal stops at once (raises
KeyboardInterrupt): the checkpoint already on disk stands, since orbax renames a step into place
only when it is complete. SIGINT needs the handler too when the run was started in the
background, where the shell leaves it ignored.
"""

import contextlib
import signal
import sys
import threading


class StopRequest:
    """Set by the first stop signal; polled by the training loop between chunks."""

    def __init__(self):
        self.signal_name = None

    @property
    def requested(self) -> bool:
        return self.signal_name is not None


@contextlib.contextmanager
def stop_on_signals():
    """Yield a StopRequest that SIGINT/SIGTERM set; handlers are restored on exit. Off the main
    thread (where signal handlers cannot be installed) the request is never set."""
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handle(signum, frame):
        if request.requested:
            raise KeyboardInterrupt(signal.Signals(signum).name)
        request.signal_name = signal.Signals(signum).name
        print(
            f"\n{request.signal_name}: stopping after the current chunk (send it again to stop now)",
            file=sys.stderr,
            flush=True,
        )

    previous = {sig: signal.signal(sig, handle) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield request
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
