"""
SIGTERM for the ``cdpr-dq`` command: raised like Ctrl-C, and remembered.

The handler raises :class:`Terminated` so that the same clean-up as for Ctrl-C runs (``with``,
``finally``, the staging directories).  A handler runs in whichever frame the interpreter is
executing, and when that is a finalizer (``__del__``, run by the garbage collector), Python
prints the exception and goes on: the request would be lost, and the command would finish
its work as if no signal had come.  So the handler also records the request, and the long
loops (the demo's spinning, every :class:`~cdpr_dq.cli.progress.Progress` step) call
:func:`raise_if_terminated`, which raises again at a point where the exception propagates.
"""

from __future__ import annotations

import signal
import threading

_requested = threading.Event()


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that the same clean-up (``with``, ``finally``) runs."""


def terminate(signum: int, frame: object) -> None:
    """Handle SIGTERM: record the request, ignore further SIGTERMs, raise :class:`Terminated`."""
    _requested.set()
    # A second SIGTERM must not interrupt the clean-up the first one started.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated()


def raise_if_terminated() -> None:
    """Raise :class:`Terminated` when SIGTERM came, also when its first exception was lost."""
    if _requested.is_set():
        raise Terminated()


def forget() -> None:
    """Clear a recorded request (when the command's handler is taken down)."""
    _requested.clear()
