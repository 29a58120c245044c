"""docs/config.md's config reference is the generated one; every key the validator reads is in it, with
the default ``parse_config`` really gives a missing key. Derived configs patch one octave by name or
index."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from asphaltfit._src.cli.main import main
from asphaltfit._src.config import document as config_lib
from asphaltfit._src.config import reference as ref
from asphaltfit._src.config import tables
from asphaltfit._src.core.errors import ConfigErrors

ROOT = Path(__file__).resolve().parents[1]


def test_readme_section_is_the_generated_reference():
    text = (ROOT / "docs" / "config.md").read_text(encoding="utf-8")
    start, end = text.index(ref.BEGIN), text.index(ref.END) + len(ref.END)
    assert text[start:end] + "\n" == ref.reference_markdown(), "run: asphaltfit config-reference --write docs/config.md"


def test_every_allowed_key_of_every_table_is_documented():
    """Independent of the recorder: each table's allowed-key tuple in config/document.py / scene.py appears."""
    from asphaltfit._src.texture import scene

    rows = ref.reference_rows()
    keys = {heading: {r[0] for r in table} for heading, table in rows.items()}
    assert keys["top level"] == {"base", "name"}  # the other top keys are tables
    assert keys["[texture]"] == set(config_lib.TEXTURE_KEYS)
    assert keys["[[octaves]]"] == set(config_lib.OCTAVE_KEYS)
    assert keys["[tone]"] == set(config_lib.TONE_KEYS)
    assert keys["[normal]"] == set(config_lib.NORMAL_KEYS)
    assert keys["[fit]"] == set(config_lib.FIT_KEYS) - {"targets"}
    assert keys["[[fit.targets]]"] == set(config_lib.TARGET_KEYS)
    assert keys["[scene]"] == {f for f in tables.scene_table(scene.default_scene())} - {"camera", "lights"} | {
        "mip_levels"
    }
    assert keys["[scene.camera]"] == {"kind", "position", "look_at", "fov_deg"}
    assert keys["[[scene.lights]]"] == {"direction", "color"}
    assert keys["[photo]"] == set(tables.PHOTO_KEYS)


def test_stated_defaults_are_what_a_missing_key_gives():
    """Each default, read back as TOML, equals the value config_document writes for a config that
    leaves the key out (octave, light and target tables present but empty)."""
    doc = {
        "octaves": [{}],
        "scene": {"lights": [{}]},
        "fit": {"targets": [{"reference": "x.png"}]},
    }
    written = config_lib.config_document(config_lib.parse_config(doc, path=ROOT / "probe.toml"))
    where = {
        "top level": written,
        "[tone]": written.get("tone", {}),  # no curve: no [tone] table written
        "[[octaves]]": written["octaves"][0],
        "[scene.camera]": written["scene"]["camera"],
        "[[scene.lights]]": written["scene"]["lights"][0],
        "[[fit.targets]]": written["fit"]["targets"][0],
    }
    checked = 0
    for heading, rows in ref.reference_rows().items():
        table = where.get(heading)
        if table is None:
            table = written
            for part in heading.strip("[]").split("."):
                table = table[part]
        for key, _expected, default, _meaning in rows:
            if default in ("none", "required") or key in ("weights", "base"):
                assert key not in table or key in ("weights", "reference"), (heading, key)
                continue
            want = tomllib.loads(f"v = {default}")["v"]
            got = table.get(key, "") if key == "name" else table[key]
            assert got == want, (heading, key, got, want)
            checked += 1
    assert checked >= 40  # 44 rows with a concrete default when written


def test_meanings_cover_exactly_the_keys_read(monkeypatch):
    monkeypatch.setitem(ref.MEANINGS, "texture.colour", "a key the validator does not read")
    with pytest.raises(ValueError, match="does not read: \\['texture.colour'\\]"):
        ref.reference_rows()
    monkeypatch.delitem(ref.MEANINGS, "texture.colour")
    monkeypatch.delitem(ref.MEANINGS, "texture.size")
    with pytest.raises(ValueError, match="texture.size has no meaning"):
        ref.reference_rows()


