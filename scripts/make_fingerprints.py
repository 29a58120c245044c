"""Measures the shipped reference fingerprints from the CC0 Poly Haven scans.

Usage::

    python scripts/make_fingerprints.py [REFERENCES_DIR] [--out references]

``REFERENCES_DIR`` defaults to ``$ASPHALTFIT_REFERENCES``, else ``../shared/references`` beside the
checkout (as the tests find them). The scans themselves are never copied: the JSONs hold their
statistics (rounded to 6 significant digits), their provenance and a 128-pixel thumbnail of each
(8-bit PNG, area-downsampled; CC0 permits it), for previews; each JSON stays under about 60 KB.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from asphaltfit._src.core.errors import UserError
from asphaltfit._src.references.fingerprint import THUMBNAIL_SIZE, fingerprint_from_image, write_fingerprint

ROOT = Path(__file__).resolve().parents[1]
SIZES = (256, 512, 1024)
DEFAULT_REFERENCES = Path(os.environ.get("ASPHALTFIT_REFERENCES", ROOT.parent / "shared" / "references"))

# Provenance from ../shared/references/README.md.
SETS = {
    "asphalt_02": {
        "folder": "polyhaven_asphalt_02",
        "material": "asphalt_02, cracked road asphalt (Poly Haven)",
        "author": "Rob Tuytel",
        "tile_size_m": 3.0,
        "origin": "polyhaven.com (CC0, polyhaven.com/license); byte-identical copy from github "
        "vipin018/3d-Game, public/textures/floor/ (md5 matches Poly Haven's)",
    },
    "asphalt_04": {
        "folder": "polyhaven_asphalt_04",
        "material": "asphalt_04, old worn asphalt with patches (Poly Haven)",
        "author": "Jenelle van Heerden, Sergej Majboroda",
        "tile_size_m": 4.04,
        "origin": "polyhaven.com (CC0, polyhaven.com/license); byte-identical copy from github "
        "eleonoradrykina/haunted-house-three-js, static/floor/asphalt_04_1k/",
    },
}
MAPS = {"height": "disp", "normal": "nor_gl", "photo": "diff"}


def jobs(references: Path):
    """(image path, kind, provenance, output name) for each shipped fingerprint."""
    for name, info in SETS.items():
        for kind, suffix in MAPS.items():
            image = references / info["folder"] / f"{name}_{suffix}_1k.jpg"
            provenance = {
                "source": f"{image.name}: Poly Haven {name} 1k, {info['origin']}",
                "licence": "CC0 1.0",
                "author": info["author"],
                "material": info["material"],
                "tile_size_m": info["tile_size_m"],
            }
            yield image, kind, provenance, f"{name}_{kind}.json"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("references", nargs="?", type=Path, default=DEFAULT_REFERENCES)
    parser.add_argument("--out", type=Path, default=ROOT / "references")
    args = parser.parse_args(argv)
    try:
        for image, kind, provenance, out_name in jobs(args.references):
            # image=False: the scans stay in ../shared; a path into it would not resolve in a user's checkout
            fp = fingerprint_from_image(
                image, kind=kind, sizes=SIZES, provenance=provenance, thumbnail=THUMBNAIL_SIZE, image=False
            )
            write_fingerprint(args.out / out_name, fp)
            print(f"wrote {args.out / out_name} ({(args.out / out_name).stat().st_size} bytes)")
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
