"""Fits ``configs/photo.toml``, the default for photo references, to both shipped Poly Haven photos.

Usage::

    python scripts/fit_photo_default.py [REFERENCES_DIR] [--steps 150] [--size 512] [--out configs/photo.toml]

One fit with two photo targets (``asphalt_02_diff_1k.jpg`` and ``asphalt_04_diff_1k.jpg``, equal
weights) from :data:`START` (``asphalt.toml``'s periodic octaves, or ``--base``'s layers, a light at 45
degrees elevation): the octave amplitudes, tone, normal depth, light azimuth, ambient, specular, shininess
and albedo ramp that suit both at once. The written config keeps those values and one target, asphalt_02's photo
fingerprint (``references/asphalt_02_photo.json``), so that ``asphaltfit fit configs/photo.toml
--reference ROAD.jpg --kind photo`` fits ROAD.jpg alone from this start.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

from asphaltfit._src.config import document as config_lib
from asphaltfit._src.fit.fit_loop import run_fit
from asphaltfit._src.io.files import write_text

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_REFERENCES = Path(os.environ.get("ASPHALTFIT_REFERENCES", ROOT.parent / "shared" / "references"))

#: Statistic weights: each distance in its own units (dB; linear luminance and reflectance;
#: chromaticity), weighted to comparable sizes at the start of a fit.
WEIGHTS = (
    "{ hann_band_power_db = 1.0, hann_orientation_db = 0.5, quantiles = 200.0, channel_quantiles = 200.0,"
    " chroma_quantiles = 1000.0 }"
)

START = """
base = "{root}/configs/{base}"
name = "photo"

[photo]
effects = ["diffuse", "specular"]
elevation_deg = 45.0     # fixed: it trades off with depth (photo.py)
azimuth_deg = 135.0
diffuse = 1.0            # fixed: the albedo is free, and a common scale of the two is the same photo
ambient = 0.25
specular = 0.04
shininess = 16.0

[fit]
steps = {steps}
size = {size}
learning_rate = 0.05
schedule = "cosine"
free = ["amplitudes", "tone", "depth", "ambient", "specular", "shininess", "albedo"]
realization = "fixed"

[[fit.targets]]
reference = "{refs}/polyhaven_asphalt_02/asphalt_02_diff_1k.jpg"
kind = "photo"
weights = {weights}

[[fit.targets]]
reference = "{refs}/polyhaven_asphalt_04/asphalt_04_diff_1k.jpg"
kind = "photo"
weights = {weights}
"""

HEADER = """\
# The default for photo references (photo.py): {base}'s periodic layers rendered the way a photo
# of a road is taken (straight down, one directional light, an albedo ramp from height) and fitted, in one
# fit with two targets, to Poly Haven's asphalt_02 and asphalt_04 photos (CC0): made by
#   python scripts/fit_photo_default.py --base {base} --steps {steps} --size {size}     ({seconds:.0f} s)
# Its one target is asphalt_02's photo fingerprint; --reference replaces it:
#   asphaltfit fit configs/photo.toml --reference ROAD.jpg --kind photo --out out/road
# Free: the light's elevation and strength are fixed (they trade off with depth and with the albedo).

"""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("references", nargs="?", default=str(DEFAULT_REFERENCES))
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--out", default=str(ROOT / "configs" / "photo.toml"))
    p.add_argument("--base", default="asphalt.toml", help="the config in configs/ whose layers it starts from")
    a = p.parse_args(argv)
    refs = Path(a.references).resolve()
    if not (refs / "polyhaven_asphalt_02").is_dir():
        print(f"fit_photo_default: no Poly Haven photos under {refs}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        start = Path(tmp) / "start.toml"
        start.write_text(START.format(root=ROOT, base=a.base, refs=refs, steps=a.steps, size=a.size, weights=WEIGHTS))
        cfg = config_lib.load_config(start)
        t0 = time.perf_counter()
        result = run_fit(cfg, Path(tmp) / "fit", progress=True)
        seconds = time.perf_counter() - t0
        fitted = config_lib.parse_config(result.fitted, path=Path(tmp) / "fit" / "fitted.toml")
    h = result.history
    print(f"joint fit: {result.steps} steps, loss {h[0]['loss']:.4g} -> {h[-1]['loss']:.4g}, {seconds:.0f} s")
    one = config_lib.Target(
        reference=str(ROOT / "references" / "asphalt_02_photo.json"),
        kind="photo",
        weights=fitted.fit.targets[0].weights,
    )
    fit = dataclasses.replace(fitted.fit, targets=(one,), steps=60, size=512)
    doc = config_lib.config_document(dataclasses.replace(fitted, fit=fit), relative_to=Path(a.out).parent)
    text = HEADER.format(base=a.base, steps=a.steps, size=a.size, seconds=seconds) + config_lib.dump_config(doc)
    write_text(a.out, text)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
