"""``make bench --compare OLD.json``: which rows count as slower (a pure function of two bench.json records);
the accuracy-vs-time plot."""

from __future__ import annotations

import pytest

run = pytest.importorskip("benchmarks.run")  # the repository's benchmarks/ folder (absent from a wheel)


def _record(seconds: dict[tuple[str, str], float], load: float) -> dict:
    return {"rows": [{"group": g, "setting": s, "seconds": t} for (g, s), t in seconds.items()], "load_end": [load]}


def test_rows_more_than_20_percent_slower_are_flagged_and_only_those():
    old = _record({("scene", "+diffuse"): 0.010, ("scene", "none"): 0.002, ("fit", "gone"): 1.0}, 0.5)
    new = _record({("scene", "+diffuse"): 0.0125, ("scene", "none"): 0.0023, ("fit", "new row"): 3.0}, 1.5)
    text = run.compare_markdown(old, new, "old.json")
    assert "1 of 2 rows more than 20% slower than old.json" in text  # rows in only one run are not compared
    assert "+diffuse" in text and "| none |" not in text and "new row" not in text
    assert "1.25" in text  # × then


def test_no_slower_row_says_so():
    old = _record({("a", "b"): 1.0}, 0.1)
    text = run.compare_markdown(old, _record({("a", "b"): 1.19}, 0.2), "x.json")
    assert "0 of 1 rows more than 20% slower" in text


def test_pareto_plot_leaves_out_groups_without_an_accuracy(tmp_path):
    """A group whose rows are all timing only (error None) used to crash the plot (max of no errors),
    after the tables were written, so `make bench` exited 1."""
    rows = [
        run.Row("dtype", "float32", 0.02, "float32", 1e-6, "max err"),
        run.Row("dtype", "float64", 0.04, "float32", 0.0, "max err"),
        run.Row("scene", "+diffuse", 0.01, "+diffuse", None, ""),
    ]
    run.pareto_plot(rows, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 0
    run.pareto_plot([rows[2]], tmp_path / "none.png")  # nothing to plot: no file, no error
    assert not (tmp_path / "none.png").exists()
