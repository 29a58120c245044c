"""Strict numerics for every test: rank promotion raises, so shape bugs cannot hide behind broadcasting."""

import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")

REFERENCES = Path(
    os.environ.get("ASPHALTFIT_REFERENCES", Path(__file__).resolve().parents[2] / "shared" / "references")
)


@pytest.fixture(scope="session")
def references_dir() -> Path:
    """The CC0 reference scans beside the checkout (``../shared/references``); skips where absent."""
    if not (REFERENCES / "polyhaven_asphalt_02").is_dir():
        pytest.skip(f"reference scans not found at {REFERENCES} (set ASPHALTFIT_REFERENCES)")
    return REFERENCES
