"""Ctrl-C as a flag: a run ends at the last completed step instead of crashing.

pythonfmu FMUs run their Python code in the master's process, so Python's default SIGINT
handler raises ``KeyboardInterrupt`` wherever the interpreter happens to be, often inside
an FMU's ``do_step``; the FMU then reports a fatal error and pythonfmu's error path frees
objects twice (a segmentation fault at the next garbage collection). Inside
:func:`catch_interrupts` SIGINT only sets a flag; the master loop asks
:func:`interrupt_requested` between macro steps and ends the run there. A second SIGINT
within :data:`DOUBLE_PRESS_WINDOW` seconds ends the process at once with exit code 1
(stdio flushed, ``os._exit``: no Python code of an FMU runs again).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from contextlib import contextmanager

#: A second Ctrl-C within this many seconds of the first ends the process at once (s).
DOUBLE_PRESS_WINDOW = 1.0
#: Exit code of a process ended by a double Ctrl-C (a simulation failure, not bad input).
EXIT_INTERRUPTED = 1


class _State:
    """The process-wide flag (one SIGINT handler per process, so one flag)."""

    def __init__(self):
        self.active = 0  # nesting depth of catch_interrupts
        self.requested_at: float | None = None  # monotonic time of the last SIGINT


_STATE = _State()


def interrupt_requested() -> bool:
    """True once a SIGINT arrived inside :func:`catch_interrupts` (until it exits)."""
    return _STATE.requested_at is not None


def _on_sigint(signum, frame) -> None:
    """Set the flag; a second SIGINT within the window exits with code 1 at once.

    Runs in the main thread between two bytecodes, so it must not raise: anything raised
    here could surface inside an FMU's Python code.
    """
    now = time.monotonic()
    previous = _STATE.requested_at
    _STATE.requested_at = now
    if previous is not None and now - previous <= DOUBLE_PRESS_WINDOW:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.write("\nauh-formation: interrupted twice: stopped at once\n" if stream is sys.stderr else "")
                stream.flush()
            except Exception:  # a closed or broken stream must not stop the exit
                pass
        os._exit(EXIT_INTERRUPTED)
    try:
        sys.stderr.write("\nauh-formation: interrupt: stopping after the current step "
                         f"(Ctrl-C again within {DOUBLE_PRESS_WINDOW:g} s to stop at once)\n")
        sys.stderr.flush()
    except Exception:
        pass


@contextmanager
def catch_interrupts(restore: bool = True):
    """Within the block SIGINT sets a flag instead of raising ``KeyboardInterrupt``.

    Only the main thread can install signal handlers; elsewhere the block changes nothing
    (and Ctrl-C keeps Python's default behaviour). Nested blocks share the flag; the
    outermost restores the previous handler and clears the flag. ``restore=False`` is for
    a program's entry point, whose process ends after the block: SIGINT is then ignored,
    because the interpreter's shutdown (unloading the FMUs) restores the default handler,
    with which a late Ctrl-C would end the process by SIGINT (exit -2) instead of with the
    command's exit code.
    """
    main = threading.current_thread() is threading.main_thread()
    if not main:
        yield
        return
    outermost = _STATE.active == 0
    previous = signal.signal(signal.SIGINT, _on_sigint) if outermost else None
    _STATE.active += 1
    try:
        yield
    finally:
        _STATE.active -= 1
        if outermost and restore:
            signal.signal(signal.SIGINT, previous if previous is not None else signal.default_int_handler)
            _STATE.requested_at = None
        elif outermost:
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # Python's shutdown leaves SIG_IGN in place