def test_cli_prints_and_writes_the_reference(tmp_path, capsys):
    assert main(["config-reference"]) == 0
    assert capsys.readouterr().out == ref.reference_markdown()
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\n{ref.BEGIN}\nstale\n{ref.END}\n\nrest\n")
    assert main(["config-reference", "--write", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# title\n\n" + ref.BEGIN) and text.endswith(ref.END + "\n\nrest\n")
    assert "stale" not in text and "| `frequency` |" in text
    (tmp_path / "other.md").write_text("no section\n")
    assert main(["config-reference", "--write", str(tmp_path / "other.md")]) == 2
    assert "no config reference section" in capsys.readouterr().err


# ------------------------------------------------------------------ derived configs: one octave
BASE = """
[texture]
size = 64
[[octaves]]
name = "coarse"
kind = "2d"
frequency = 0.0625
amplitude = 1.0
periodic = true
[[octaves]]
name = "fine"
kind = "2d"
frequency = 0.25
amplitude = 0.5
[[octaves]]
kind = "3d"
frequency = 0.125
amplitude = 0.25
"""


def _derived(tmp_path, text):
    (tmp_path / "base.toml").write_text(BASE)
    path = tmp_path / "derived.toml"
    path.write_text('base = "base.toml"\n' + text)
    return config_lib.load_config(path)


def test_octave_patched_by_name_and_by_index(tmp_path):
    (tmp_path / "b.toml").write_text(BASE)
    base = config_lib.load_config(tmp_path / "b.toml")
    cfg = _derived(tmp_path, "[octaves.fine]\namplitude = 0.3\n[octaves.2]\nz = 0.5\n")
    assert [o.amplitude for o in cfg.octaves] == [1.0, 0.3, 0.25]
    assert [o.z for o in cfg.octaves] == [0.0, 0.0, 0.5]
    assert cfg.octave_names == ("coarse", "fine", "")
    # everything not named is the base's
    assert cfg.octaves[0] == base.octaves[0]
    assert cfg.octaves[1].frequency == base.octaves[1].frequency
    # the written config is complete and keeps the names
    doc = config_lib.config_document(cfg)
    assert "base" not in doc and len(doc["octaves"]) == 3
    assert [o["name"] for o in doc["octaves"]] == ["coarse", "fine", ""]
    assert config_lib.parse_config(doc, path=cfg.path) == cfg


def test_octave_patch_errors(tmp_path):
    with pytest.raises(ConfigErrors) as e:
        _derived(tmp_path, "[octaves.medium]\namplitude = 0.3\n[octaves.7]\nz = 1.0\n")
    assert e.value.problems == [
        'octaves.medium: no such entry in the base; expected one of "coarse", "fine", an index 0..2',
        'octaves.7: no such entry in the base; expected one of "coarse", "fine", an index 0..2',
    ]
    with pytest.raises(ConfigErrors) as e:  # a patched value is validated like any other
        _derived(tmp_path, "[octaves.fine]\namplitude = -1\n")
    assert e.value.problems == ["octaves[1].amplitude: got -1; expected a number >= 0"]
    with pytest.raises(ConfigErrors, match="a name no other octave has"):
        config_lib.parse_config(
            {"octaves": [{"name": "a", "frequency": 0.1}, {"name": "a", "frequency": 0.2}]}, path="dup.toml"
        )


def test_hints_are_valid_toml():
    """Every 'try ...' hint of a sample of bad configs parses as TOML (never 'frequency = 5/512')."""
    docs = [
        {"texture": {"size": 512, "varient": "glm"}, "octaves": [{"frequency": 0.013, "periodic": True}]},
        {"octaves": [{"kind": "2D", "frequency": 0.1}], "fit": {"free": ["amplitudez"], "optimiser": "adam"}},
        {"octaves": [{"frequency": 0.1, "periodic": True, "kind": "3d"}], "normal": {"stencl": "sobel3"}},
    ]
    hints = []
    for doc in docs:
        with pytest.raises(ConfigErrors) as e:
            config_lib.parse_config(doc, path="x.toml")
        hints += [p.hint for p in e.value.details if p.hint]
    assert len(hints) >= 5
    for hint in hints:
        assert re.fullmatch(r"[A-Za-z0-9_]+ = .+", hint), hint
        tomllib.loads(hint)
