"""The process's pending Ctrl-C, for the command line: a SIGINT its handler saw while no solve was running.

CPython drops an exception raised while a weakref callback or ``__del__`` runs ("Exception ignored in: ..."): a
``KeyboardInterrupt`` from a Ctrl-C that lands there is lost, and the plan went on to its end (measured: once in 40
Ctrl-Cs at random moments of the stairs walk's plan). The handler records the signal before it raises, so a solve
that starts later stops at once (:class:`pdircol.solvers.ipopt.Interrupts`) and the plan is not saved
(:func:`pdircol.planner.plan`). Python API callers install no handler: ``pending`` stays ``None``.
"""

from __future__ import annotations

import signal

pending: int | None = None  # the signal, once seen


def raise_keyboard_interrupt(signum, frame):
    """SIGINT handler of the command line: record, then raise as Python's own handler does."""
    global pending
    pending = signum
    raise KeyboardInterrupt


def install():
    """Use :func:`raise_keyboard_interrupt` for SIGINT (main thread only); returns the previous handler, or None."""
    global pending
    pending = None
    try:
        return signal.signal(signal.SIGINT, raise_keyboard_interrupt)
    except ValueError:  # not the main thread
        return None


def uninstall(previous) -> None:
    """Put ``previous`` back (from :func:`install`) and forget a pending signal."""
    global pending
    pending = None
    if previous is not None:
        signal.signal(signal.SIGINT, previous)
