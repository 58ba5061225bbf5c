"""Interrupts that wait for numba's compiler.

A KeyboardInterrupt raised while numba compiles breaks the compiler: the command ends in a
traceback about a compiled object that is missing, or numba loses the interrupt and the run
goes on to its end. ``raise_interrupt`` is a signal handler that raises KeyboardInterrupt at
once, or, inside the compiler, as soon as the compiler lets go of its lock (at the end of the
compile under way: seconds, on a cold cache). ``held_while_compiling`` installs it.
"""

from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager

__all__ = ["raise_interrupt", "held_while_compiling"]

#: The listener that raises a held interrupt once numba's compiler is done (at most one).
_HELD: list = []


def _compiler_lock():
    """numba's compiler lock, where numba has been imported (else None)."""
    return getattr(sys.modules.get("numba.core.compiler_lock"), "global_compiler_lock", None)


def _raise_when_compiled(lock) -> None:
    """Raise KeyboardInterrupt as soon as the main thread lets go of numba's compiler lock
    (its outermost hold: the compiles inside it are part of the one under way)."""
    if _HELD:  # already held: one interrupt, however many signals came
        return
    from numba.core import event

    class _AfterCompile(event.Listener):
        def on_start(self, ev):
            pass

        def on_end(self, ev):
            if threading.current_thread() is threading.main_thread() and not lock.is_locked():
                _let_go()
                raise KeyboardInterrupt

    _HELD.append(_AfterCompile())
    event.register("numba:compiler_lock", _HELD[0])


def _let_go() -> None:
    """Drop a held interrupt's listener, if any."""
    if _HELD:
        from numba.core import event

        event.unregister("numba:compiler_lock", _HELD.pop())


def raise_interrupt(signum, frame) -> None:
    """A signal handler: KeyboardInterrupt now, or once numba's compiler is done where the
    main thread is inside it.

    Examples
    --------
    >>> try:
    ...     raise_interrupt(signal.SIGINT, None)  # outside the compiler: at once
    ... except KeyboardInterrupt:
    ...     print("interrupted")
    interrupted
    """
    lock = _compiler_lock()
    if lock is not None and lock.is_locked():
        _raise_when_compiled(lock)
        return
    raise KeyboardInterrupt


@contextmanager
def held_while_compiling(signum: int = signal.SIGINT):
    """``raise_interrupt`` as the handler of ``signum`` for the block (in the main thread,
    and for SIGINT only where Python's default handler is in place), the previous handler
    back afterwards.

    Examples
    --------
    >>> with held_while_compiling(signal.SIGINT):
    ...     signal.getsignal(signal.SIGINT) is raise_interrupt
    True
    >>> signal.getsignal(signal.SIGINT) is signal.default_int_handler
    True
    """
    old = signal.getsignal(signum)
    mine = threading.current_thread() is threading.main_thread() and (
        signum != signal.SIGINT or old is signal.default_int_handler)
    if mine:
        signal.signal(signum, raise_interrupt)
    try:
        yield
    finally:
        if mine:
            signal.signal(signum, old)
            _let_go()
