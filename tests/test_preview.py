"""preview_figure: the named panels exist (asserted on titles and labels, not pixels)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.config import load_config
from asphaltfit._src.preview import preview_figure, write_preview

ROOT = Path(__file__).resolve().parents[1]
SIZE = 64
pytestmark = pytest.mark.filterwarnings("ignore:octave .* aliases")


@pytest.fixture(scope="module")
def configs():
    return load_config(ROOT / "configs" / "asphalt.toml"), load_config(ROOT / "configs" / "seed.toml")


def _titles(fig) -> list[str]:
    return [ax.get_title() for ax in fig.axes]


def _history(path: Path) -> Path:
    lines = ["step,loss,height.band_power_db,height.quantiles,seconds"]
    lines += [f"{s},{1.0 / (s + 1):.6g},{0.5 / (s + 1):.6g},{0.2 / (s + 1):.6g},{s * 0.1:.3f}" for s in range(20)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_rows_and_columns(configs):
    after, before = configs
    fig = preview_figure(after, compare=before, size=SIZE)
    titles = _titles(fig)
    for row in ("before", "after"):
        for col in ("height map", "normal map (RGB)", "road scene"):
            assert f"{row}: {col}" in titles
    assert not any(t.startswith("reference") for t in titles)
    assert {"octave-band power spectrum", "value quantiles", "slope distribution"} <= set(titles)
    assert "fit loss" not in titles
    spectrum = next(ax for ax in fig.axes if ax.get_title() == "octave-band power spectrum")
    assert spectrum.get_xscale() == "log" and spectrum.get_xlabel() == "frequency (cycles / pixel)"
    assert [t.get_text() for t in spectrum.get_legend().get_texts()] == ["before", "after"]
    slope = next(ax for ax in fig.axes if ax.get_title() == "slope distribution")
    assert slope.get_ylabel() == "cumulative probability"


def test_history_adds_loss_panel(configs, tmp_path):
    fig = preview_figure(configs[0], history=_history(tmp_path / "history.csv"), size=SIZE)
    loss = next(ax for ax in fig.axes if ax.get_title() == "fit loss")
    assert loss.get_yscale() == "log" and loss.get_xlabel() == "step"
    labels = [t.get_text() for t in loss.get_legend().get_texts()]
    assert "loss" in labels and "height.band_power_db" in labels


def test_fingerprint_reference_adds_curves_not_images(configs):
    after, before = configs
    fig = preview_figure(after, compare=before, reference=ROOT / "references" / "asphalt_02_height.json", size=256)
    titles = _titles(fig)
    assert not any(t.startswith("reference:") for t in titles)  # a fingerprint has no pixels
    for name in ("octave-band power spectrum", "value quantiles", "slope distribution"):
        ax = next(a for a in fig.axes if a.get_title() == name)
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert len(labels) == 3 and labels[0].startswith("reference")


def test_image_reference_adds_a_row(configs, tmp_path):
    rng = np.random.default_rng(0)
    img = tmp_path / "scan.png"
    Image.fromarray((rng.uniform(0.3, 0.7, (SIZE, SIZE)) * 255).astype(np.uint8)).save(img)
    fig = preview_figure(configs[0], reference=img, size=SIZE)
    titles = _titles(fig)
    assert {"reference: height map", "reference: normal map (RGB)", "reference: road scene"} <= set(titles)


def test_write_preview_png(configs, tmp_path):
    out = write_preview(tmp_path / "p" / "preview.png", configs[0], compare=configs[1], size=SIZE)
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size[0] >= 1000
    assert [p.name for p in out.parent.iterdir()] == ["preview.png"]
