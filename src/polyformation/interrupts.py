"""Interrupts that wait for numba's compiler and for imports.

A KeyboardInterrupt raised while numba compiles breaks the compiler: the command ends in a
traceback about a compiled object that is missing, or numba loses the interrupt and the run
goes on to its end. One raised inside an import leaves a module half made in ``sys.modules``
(``module 'dask' has no attribute 'utils'`` at the next import in that process), or a library
whose threads wait for it forever. ``raise_interrupt`` is a signal handler that raises
KeyboardInterrupt at once; inside the compiler, as soon as the compiler lets go of its lock (at
the end of the compile under way: seconds, on a cold cache); inside an import, once the import
is done (the signal comes again every 50 ms until then), and likewise inside numba's own
Python code (what its compiled code calls back into while it unboxes arguments) and a block marked
``uninterrupted`` (a library call that a KeyboardInterrupt would leave broken: cflib's
``send_packet`` takes a lock that only its last line lets go of, so an interrupt there blocks
the emergency landing's next setpoint forever). ``held_while_compiling`` installs it.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from contextlib import contextmanager

__all__ = ["raise_interrupt", "held_while_compiling", "uninterrupted"]

#: The listener that raises a held interrupt once numba's compiler is done (at most one).
_HELD: list = []
#: The signal sent again while an import is under way (at most one pending).
_AGAIN: list = []
#: How deep the main thread is in ``uninterrupted`` blocks.
_CRITICAL = [0]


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
    """Drop a held interrupt's listener and a signal still to come again, if any."""
    while _AGAIN:
        try:
            _AGAIN.pop().cancel()
        except IndexError:  # it has just gone off
            break
    if _HELD:
        from numba.core import event

        event.unregister("numba:compiler_lock", _HELD.pop())


def _must_wait(frame) -> bool:
    """Whether ``frame`` or a frame that called it is running an import, or numba's own
    Python code: the glue that compiled code calls back into when it unboxes its arguments
    (a first-class function's address, an unpickled signature), where a KeyboardInterrupt
    leaves a NULL argument behind and the call fails with an unrelated TypeError
    (``_get_wrapper_address() missing 1 required positional argument: 'sig'``)."""
    while frame is not None:
        name = frame.f_code.co_filename
        if name.startswith("<frozen importlib") or _NUMBA_DIR in name:
            return True
        frame = frame.f_back
    return False


#: What a file of numba's own package has in its path.
_NUMBA_DIR = os.sep + "numba" + os.sep


def _again(signum: int) -> None:
    """Send ``signum`` to this process again in 50 ms."""
    if _AGAIN:
        return

    def send():
        _AGAIN.clear()
        os.kill(os.getpid(), signum)

    _AGAIN.append(threading.Timer(0.05, send))
    _AGAIN[0].daemon = True
    _AGAIN[0].start()


def raise_interrupt(signum, frame) -> None:
    """A signal handler: KeyboardInterrupt now, or once numba's compiler is done where the
    main thread is inside it, or once the import under way is done.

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
    if _must_wait(frame) or _CRITICAL[0] > 0:
        _again(signum)
        return
    raise KeyboardInterrupt


@contextmanager
def uninterrupted():
    """A block that an interrupt (under ``raise_interrupt``) waits for: it comes once the
    block is done. For calls into a library that a KeyboardInterrupt would leave broken.

    Examples
    --------
    >>> with uninterrupted():
    ...     _CRITICAL[0]
    1
    >>> _CRITICAL[0]
    0
    """
    main = threading.current_thread() is threading.main_thread()
    if main:
        _CRITICAL[0] += 1
    try:
        yield
    finally:
        if main:
            _CRITICAL[0] -= 1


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
