"""glTF material and Blender script of an export: the glTF against the Khronos specification's rules
(checked here from the bytes, not from the builder) and pygltflib's validator; the Blender script's
text; and, where the ``bpy`` wheel is installed (``make test-blender``), a Cycles render of it."""

from __future__ import annotations

import base64
import copy
import json
import struct
from pathlib import Path

import numpy as np
import pytest

from asphaltfit._src.config.document import load_config, parse_config
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.export.blender_script import blender_script
from asphaltfit._src.export.gltf import TEXTURE_ROLES, gltf_document, roughness_from_shininess
from asphaltfit._src.export.textures import export_textures

ROOT = Path(__file__).resolve().parents[1]
SIZE = 32

pytestmark = pytest.mark.filterwarnings("ignore:octave .* aliases")

# glTF 2.0 specification, 3.6.2.2 (accessor types) and 5.1.3 (component types): components, bytes
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_COMPONENT_BYTES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
_STRUCT = {5120: "b", 5121: "B", 5122: "h", 5123: "H", 5125: "I", 5126: "f"}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    doc = copy.deepcopy(load_config(ROOT / "configs" / "asphalt.toml").doc)
    doc["scene"] = {"width": 32, "height": 24, "repeat": 0.5, "shininess": 14.0}
    cfg = parse_config(doc, path=ROOT / "configs" / "asphalt.toml")
    out = tmp_path_factory.mktemp("materials")
    paths = export_textures(cfg, out, size=SIZE, gltf=True, blender=True, progress=False)
    return cfg, paths


def _accessor_values(doc: dict, index: int, data: bytes) -> np.ndarray:
    a = doc["accessors"][index]
    view = doc["bufferViews"][a["bufferView"]]
    n = _COMPONENTS[a["type"]]
    size = _COMPONENT_BYTES[a["componentType"]]
    start = view.get("byteOffset", 0) + a.get("byteOffset", 0)
    # 3.6.2.4: accessor offsets are multiples of the component size; the data lies inside its view
    assert start % size == 0
    assert a.get("byteOffset", 0) + a["count"] * n * size <= view["byteLength"]
    values = struct.unpack_from(f"<{a['count'] * n}{_STRUCT[a['componentType']]}", data, start)
    return np.asarray(values, np.float64).reshape(a["count"], n)


