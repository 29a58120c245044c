"""preview_figure: the named panels exist and hold what they say (asserted on titles, labels, the
axes' images and line data, not on pixels of the PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.config.document import load_config
from asphaltfit._src.export.preview import _density_from_quantiles, preview_figure, write_preview
from asphaltfit._src.references import fingerprint as F
from asphaltfit._src.stats.statistics import quantiles

ROOT = Path(__file__).resolve().parents[1]
SIZE = 64
pytestmark = pytest.mark.filterwarnings("ignore:octave .* aliases")


@pytest.fixture(scope="module")
def configs():
    return load_config(ROOT / "configs" / "asphalt.toml"), load_config(ROOT / "configs" / "seed.toml")


def _titles(fig) -> list[str]:
    return [ax.get_title() for ax in fig.axes]


def _axes(fig, title: str):
    return next(ax for ax in fig.axes if ax.get_title() == title)


def _lines(ax) -> dict[str, np.ndarray]:
    """{legend label: y data} of an axes' curves."""
    return {line.get_label(): np.asarray(line.get_ydata(), np.float64) for line in ax.get_lines()}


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
    assert {"octave-band power spectrum", "value quantiles", "value density", "slope distribution"} <= set(titles)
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


@pytest.fixture(scope="module")
def posterized_vs_fingerprint(configs, tmp_path_factory):
    """asphalt.toml with a tone curve flat over the middle half of its range (posterized: a third or
    more of the pixels on one level), against the asphalt_02 height fingerprint."""
    path = tmp_path_factory.mktemp("poster") / "poster.toml"
    path.write_text(
        f'base = "{(ROOT / "configs" / "asphalt.toml").as_posix()}"\n[tone]\ncurve = [0.0, 0.5, 0.5, 0.5, 1.0]\n'
    )
    reference = ROOT / "references" / "asphalt_02_height.json"
    return preview_figure(load_config(path), compare=configs[1], reference=reference, size=256), reference


