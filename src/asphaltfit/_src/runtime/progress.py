"""The one progress display of fit, batch, export, stats and preview: a tqdm bar on a terminal, plain lines
in a log, or nothing.

``Progress(total, label, enabled=..., lines=...)`` has three modes, chosen once from the stream:

* **bar**: ``enabled`` and the stream is a terminal. A tqdm bar ``label ### n/total [elapsed<left] what``.
  Its clock keeps moving while nothing is counted (a compile, a measurement): a ticker thread redraws it
  every ``tick_seconds``. Warnings (``warnings.warn``) and :meth:`Progress.write` lines are printed above
  the bar (``tqdm.write`` clears and redraws it), never into it.
* **lines**: ``enabled``, ``lines=True`` and the stream is not a terminal (a pipe, a log file, CI). One
  plain line per phase (``fit: compiling the fit step (usually ...)``), a line with the position at most
  every ``line_every`` seconds, and a last line with the count and the time.
* **off**: otherwise; every call is a no-op.

``update(done, **fields)`` sets the position (not an increment) and shows ``fields`` after the bar;
``phase(text, usually=...)`` names what is being done now and, for a step that cannot count, how long it
usually takes.

The time left is estimated from the counted units after the first one: the first unit of a loop carries
its compilation (a fit's first step, an export's first tile), so the rate is ``(n - n1) / (t - t1)`` from
the first update ``(n1, t1)`` on, and unknown (``?``) until a second update. Times come from ``clock``
(``time.monotonic`` by default; tests pass a fake one).

Every ``update``, ``advance`` and ``phase`` is also a safe point for Ctrl-C: given an ``interrupt``
(``interrupts.Interrupt``), each first calls ``interrupt.check()``, which raises ``KeyboardInterrupt``
there after a signal, drawn or not. Callers report progress where no computation is in flight.
"""

from __future__ import annotations

import sys
import threading
import time
import warnings
from collections.abc import Callable

from tqdm import tqdm

from asphaltfit._src.core.safe_text import terminal_text

__all__ = ["Progress", "format_seconds", "remaining_seconds"]


def format_seconds(seconds: float | None) -> str:
    """``mm:ss`` (``h:mm:ss`` from an hour on); ``?`` for ``None``."""
    if seconds is None:
        return "?"
    whole = max(int(round(seconds)), 0)
    minutes, secs = divmod(whole, 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours:d}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


def remaining_seconds(done: float, total: float, first: tuple[float, float] | None, now: float) -> float | None:
    """Seconds left at ``done`` of ``total`` units, at the rate measured since ``first = (n1, t1)``, the
    position and time of the first update (module docstring); ``None`` while that rate is unknown."""
    if first is None:
        return None
    n1, t1 = first
    if done <= n1 or now <= t1:
        return None
    return max(total - done, 0.0) * (now - t1) / (done - n1)


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # no isatty, or a closed stream
        return False


class _Bar(tqdm):
    """tqdm with the clock and the time left of its :class:`Progress` (``{clock}``, ``{left}``)."""

    def __init__(self, *args, owner: Progress, **kwargs):
        self._owner = owner
        super().__init__(*args, **kwargs)

    @property
    def format_dict(self):
        d = super().format_dict
        d["clock"], d["left"] = self._owner._times()
        return d