def test_gltf_follows_the_specification(exported):
    cfg, paths = exported
    path = paths["gltf"]
    doc = json.loads(path.read_text())
    assert doc["asset"]["version"] == "2.0"
    (buffer,) = doc["buffers"]
    prefix = "data:application/octet-stream;base64,"
    assert buffer["uri"].startswith(prefix)
    data = base64.b64decode(buffer["uri"][len(prefix) :])
    assert buffer["byteLength"] == len(data)
    for view in doc["bufferViews"]:
        assert view["byteOffset"] + view["byteLength"] <= buffer["byteLength"]
        assert view["target"] in (34962, 34963)
    # references resolve
    assert doc["scenes"][doc["scene"]]["nodes"] == [0]
    (prim,) = doc["meshes"][doc["nodes"][0]["mesh"]]["primitives"]
    assert prim.get("mode", 4) == 4  # triangles
    attr = {k: _accessor_values(doc, i, data) for k, i in prim["attributes"].items()}
    assert set(attr) >= {"POSITION", "NORMAL", "TANGENT", "TEXCOORD_0"}
    pos_acc = doc["accessors"][prim["attributes"]["POSITION"]]
    np.testing.assert_array_equal(attr["POSITION"].min(0), pos_acc["min"])  # 3.7.2.1: POSITION bounds
    np.testing.assert_array_equal(attr["POSITION"].max(0), pos_acc["max"])
    indices = _accessor_values(doc, prim["indices"], data).astype(int).ravel()
    assert doc["accessors"][prim["indices"]]["componentType"] in (5121, 5123, 5125)
    assert indices.max() < len(attr["POSITION"]) and len(indices) % 3 == 0
    np.testing.assert_allclose(np.linalg.norm(attr["NORMAL"], axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(attr["TANGENT"][:, :3], axis=1), 1.0, atol=1e-6)
    assert set(attr["TANGENT"][:, 3]) <= {-1.0, 1.0}
    # front faces are counter-clockwise (3.7.2.1) and face the vertex normal (+y up)
    p, uv = attr["POSITION"], attr["TEXCOORD_0"]
    for a, b, c in indices.reshape(-1, 3):
        face = np.cross(p[b] - p[a], p[c] - p[a])
        assert face @ attr["NORMAL"][a] > 0 and face[1] > 0
        # uv = (x, z) * repeat + const: the scene's global UVs (repeat 0.5 here)
        m, *_ = np.linalg.lstsq(np.c_[p[[a, b, c]][:, [0, 2]], np.ones(3)], uv[[a, b, c]], rcond=None)
        np.testing.assert_allclose(m[:2], np.eye(2) * 0.5, atol=1e-6)
    # the bitangent cross(N, T) * w points toward v = 0, where glTF's +Y green points (3.9.3)
    n, t = attr["NORMAL"][0], attr["TANGENT"][0]
    bitangent = np.cross(n, t[:3]) * t[3]
    assert np.allclose(bitangent, [0.0, 0.0, -1.0])  # world -z: v decreases along it (dv/dz = +repeat)
    # material: factors in range, the normal map is a texture whose image exists beside the file
    mat = doc["materials"][prim["material"]]
    pbr = mat["pbrMetallicRoughness"]
    assert all(0.0 <= v <= 1.0 for v in pbr["baseColorFactor"])
    np.testing.assert_allclose(pbr["baseColorFactor"][:3], cfg.scene.base_color)
    assert pbr["metallicFactor"] == 0.0
    assert pbr["roughnessFactor"] == pytest.approx((2.0 / 16.0) ** 0.25)  # shininess 14
    tex = doc["textures"][mat["normalTexture"]["index"]]
    assert (path.parent / doc["images"][tex["source"]]["uri"]).name == "normal.png"
    assert (path.parent / doc["images"][tex["source"]]["uri"]).is_file()
    sampler = doc["samplers"][tex["sampler"]]
    assert sampler["wrapS"] == sampler["wrapT"] == 10497  # REPEAT: the tile repeats over the plane
    assert uv.min() == 0.0 and uv.max() == mat["extras"]["asphaltfit"]["tiles"]
    assert (path.parent / mat["extras"]["asphaltfit"]["height"]).is_file()


@pytest.mark.filterwarnings("ignore:pygltf.utils.validator is a provisional function")
def test_gltf_loads_and_validates_in_pygltflib(exported):
    pygltflib = pytest.importorskip("pygltflib", reason="pygltflib is not installed (pip install -e '.[test]')")
    from pygltflib.validator import validate

    gltf = pygltflib.GLTF2().load(str(exported[1]["gltf"]))
    validate(gltf)  # raises on an invalid accessor, buffer view, mesh mode or missing field
    assert gltf.materials[0].normalTexture.index == 0
    gltf.convert_buffers(pygltflib.BufferFormat.BINARYBLOB)  # decodes the data URI
    assert len(gltf.binary_blob()) == gltf.buffers[0].byteLength


def test_texture_roles_add_albedo_and_roughness():
    scene = load_config(ROOT / "configs" / "seed.toml").scene
    doc = gltf_document(scene, {"normal": "n.png", "albedo": "a.png", "roughness": "r.png"})
    mat = doc["materials"][0]
    slots = {
        "albedo": mat["pbrMetallicRoughness"]["baseColorTexture"],
        "roughness": mat["pbrMetallicRoughness"]["metallicRoughnessTexture"],
        "normal": mat["normalTexture"],
    }
    for role, slot in slots.items():
        assert doc["images"][doc["textures"][slot["index"]]["source"]]["name"] == role
    # a texture present: its constant factor is 1 (the texture is multiplied by the factor)
    assert mat["pbrMetallicRoughness"]["roughnessFactor"] == 1.0
    assert mat["pbrMetallicRoughness"]["baseColorFactor"] == [1.0, 1.0, 1.0, 1.0]
    assert set(TEXTURE_ROLES) == {"normal", "albedo", "roughness"}
    with pytest.raises(ValueError, match="no glTF role"):
        gltf_document(scene, {"bump": "b.png"})


def test_roughness_from_shininess_is_the_blinn_phong_equivalence():
    # Walter et al. 2007: s = 2 / alpha^2 - 2; glTF alpha = roughness^2
    for s in (1.0, 32.0, 1e4):
        r = roughness_from_shininess(s)
        assert 0.0 < r < 1.0
        assert 2.0 / (r**2) ** 2 - 2.0 == pytest.approx(s, rel=1e-12)


def test_directx_normals_are_refused_for_materials(exported, tmp_path):
    cfg, _ = exported
    for flag in ("gltf", "blender"):
        with pytest.raises(UserError, match="OpenGL"):
            export_textures(cfg, tmp_path, size=SIZE, normal_convention="directx", progress=False, **{flag: True})
    assert not any(tmp_path.iterdir())  # refused before anything was written


def test_blender_script_text(exported):
    cfg, paths = exported
    text = paths["blender"].read_text()
    code = compile(text, str(paths["blender"]), "exec")  # valid Python; bpy is imported only when run
    assert "bpy" in code.co_names
    namespace: dict = {}
    # the constants block evaluates without Blender: read the values the script will use
    constants = text.split("import bpy\n", 1)[1].split("\ndef ", 1)[0]
    exec(constants.replace("__file__", "_no_file_"), {"os": __import__("os"), "globals": lambda: {}}, namespace)
    assert namespace["COLOUR_SPACES"] == {"normal": "Non-Color", "height": "Non-Color"}
    assert namespace["TEXTURES"] == {"normal": "normal.png", "height": "height.png"}
    assert all((paths["blender"].parent / f).is_file() for f in namespace["TEXTURES"].values())
    # height 1.0 = depth texel spacings; a texel is 1 / (repeat * size) world units
    assert namespace["HEIGHT_SCALE"] == pytest.approx(cfg.depth / (0.5 * SIZE))
    assert namespace["TILES"] / namespace["REPEAT"] == pytest.approx(8.0)  # plane side in world units
    assert namespace["BASE_COLOR"][:3] == pytest.approx(cfg.scene.base_color)
    assert 'normal_map.space = "TANGENT"' in text and '"DISPLACEMENT"' in text
    with pytest.raises(ValueError, match="no Blender role"):
        blender_script(cfg.scene, {"bump": "b.png"})


# ------------------------------------------------------------------------------ Blender (optional)
@pytest.mark.slow
def test_blender_render_matches_asphaltfit_shading(exported):
    """Cycles CPU renders one tile of the script's plane straight down under a low light from +x; the
    texels whose normal faces the light are brighter, and the luminance correlates with asphaltfit's
    own top-down render of the same light (> 0.9). Needs the bpy wheel (make test-blender)."""
    import dataclasses

    bpy = pytest.importorskip("bpy", reason="bpy is not installed (make test-blender)")
    from mathutils import Vector
    from PIL import Image

    from asphaltfit._src.core.color import luminance, srgb_decode
    from asphaltfit._src.texture.normals import decode_normals
    from asphaltfit._src.texture.scene import Camera, Light, render

    cfg, paths = exported
    toward = (1.0, 0.35, 0.0)  # asphaltfit y-up world: low, from +x
    bpy.ops.wm.read_factory_settings(use_empty=True)
    namespace = {"__file__": str(paths["blender"]), "__name__": "asphaltfit_material"}
    exec(compile(paths["blender"].read_text(), str(paths["blender"]), "exec"), namespace)
    namespace["build_plane"](namespace["build_material"]())
    scene = bpy.context.scene
    tile = 1.0 / cfg.scene.repeat  # world units of one texture tile; tiles start at the plane's corner
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    cam.data.type, cam.data.ortho_scale = "ORTHO", tile
    cam.location = (tile / 2, tile / 2, 10.0)  # the tile [0, tile]^2, looking down -Z, +Y up in the image
    scene.collection.objects.link(cam)
    scene.camera = cam
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_mode = "QUATERNION"  # a sun shines along its -Z: turn +Z toward the light (x, -z, y)
    sun.rotation_quaternion = Vector((0, 0, 1)).rotation_difference(Vector((toward[0], -toward[2], toward[1])))
    scene.collection.objects.link(sun)
    scene.world = bpy.data.worlds.new("black")
    scene.world.color = (0.0, 0.0, 0.0)
    scene.render.engine = "CYCLES"
    scene.cycles.device, scene.cycles.samples = "CPU", 8
    scene.render.resolution_x = scene.render.resolution_y = SIZE
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"  # sRGB out, no filmic curve
    scene.render.filepath = str(paths["blender"].parent / "blender.png")
    bpy.ops.render.render(write_still=True)
    got = luminance(srgb_decode(np.asarray(Image.open(scene.render.filepath).convert("RGB"), np.float64) / 255))

    rgb = np.asarray(Image.open(paths["normal"]).convert("RGB"))
    normals = np.asarray(decode_normals(rgb, bits=8))
    top = dataclasses.replace(
        cfg.scene,
        camera=Camera(kind="topdown"),
        lights=(Light(direction=toward, color=(1.0, 1.0, 1.0)),),
        ambient=0.0,
        specular=0.0,
    )
    want = np.asarray(luminance(render(top, {"normal": normals})), np.float64)
    facing = normals[..., 0] > 0.2
    away = normals[..., 0] < -0.2
    assert facing.sum() > 10 and away.sum() > 10
    assert got[facing].mean() > got[away].mean()
    r = np.corrcoef(got.ravel(), want.ravel())[0, 1]
    assert r > 0.9, r


# ------------------------------------------------------- material.py against material.gltf, DirectX
def _script_parts(text: str) -> str:
    """The script's constants and its folder lookup (``_here``), which run without Blender."""
    return text.split("import bpy\n", 1)[1].split("\ndef _image_node", 1)[0]


def test_blender_script_finds_its_textures_from_any_folder(exported, tmp_path, monkeypatch):
    """``exec``-ed from another folder (no ``__file__``, or the caller's), the script reads the textures
    where the export wrote them; run as a script from a moved copy of the folder, from the copy."""
    import os
    import shutil

    _, paths = exported
    text = paths["blender"].read_text()
    folder = paths["blender"].parent.resolve()
    monkeypatch.chdir(tmp_path)  # a folder without the textures
    for given in ({}, {"__file__": str(tmp_path / "caller.py")}):
        namespace = {"os": os, **given}
        exec(_script_parts(text), namespace)
        assert namespace["HERE"] == str(folder), given
    moved = tmp_path / "moved"
    shutil.copytree(folder, moved)
    namespace = {"os": os, "__file__": str(moved / "material.py")}
    exec(_script_parts(text), namespace)
    assert namespace["HERE"] == str(moved)
    # the header's recipe names the script by its absolute path
    assert f"exec(open({str(folder / 'material.py')!r}).read())" in text


def test_blender_script_is_flat_like_gltf_unless_subdivided(exported):
    """No displacement without subdivision (glTF's plane is flat); subdivided, the midlevel is the height
    map's mean as read from height.png, so the displaced surface keeps the glTF plane as its mean; and
    ``Material.use_nodes`` (deprecated in Blender 5) is set only before 5.0."""
    import os

    from PIL import Image

    _, paths = exported
    text = paths["blender"].read_text()
    namespace = {"os": os}
    exec(_script_parts(text).replace("HERE = _here()", ""), namespace)
    assert namespace["SUBDIVISIONS"] == 0
    with Image.open(paths["height"]) as im:
        mean = np.asarray(im, np.float64).mean() / 255
    assert namespace["HEIGHT_MIDLEVEL"] == pytest.approx(mean, abs=0.5 / 255)
    assert 'if "height" in TEXTURES and SUBDIVISIONS > 0:' in text
    assert "if bpy.app.version < (5, 0, 0):" in text
    (use,) = [line for line in text.splitlines() if "use_nodes = True" in line]
    before = text.splitlines()[text.splitlines().index(use) - 1]
    assert before.strip().startswith("if bpy.app.version < (5, 0, 0):")


def _oblique_cycles(bpy, path: Path, width: int = 96, height: int = 64) -> np.ndarray:
    """The current scene from a low camera looking along the plane (Blender +Y), a sun from the side; Cycles
    CPU, a fixed seed; the luminance of the sRGB PNG written to ``path``, [H, W] in 0..255."""
    from mathutils import Vector
    from PIL import Image

    scene = bpy.context.scene
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    cam.location = (0.0, -5.0, 1.6)
    cam.rotation_mode = "QUATERNION"
    cam.rotation_quaternion = (Vector((0.0, 0.0, 0.0)) - cam.location).to_track_quat("-Z", "Y")
    cam.data.lens = 35
    scene.collection.objects.link(cam)
    scene.camera = cam
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_mode = "QUATERNION"
    sun.rotation_quaternion = Vector((0, 0, 1)).rotation_difference(Vector((0.8, 0.3, 0.5)))
    scene.collection.objects.link(sun)
    scene.world = bpy.data.worlds.new("black")
    scene.world.color = (0.0, 0.0, 0.0)
    scene.render.engine = "CYCLES"
    scene.cycles.device, scene.cycles.samples, scene.cycles.seed = "CPU", 16, 0
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return np.asarray(Image.open(path).convert("L"), np.float64)


def test_blender_script_renders_as_gltf_seen_obliquely(exported, tmp_path):
    """Blender's glTF importer reading material.gltf, and material.py building its plane, give the same
    Cycles render from a low oblique camera (correlation > 0.9999, no pixel 3 levels apart; with the
    displacement linked on the unsubdivided plane, as before, the plane was lifted by its corner texel's
    height: correlation 0.992 in this scene). Also: the material's displacement output is unlinked at
    SUBDIVISIONS = 0 and linked, at the height's mean, when subdivided. Needs the bpy wheel (make
    test-blender)."""
    bpy = pytest.importorskip("bpy", reason="bpy is not installed (make test-blender)")
    from PIL import Image

    _, paths = exported
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(paths["gltf"]))
    assert len(bpy.context.scene.objects) == 1
    gltf = _oblique_cycles(bpy, tmp_path / "gltf.png")

    bpy.ops.wm.read_factory_settings(use_empty=True)
    namespace = {"__file__": str(paths["blender"]), "__name__": "asphaltfit_material"}
    exec(compile(paths["blender"].read_text(), str(paths["blender"]), "exec"), namespace)
    material = namespace["build_material"]()
    namespace["build_plane"](material)
    script = _oblique_cycles(bpy, tmp_path / "script.png")

    assert gltf.std() > 5.0  # a lit, textured plane fills the lower part of the frame
    r = np.corrcoef(gltf.ravel(), script.ravel())[0, 1]
    assert r > 0.9999, r
    assert np.abs(gltf - script).max() <= 3, np.abs(gltf - script).max()  # the same pixels, to Cycles' noise
    output = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    assert not output.inputs["Displacement"].is_linked

    namespace["SUBDIVISIONS"] = 8
    subdivided = namespace["build_material"]("subdivided")
    output = next(n for n in subdivided.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    assert output.inputs["Displacement"].is_linked
    displacement = output.inputs["Displacement"].links[0].from_node
    with Image.open(paths["height"]) as im:
        mean = np.asarray(im, np.float64).mean() / 255
    assert displacement.inputs["Midlevel"].default_value == pytest.approx(mean, abs=1e-3)


def _convention_of(folder: Path) -> str:
    """ "opengl" or "directx", from normal.png and height.png alone: an OpenGL map's green grows with the
    slope down toward row 0's side (``ny ~ -dh/dup``), a DirectX map's against it."""
    from PIL import Image

    with Image.open(folder / "height.png") as im:
        h = np.asarray(im, np.float64)
    with Image.open(folder / "normal.png") as im:
        green = np.asarray(im.convert("RGB"), np.float64)[..., 1]
    up = np.roll(h, 1, axis=0) - np.roll(h, -1, axis=0)  # h(row - 1) - h(row + 1): the rise toward row 0
    r = np.corrcoef(green.ravel(), -up.ravel())[0, 1]
    assert abs(r) > 0.5, r
    return "opengl" if r > 0 else "directx"


def test_a_directx_export_never_leaves_a_material_reading_it_as_opengl(exported, tmp_path):
    """Into a folder whose material.gltf or material.py (of an earlier export) reads normal.png, a DirectX
    export is refused before anything is written; into one without, it writes a DirectX normal.png. After
    every export, wherever a material file reads normal.png, normal.png is OpenGL."""
    cfg, _ = exported
    earlier = {"gltf": {"gltf": True}, "blender": {"blender": True}, "both": {"gltf": True, "blender": True}}
    for name, flags in earlier.items():
        folder = tmp_path / name
        export_textures(cfg, folder, size=SIZE, progress=False, **flags)
        before = {p.name: p.read_bytes() for p in folder.iterdir()}
        with pytest.raises(UserError, match="reads normal.png as an OpenGL normal map") as refused:
            export_textures(cfg, folder, size=SIZE, normal_convention="directx", progress=False)
        assert str(folder / ("material.gltf" if "gltf" in flags else "material.py")) in str(refused.value)
        assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # nothing written
    fresh = tmp_path / "directx"
    export_textures(cfg, fresh, size=SIZE, normal_convention="directx", progress=False)
    assert _convention_of(fresh) == "directx"  # the check below tells the two apart
    for folder in tmp_path.iterdir():
        for material in ("material.gltf", "material.py"):
            if (folder / material).is_file() and "normal.png" in (folder / material).read_text():
                assert _convention_of(folder) == "opengl", folder / material
