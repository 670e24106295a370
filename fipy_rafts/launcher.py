"""The process entry of the ``fipy-rafts`` command (its console script and ``python -m fipy_rafts``).

The command's modules import numpy, SciPy, FiPy and gmsh, which takes a second or more: a Ctrl-C
then, or anywhere before :func:`fipy_rafts.cli.main` catches it, would end the command with a
Python traceback.  :func:`main` imports the command inside its own handler, so that a SIGINT at
any moment after the interpreter has started gives one line on stderr and exit status 130, as
one during a run does; nothing is written before a run's session holds its folder, so nothing
is left half-written.  A SIGINT before the interpreter runs this package ends the process by the
signal (exit status 130 in a shell), silently.

This module imports only the standard library; the package's ``__init__`` imports its names
lazily.  In-process callers use :func:`fipy_rafts.cli.main`.
"""
import signal
import sys

__all__ = ["main"]


def _set_sigint(handler):
    try:
        signal.signal(signal.SIGINT, handler)
    except ValueError:                      # not the main thread: Python's own handling stays
        pass


def _interrupted(name: str = "", signum: int = signal.SIGINT) -> int:
    _set_sigint(signal.SIG_IGN)             # a further Ctrl-C cannot tear the end of the process
    try:
        print("fipy-rafts: interrupted" + (f" ({name})" if name else ""), file=sys.stderr)
    except (OSError, ValueError):           # a closed stderr does not change the exit status
        pass
    return 128 + int(signum)


#: exit statuses of an interrupted command (SIGINT, SIGTERM)
INTERRUPTED = (128 + signal.SIGINT, 128 + signal.SIGTERM)


def _end(status: int):
    """End the process of an interrupted command with its status.  CPython (3.11) ends a process by
    SIGINT, whatever its exit status, once a KeyboardInterrupt went through an ``eval`` or ``exec`` of a
    string (as ``collections.namedtuple`` and ``dataclasses`` run while modules import), even one that
    was handled; so the status is given to :func:`os._exit`, after the streams are flushed (every file
    of the run was closed by then, and the sweep's workers stopped)."""
    import logging
    import os
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    os._exit(status)


def main(argv=None) -> int:
    """Run ``fipy-rafts`` with ``argv`` (default ``sys.argv[1:]``) and return its exit status.

    Meant to end the process: an interrupted command ends it here (:func:`_end`), and once the
    command is done, a SIGINT is ignored."""
    received = []

    def on_sigint(signum, frame):           # Python's KeyboardInterrupt, remembered
        received.append(signum)
        raise KeyboardInterrupt

    _set_sigint(on_sigint)
    try:
        from .cli import main as command
        if received:                        # an import swallowed the KeyboardInterrupt
            status = _interrupted()
        else:
            status = command(argv)
    except KeyboardInterrupt as exc:        # during the imports, or outside the command's own handling
        # fipy_rafts.interrupts.Interrupted carries the signal (SIGINT or SIGTERM)
        status = _interrupted(getattr(exc, "name", ""), getattr(exc, "signum", signal.SIGINT))
    except Exception:
        if not received:
            raise
        # the KeyboardInterrupt met an import that made another exception of it (numpy's C extensions
        # give an ImportError)
        status = _interrupted()
    finally:
        _set_sigint(signal.SIG_IGN)
    if status in INTERRUPTED:
        _end(status)
    return status