class Progress:
    """A progress display of ``total`` units labelled ``label`` (see the module docstring)."""

    def __init__(
        self,
        total: float,
        label: str,
        *,
        enabled: bool = True,
        stream=None,
        interrupt=None,
        lines: bool = False,
        clock: Callable[[], float] = time.monotonic,
        tick_seconds: float | None = 1.0,
        line_every: float = 10.0,
    ):
        self._stream = sys.stderr if stream is None else stream
        self._interrupt = interrupt
        self._clock = clock
        self._label = terminal_text(label)  # a file name in it: no escape sequence reaches the terminal
        self._total = float(total)
        self._n = 0.0
        self._start = clock()
        self._first: tuple[float, float] | None = None  # (n, t) of the first update: the rate counts from there
        self._phase_text = ""
        self._line_every = float(line_every)
        self._last_line = self._start
        terminal = enabled and _is_terminal(self._stream)
        self.mode = "bar" if terminal else ("lines" if enabled and lines else "off")
        self._bar = None
        self._ticker = None
        self._saved_showwarning = None
        self._closed = False
        if self.mode == "bar":
            self._bar = _Bar(
                owner=self,
                total=total,
                desc=self._label,
                file=self._stream,
                leave=True,
                dynamic_ncols=True,
                bar_format="{desc} {bar} {n_fmt}/{total_fmt} [{clock}<{left}]{postfix}",
            )
            self._saved_showwarning = warnings.showwarning
            warnings.showwarning = self._show_warning
            if tick_seconds is not None:
                self._stop = threading.Event()
                self._ticker = threading.Thread(
                    target=self._tick_loop, args=(float(tick_seconds),), name="asphaltfit-progress", daemon=True
                )
                self._ticker.start()

    # ------------------------------------------------------------------ state
    @property
    def shown(self) -> bool:
        """Whether anything is written (a bar on a terminal, or lines)."""
        return self.mode != "off"

    def _times(self) -> tuple[str, str]:
        """(elapsed, time left) as shown: ``mm:ss`` each, ``?`` for an unknown time left."""
        now = self._clock()
        left = remaining_seconds(self._n, self._total, self._first, now)
        return format_seconds(now - self._start), format_seconds(left)

    # ------------------------------------------------------------------ calls
    def update(self, done: float, **fields) -> None:
        """Moves the display to ``done`` units; ``fields`` are shown after it (``loss=1.97``)."""
        self.check()
        if self.mode == "off":
            return
        done = min(float(done), self._total)
        if self._first is None and done > self._n:
            self._first = (done, self._clock())
        self._n = done
        if self.mode == "bar":
            self._bar.n = int(done) if float(done).is_integer() else done
            if fields:
                self._bar.set_postfix(fields, refresh=False)
            self._bar.refresh()
            return
        now = self._clock()
        if now - self._last_line >= self._line_every:
            self._line(self._position(fields))

    def advance(self, amount: float = 1.0) -> None:
        """Moves the display on by ``amount`` units."""
        self.update(self._n + amount)

    def phase(self, text: str, *, usually: str | None = None) -> None:
        """Shows what is being done now; ``usually`` how long it usually takes (``"5-30 s"``) where it
        cannot count."""
        self.check()
        shown = terminal_text(f"{text} (usually {usually})" if usually else text)
        if self.mode == "bar":
            self._bar.set_postfix_str(shown)
        elif self.mode == "lines" and shown != self._phase_text:
            self._line(f"{self._label}: {shown}")
        self._phase_text = shown

    def write(self, text: str) -> None:
        """Prints one line of ``text`` on the stream, above the bar when one is drawn (and always, even
        when the display is off: this is a notice, not progress)."""
        text = terminal_text(text)
        if self.mode == "bar":
            self._bar.write(text, file=self._stream)
        else:
            print(text, file=self._stream, flush=True)

    def tick(self) -> None:
        """Redraws the bar, so that its clock moves while nothing is counted (the ticker thread calls it)."""
        if self.mode == "bar" and not self._closed:
            self._bar.refresh()

    def check(self) -> None:
        """Raises ``KeyboardInterrupt`` if the ``interrupt`` given records a signal (module docstring)."""
        if self._interrupt is not None:
            self._interrupt.check()

    def close(self) -> None:
        """Ends the bar's line (lines: says how far it came and how long it took)."""
        if self._closed:
            return
        self._closed = True
        if self._ticker is not None:
            self._stop.set()
            self._ticker.join()
        if self.mode == "bar":
            if warnings.showwarning == self._show_warning:  # not replaced since (catch_warnings restores its own)
                warnings.showwarning = self._saved_showwarning
            self._bar.close()
        elif self.mode == "lines" and self._n > 0:
            elapsed = format_seconds(self._clock() - self._start)
            self._line(f"{self._label}: {_count(self._n)}/{_count(self._total)} in {elapsed}")

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers
    def _position(self, fields: dict) -> str:
        clock, left = self._times()
        extra = "".join(f", {k}={v}" for k, v in fields.items())
        return f"{self._label}: {_count(self._n)}/{_count(self._total)} [{clock}<{left}]{extra}"

    def _line(self, text: str) -> None:
        print(text, file=self._stream, flush=True)
        self._last_line = self._clock()

    def _tick_loop(self, seconds: float) -> None:
        while not self._stop.wait(seconds):
            try:
                self.tick()
            except (OSError, ValueError):  # a closed stream: nothing more to draw
                return

    def _show_warning(self, message, category, filename, lineno, file=None, line=None):
        """``warnings.showwarning`` while the bar is drawn: the warning's text above the bar."""
        text = warnings.formatwarning(message, category, filename, lineno, line)
        self._bar.write(text.rstrip("\n"), file=self._stream if file is None else file)


def _count(n: float) -> str:
    return str(int(n)) if float(n).is_integer() else f"{n:.1f}"
