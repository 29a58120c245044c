"""The one progress bar of fit, batch and export: tqdm on stderr, quiet when asked or not a terminal.

``Progress(total, label, enabled=...)`` draws a bar only when ``enabled`` and stderr is a terminal
(tqdm's ``disable=None`` rule); otherwise every call is a no-op, so log files and pipes stay clean.
``update(done, **fields)`` sets the position (not an increment) and shows ``fields`` after the bar;
``phase(text)`` names what is being done now (compiling, noise, normals, writing ...).

Every ``update``, ``advance`` and ``phase`` is also a safe point for Ctrl-C: given an ``interrupt``
(``interrupts.Interrupt``), each first calls ``interrupt.check()``, which raises ``KeyboardInterrupt``
there after a signal, drawn or not. Callers report progress where no computation is in flight.
"""

from __future__ import annotations

import sys

from tqdm import tqdm

from asphaltfit._src.safe_text import terminal_text

__all__ = ["Progress"]


class Progress:
    """A bar of ``total`` units labelled ``label`` (see the module docstring)."""

    def __init__(self, total: float, label: str, *, enabled: bool = True, stream=None, interrupt=None):
        stream = sys.stderr if stream is None else stream
        self._interrupt = interrupt
        # disable=None: tqdm turns itself off when the stream is not a terminal
        self._bar = tqdm(
            total=total,
            desc=terminal_text(label),  # a file name in it: no escape sequence reaches the terminal
            file=stream,
            disable=None if enabled else True,
            leave=True,
            dynamic_ncols=True,
            bar_format="{desc} {bar} {n_fmt}/{total_fmt} [{elapsed}<{remaining}]{postfix}",
        )

    @property
    def shown(self) -> bool:
        """Whether the bar is drawn (enabled and on a terminal)."""
        return not self._bar.disable

    def update(self, done: float, **fields) -> None:
        """Moves the bar to ``done`` units; ``fields`` are shown after it (``loss=1.97``)."""
        self.check()
        if self._bar.disable:
            return
        self._bar.n = min(done, self._bar.total)
        if fields:
            self._bar.set_postfix(fields, refresh=False)
        self._bar.refresh()

    def advance(self, amount: float = 1.0) -> None:
        """Moves the bar on by ``amount`` units."""
        self.update(self._bar.n + amount)

    def phase(self, text: str) -> None:
        """Shows what is being done now."""
        self.check()
        if not self._bar.disable:
            self._bar.set_postfix_str(terminal_text(text))

    def check(self) -> None:
        """Raises ``KeyboardInterrupt`` if the ``interrupt`` given records a signal (module docstring)."""
        if self._interrupt is not None:
            self._interrupt.check()

    def close(self) -> None:
        """Ends the bar's line."""
        self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
