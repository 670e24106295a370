"""Termination requests: SIGINT (Ctrl-C) and SIGTERM stop a run the same way.

Inside :func:`stop_on_signals` both signals raise :class:`Interrupted` (a
:class:`KeyboardInterrupt`) in the main thread, wherever it is: the run then
writes the checkpoint of its last accepted step and records the interruption.
Inside :func:`deferred_signals` (that clean-up) a further SIGINT or SIGTERM is
remembered instead of raised, so a second Ctrl-C cannot tear the clean-up;
the remembered signal is raised when the block ends.  Outside the main thread
(where Python cannot install handlers) both are no-ops.
"""
from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["Interrupted", "stop_on_signals", "deferred_signals", "TERMINATION_SIGNALS"]

#: the signals that ask a run to stop
TERMINATION_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A run asked to stop by ``signum`` (SIGINT or SIGTERM)."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        super().__init__(self.name)


def _raise(signum, frame):
    raise Interrupted(signum)


@contextlib.contextmanager
def _handlers(handler):
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, handler) for s in TERMINATION_SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextlib.contextmanager
def stop_on_signals():
    """SIGINT and SIGTERM raise :class:`Interrupted` inside the block."""
    with _handlers(_raise):
        yield


@contextlib.contextmanager
def deferred_signals():
    """SIGINT and SIGTERM are held back inside the block and raised (once) when it ends."""
    pending = []
    with _handlers(lambda signum, frame: pending.append(signum)):
        yield
    if pending:
        raise Interrupted(pending[0])
