"""Configs: the bundled ones load; base files merge; a written config reads back the same."""

from pathlib import Path

from asphaltfit._src import config as config_lib

ROOT = Path(__file__).resolve().parents[1]


def test_bundled_configs_load():
    seed = config_lib.load_config(ROOT / "configs" / "seed.toml")
    assert seed.fit is None and not any(o.periodic for o in seed.octaves)
    strongest = max(seed.octaves, key=lambda o: o.amplitude)
    assert strongest.kind == "3d" and sum(o.kind == "2d" for o in seed.octaves) >= 3  # as the write-up says
    asphalt = config_lib.load_config(ROOT / "configs" / "asphalt.toml")
    assert all(o.periodic for o in asphalt.octaves)
    assert asphalt.fit.targets[0].reference == str((ROOT / "references" / "asphalt_02_height.json").resolve())
    assert asphalt.depth == seed.depth  # inherited from the base


def test_base_merges_tables_and_replaces_lists(tmp_path):
    (tmp_path / "a.toml").write_text(
        "[texture]\nsize = 256\nvariant = 'fixed'\n"
        "[[octaves]]\nkind='2d'\nfrequency=0.1\namplitude=1\n[normal]\ndepth = 3.0\n"
    )
    (tmp_path / "b.toml").write_text(
        "base = 'a.toml'\n[texture]\nsize = 128\n[[octaves]]\nkind='3d'\nfrequency=0.05\namplitude=2\n"
    )
    cfg = config_lib.load_config(tmp_path / "b.toml")
    assert cfg.size == 128 and cfg.variant == "fixed" and cfg.depth == 3.0
    assert [o.kind for o in cfg.octaves] == ["3d"]


def test_dump_round_trip(tmp_path):
    cfg = config_lib.load_config(ROOT / "configs" / "asphalt.toml")
    doc = dict(cfg.raw)
    doc.pop("base", None)
    doc["fit"]["targets"][0]["reference"] = str(ROOT / "references" / "asphalt_02_height.json")
    p = tmp_path / "copy.toml"
    p.write_text(config_lib.dump_config(doc))
    again = config_lib.load_config(p)
    assert again.octaves == cfg.octaves and again.fit == cfg.fit and again.depth == cfg.depth
