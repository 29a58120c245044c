"""Ctrl-C and SIGTERM, taken at safe points: never raised in the middle of a JAX computation.

Python's default SIGINT handler raises ``KeyboardInterrupt`` between any two bytecodes of the main thread,
including inside JAX's own Python code (tracing, lowering, dispatch, the lazy imports of jaxlib's
nanobind extension modules at the first compile) while XLA computations it dispatched may still be
running. An export interrupted that way printed "interrupted" and then crashed the interpreter
(segmentation fault, exit 139: 2 of 6 tries with the progress bar on a terminal, signal at 20-25 s of a
2048 export); under gdb the crash was in ``nanobind::detail::nb_module_free`` (jaxlib's
``libjax_common.so``), freeing a module object inside an import (``module_dealloc`` under
``import_find_and_load``) that the signal had cut short.

``deferred()`` replaces the handlers of SIGINT and SIGTERM, for the block it guards, by one that only
records the signal in an :class:`Interrupt` the caller owns. Long loops ask it at their safe points
(between tiles, steps and phases, where no computation is in flight): ``interrupt.check()`` raises
``KeyboardInterrupt`` there, or ``interrupt.requested`` lets a loop stop and keep what it reached. A
second signal raises ``KeyboardInterrupt`` at once (the user insists), as Python's own handler would.

Start-up (``starting()``: the command line's argument parsing and its imports of JAX and the verb's
modules, before anything is written) takes signals the same way, so none is raised inside an import: the
first is acted on when start-up ends; a second ends the process at once (``os._exit`` with the exit
status ``128 + signal``, after one line on stderr), because there is nothing to keep or clean up yet
and raising would cut an import short.

Signals are delivered to the main thread only: in another thread ``deferred()`` yields an
``Interrupt`` that nothing sets, and leaves the handlers alone.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

__all__ = ["Interrupt", "deferred", "immediate", "starting"]

#: The signals ``deferred`` takes: Ctrl-C and the polite kill (``kill PID``, ``timeout``, systemd).
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupt:
    """The signal received inside a ``deferred()`` block, if any (see the module docstring).

    Attributes:
      signum: the first signal received (``signal.SIGINT`` or ``signal.SIGTERM``), or ``None``.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._exit_line: bytes | None = None  # inside ``starting()``: a second signal prints it and exits

    @property
    def requested(self) -> bool:
        """Whether a signal asked us to stop."""
        return self.signum is not None

    def check(self) -> None:
        """Raises ``KeyboardInterrupt`` if a signal asked us to stop; call it where nothing is in flight."""
        if self.signum is not None:
            raise KeyboardInterrupt

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:  # a second signal: stop now
            if self._exit_line is not None:  # start-up: nothing written, and raising could cut an import short
                os.write(2, self._exit_line)
                os._exit(128 + signum)
            raise KeyboardInterrupt
        self.signum = signum


@contextlib.contextmanager
def deferred(interrupt: Interrupt | None = None) -> Iterator[Interrupt]:
    """Records SIGINT/SIGTERM in ``interrupt`` (a new one by default) while the block runs.

    The previous handlers are restored on the way out; a signal recorded but not acted on stays in
    ``interrupt`` for the caller to see.

    Example:
      >>> with deferred() as interrupt:
      ...     for tile in tiles:
      ...         interrupt.check()   # KeyboardInterrupt here, between tiles, after a Ctrl-C
      ...         work(tile)
    """
    interrupt = Interrupt() if interrupt is None else interrupt
    if threading.current_thread() is not threading.main_thread():
        yield interrupt
        return
    old = {s: signal.signal(s, interrupt._handle) for s in SIGNALS}
    try:
        yield interrupt
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def immediate() -> Iterator[None]:
    """Python's own SIGINT handler (``KeyboardInterrupt`` at once) for the block, inside a ``deferred()``
    one: for code with no safe points to check, such as the benchmarks."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextlib.contextmanager
def starting(interrupt: Interrupt, line: str) -> Iterator[None]:
    """Start-up, inside a ``deferred(interrupt)`` block: nothing written yet, imports under way.

    A signal during the block is recorded and raises ``KeyboardInterrupt`` when the block ends (not
    inside the import it arrived in); a second one writes ``line`` to stderr and ends the process at
    once with status ``128 + signal`` (module docstring).

    Example:
      >>> with deferred() as interrupt:
      ...     with starting(interrupt, "interrupted while starting"):
      ...         import jax   # a Ctrl-C here: KeyboardInterrupt once the import is done
    """
    interrupt._exit_line = (line.rstrip("\n") + "\n").encode()
    try:
        yield
    finally:
        interrupt._exit_line = None
    interrupt.check()
