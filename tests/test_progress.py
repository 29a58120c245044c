"""The one progress bar (tqdm): drawn only on a terminal and when enabled; positions, fields and phases."""

from __future__ import annotations

import io

from asphaltfit._src.runtime.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_silent_when_not_a_terminal_or_disabled():
    for stream, enabled in ((io.StringIO(), True), (_Terminal(), False)):
        bar = Progress(10, "fit", enabled=enabled, stream=stream)
        assert not bar.shown
        for k in range(10):
            bar.update(k + 1, loss=1.0)
            bar.phase("compiling")
        bar.close()
        assert stream.getvalue() == ""


def test_terminal_bar_shows_label_position_fields_and_phase():
    stream = _Terminal()
    with Progress(300, "fit", enabled=True, stream=stream) as bar:
        assert bar.shown
        bar.phase("compiling")
        assert "compiling" in stream.getvalue()
        bar.update(150, loss="1.97")
        shown = stream.getvalue()
        assert "fit" in shown and "150/300" in shown and "loss=1.97" in shown
        bar.advance(150)
    assert "300/300" in stream.getvalue()
    assert stream.getvalue().endswith("\n")  # the bar's line is ended


def test_update_never_passes_the_total():
    stream = _Terminal()
    bar = Progress(10, "export", enabled=True, stream=stream)
    bar.update(25)
    bar.close()
    assert "10/10" in stream.getvalue() and "25/10" not in stream.getvalue()