@pytest.mark.parametrize("rows", ["after", "before and after, loss", "reference, before and after"])
def test_nothing_on_the_sheet_overlaps(configs, posterized_vs_fingerprint, tmp_path, rows):
    """The sheet's layout is fixed in inches (no layout engine): drawn, no two panels (with their
    titles, labels and tick labels) overlap, none overlaps the sheet's title, and all lie inside it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    after, before = configs
    if rows == "after":
        fig = preview_figure(after, size=SIZE)
    elif rows == "before and after, loss":
        fig = preview_figure(after, compare=before, history=_history(tmp_path / "history.csv"), size=SIZE)
    else:
        fig = posterized_vs_fingerprint[0]
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    boxes = [ax.get_tightbbox(renderer) for ax in fig.axes] + [fig._suptitle.get_window_extent(renderer)]
    sheet = fig.bbox
    for i, a in enumerate(boxes):
        assert sheet.x0 <= a.x0 and a.x1 <= sheet.x1 and sheet.y0 <= a.y0 and a.y1 <= sheet.y1, (i, a, sheet)
        for b in boxes[i + 1 :]:
            width = min(a.x1, b.x1) - max(a.x0, b.x0)
            height = min(a.y1, b.y1) - max(a.y0, b.y0)
            assert width <= 0 or height <= 0, (a, b)


def test_fingerprint_reference_shows_its_thumbnail(posterized_vs_fingerprint):
    fig, reference = posterized_vs_fingerprint
    thumb = F.fingerprint_thumbnail(F.read_fingerprint(reference))
    assert thumb.shape == (128, 128)
    panel = _axes(fig, "reference: height map (thumbnail, 128 x 128 px)")
    (image,) = panel.get_images()
    shown = np.asarray(image.get_array())
    # enlarged 128 -> 256 by nearest neighbour: each stored pixel a 2 x 2 block, grey levels / 255
    np.testing.assert_allclose(shown, np.repeat(np.repeat(thumb, 2, axis=0), 2, axis=1) / 255, atol=1e-6)
    assert image.get_cmap().name == "gray" and image.get_clim() == (0.0, 1.0)
    # the normal map and road scene come from the thumbnail's height: the normal tilts against the slope,
    # nx ~ -dh/dx and ny ~ -dh/dup (OpenGL: +y toward row 0), the slopes by numpy central differences of
    # the enlarged thumbnail
    from asphaltfit._src.io.images import resample

    (normal,) = _axes(fig, "reference: normal map, from the thumbnail's height").get_images()
    rgb = np.asarray(normal.get_array())
    assert rgb.shape == (256, 256, 3) and rgb.dtype == np.uint8
    n = rgb.astype(np.float64) / 255 * 2 - 1
    h = np.asarray(resample(thumb.astype(np.float32) / 255, 256), np.float64)
    ddx = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1))[1:-1, 1:-1]
    ddy = (np.roll(h, 1, axis=0) - np.roll(h, -1, axis=0))[1:-1, 1:-1]  # up the image: toward row 0
    assert np.corrcoef(n[1:-1, 1:-1, 0].ravel(), -ddx.ravel())[0, 1] > 0.8
    assert np.corrcoef(n[1:-1, 1:-1, 1].ravel(), -ddy.ravel())[0, 1] > 0.8
    assert (n[..., 2] > 0).all()
    (road,) = _axes(fig, "reference: road scene, from the thumbnail's height").get_images()
    assert np.asarray(road.get_array()).std() > 0.01  # a lit, textured road, not an empty panel
    assert not any(t.get_text() == "not available" for ax in fig.axes for t in ax.texts)
    for name in ("octave-band power spectrum", "value quantiles", "value density", "slope distribution"):
        labels = [t.get_text() for t in _axes(fig, name).get_legend().get_texts()]
        assert len(labels) == 3 and labels[0].startswith("reference")


def test_density_panel_shows_the_posterization_spike(posterized_vs_fingerprint):
    fig, reference = posterized_vs_fingerprint
    density = _axes(fig, "value density")
    assert density.get_yscale() == "log" and "8-bit level" in density.get_ylabel()
    # empty levels are drawn as gaps (NaN) on the log axis
    ref, after, before = (np.nan_to_num(_lines(density)[k]) for k in ("reference (asphalt_02)", "after", "before"))
    # the reference's curve is its level_histogram statistic itself
    np.testing.assert_allclose(ref, F.stats_at(F.read_fingerprint(reference), 256)["level_histogram"])
    assert after.sum() == pytest.approx(1.0, abs=1e-4) and ref.sum() == pytest.approx(1.0, abs=1e-4)
    assert after.max() > 0.1 and after.max() > 5 * ref.max()  # the plateau's level
    assert np.argmax(after) in (127, 128)  # the flat part's output, 0.5 = 127.5 / 255
    assert before.max() < 3 * ref.max()  # a smooth texture has no spike


def test_old_fingerprint_without_thumbnail_or_histogram(configs, tmp_path):
    """A fingerprint without a thumbnail adds curves, no image row; without ``level_histogram`` its
    density comes from its quantiles."""
    rng = np.random.default_rng(0)
    Image.fromarray((rng.uniform(0.3, 0.7, (SIZE, SIZE)) * 255).astype(np.uint8)).save(tmp_path / "scan.png")
    fp = F.fingerprint_from_image(tmp_path / "scan.png", kind="height", sizes=(SIZE,), thumbnail=None)
    del fp["stats"][str(SIZE)]["level_histogram"]
    F.write_fingerprint(tmp_path / "old.json", fp)
    fig = preview_figure(configs[0], reference=tmp_path / "old.json", size=SIZE)
    assert not any(t.startswith("reference:") for t in _titles(fig))
    lines = _lines(_axes(fig, "value density"))
    ref = np.nan_to_num(lines["reference (unknown) (from quantiles)"])
    assert ref.sum() == pytest.approx(1.0)
    levels = np.arange(256) / 255
    assert np.all(ref[(levels < 0.28) | (levels > 0.72)] == 0)  # uniform on [0.3, 0.7]


def test_density_from_quantiles_keeps_a_plateau_in_one_bin():
    rng = np.random.default_rng(0)
    values = rng.uniform(0.0, 1.0, 100_000)
    values[:20_000] = 100.2 / 255  # 20% of the pixels on one value
    edges = (np.arange(257) - 0.5) / 255
    share = _density_from_quantiles(np.asarray(quantiles(values.astype(np.float32))), edges)
    assert share.sum() == pytest.approx(1.0) and np.all(share >= 0)
    assert np.argmax(share) == 100 and share[100] == pytest.approx(0.2, abs=1.5 / 64)
    assert np.median(share) == pytest.approx(0.8 / 255, rel=0.3)


def test_image_reference_adds_a_row(configs, tmp_path):
    rng = np.random.default_rng(0)
    img = tmp_path / "scan.png"
    Image.fromarray((rng.uniform(0.3, 0.7, (SIZE, SIZE)) * 255).astype(np.uint8)).save(img)
    fig = preview_figure(configs[0], reference=img, size=SIZE)
    titles = _titles(fig)
    assert {"reference: height map", "reference: normal map (RGB)", "reference: road scene"} <= set(titles)
    labels = [t.get_text() for t in _axes(fig, "value density").get_legend().get_texts()]
    assert labels == ["reference (scan.png)", "after"]


def test_write_preview_png(configs, tmp_path):
    out = write_preview(tmp_path / "p" / "preview.png", configs[0], compare=configs[1], size=SIZE)
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size[0] >= 1000
    assert [p.name for p in out.parent.iterdir()] == ["preview.png"]


@pytest.mark.parametrize(
    "suffix, magic", [(".pdf", b"%PDF"), (".svg", b"<?xml"), (".jpg", b"\xff\xd8\xff"), (".png", b"\x89PNG")]
)
def test_write_preview_format_follows_the_suffix(tmp_path, monkeypatch, suffix, magic):
    from matplotlib.figure import Figure

    from asphaltfit._src.export import preview as preview_lib

    def small_figure(cfg, **kwargs):  # the format is what is tested here, not the sheet
        fig = Figure(figsize=(2, 1))
        fig.add_subplot().plot([0, 1], [1, 0])
        return fig

    monkeypatch.setattr(preview_lib, "preview_figure", small_figure)
    out = write_preview(tmp_path / f"sheet{suffix}", None)
    assert out.read_bytes().startswith(magic)
    if suffix == ".svg":
        assert b"<svg" in out.read_bytes()[:2000]


def test_write_preview_unknown_suffix_is_a_user_error(configs, tmp_path):
    from asphaltfit._src.core.errors import UserError

    with pytest.raises(UserError, match="unknown preview format; expected a file ending in .png, .jpg"):
        write_preview(tmp_path / "sheet.tiff", configs[0], size=SIZE)
    assert list(tmp_path.iterdir()) == []
