"""A glTF 2.0 material for an export: a tiled, textured plane that every engine and viewer imports.

``gltf_document(scene, textures, ...)`` is pure: it builds the glTF JSON as a dict (no files are
read or written); ``export_textures(..., gltf=True)`` writes it as ``material.gltf`` beside the
textures it names (relative URIs, so the folder moves as one).

Conventions (glTF 2.0 specification, section 3.9 "Materials" and 3.7.2 "Meshes"):

- **Axes.** glTF is right-handed with +Y up, as asphaltfit's scene. The plane is ``y = 0`` facing
  +Y, centred on the origin, ``tiles / repeat`` world units on a side, so that ``uv = (x, z) *
  repeat`` (the scene's global UVs) shifted to start at 0: ``uv`` runs over ``[0, tiles]`` and the
  textures repeat ``tiles`` times along each side (sampler wrap ``REPEAT``).
- **Texture coordinates.** glTF's UV origin is the top-left of the image, ``v`` growing down the rows:
  texel ``(r, c)`` covers ``u in [c, c + 1) / W``, ``v in [r, r + 1) / H`` as in asphaltfit.
- **Normal map.** glTF's normal textures are tangent-space with +Y green pointing toward ``v = 0``
  (OpenGL), asphaltfit's own convention; a DirectX export cannot be referenced. The tangent is +X
  (along ``u``) with ``w = +1``: glTF's bitangent ``cross(N, T) * w = -Z`` points toward ``v = 0``, the
  scene's ``B = -z``.
- **Colours.** ``baseColorFactor`` is linear RGB (the scene's ``base_color``); a base-colour texture
  would be sRGB-coded, a metallic-roughness texture linear with roughness in G and metallic in B.
- **Roughness.** Blinn-Phong ``shininess`` s maps to roughness ``(2 / (s + 2)) ** (1/4)``: Walter et
  al.'s equivalence ``s = 2 / alpha^2 - 2`` of a Blinn-Phong lobe and a microfacet width ``alpha``,
  with glTF's ``alpha = roughness^2`` (specification appendix B). The default ``s = 32`` gives 0.49.
- The height map has no core glTF slot; it is named in ``extras.asphaltfit`` with the ``depth`` it
  was made with (height 1.0 = ``depth`` texel spacings, ``depth * world_per_texel`` world units).

Texture roles: :data:`TEXTURE_ROLES` maps an export's texture name (``"normal"``, ``"albedo"``,
``"roughness"``) to its place in the material; a new texture is one entry there.
"""

from __future__ import annotations

import base64
import dataclasses
import struct
from collections.abc import Mapping

from asphaltfit._src.texture.scene import Scene

__all__ = ["TEXTURE_ROLES", "TextureRole", "gltf_document", "roughness_from_shininess"]

# glTF enums (specification 5.1 "accessor.componentType", 5.10 "bufferView.target", 5.26 sampler)
_FLOAT = 5126
_UNSIGNED_SHORT = 5123
_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963
_LINEAR = 9729
_LINEAR_MIPMAP_LINEAR = 9987
_REPEAT = 10497


@dataclasses.dataclass(frozen=True)
class TextureRole:
    """Where an exported texture goes in a glTF material.

    Attributes:
      slot: the material property, dotted below ``material`` (``"normalTexture"``,
        ``"pbrMetallicRoughness.baseColorTexture"``).
      colour_space: ``"sRGB"`` or ``"linear"`` (glTF fixes it per slot; recorded for the reader).
    """

    slot: str
    colour_space: str


#: Export texture name -> its glTF role. ``albedo`` and ``roughness`` are written by photo fits (when
#: present in the textures given to :func:`gltf_document`); adding a texture is one line here.
TEXTURE_ROLES: dict[str, TextureRole] = {
    "normal": TextureRole(slot="normalTexture", colour_space="linear"),
    "albedo": TextureRole(slot="pbrMetallicRoughness.baseColorTexture", colour_space="sRGB"),
    "roughness": TextureRole(slot="pbrMetallicRoughness.metallicRoughnessTexture", colour_space="linear"),
}


def roughness_from_shininess(shininess: float) -> float:
    """glTF roughness for a Blinn-Phong exponent ``s > 0`` (module docstring): ``(2 / (s + 2)) ** 0.25``, in (0, 1)."""
    return (2.0 / (float(shininess) + 2.0)) ** 0.25


def _plane(half: float, tiles: float) -> tuple[bytes, dict[str, tuple]]:
    """Interleaved-free buffer of a 4-vertex quad: positions, normals, tangents, uvs, then 6 indices.

    Returns the bytes and ``{attribute: (offset, length, count, type, componentType, min, max)}``.
    """
    corners = [(-half, -half), (-half, half), (half, half), (half, -half)]  # (x, z); CCW seen from +y
    positions = [(x, 0.0, z) for x, z in corners]
    uvs = [((x + half) / (2 * half) * tiles, (z + half) / (2 * half) * tiles) for x, z in corners]
    columns = {
        "POSITION": ("VEC3", positions),
        "NORMAL": ("VEC3", [(0.0, 1.0, 0.0)] * 4),
        "TANGENT": ("VEC4", [(1.0, 0.0, 0.0, 1.0)] * 4),
        "TEXCOORD_0": ("VEC2", uvs),
    }
    data = bytearray()
    layout = {}
    for name, (kind, rows) in columns.items():
        flat = [v for row in rows for v in row]
        chunk = struct.pack(f"<{len(flat)}f", *flat)
        lo = [min(r[i] for r in rows) for i in range(len(rows[0]))]
        hi = [max(r[i] for r in rows) for i in range(len(rows[0]))]
        layout[name] = (len(data), len(chunk), len(rows), kind, _FLOAT, lo, hi)
        data += chunk
    indices = struct.pack("<6H", 0, 1, 2, 0, 2, 3)
    layout["indices"] = (len(data), len(indices), 6, "SCALAR", _UNSIGNED_SHORT, [0], [3])
    data += indices
    data += b"\0" * (-len(data) % 4)  # buffers end on a 4-byte boundary
    return bytes(data), layout


def _put(material: dict, slot: str, value: dict) -> None:
    parent = material
    *path, last = slot.split(".")
    for key in path:
        parent = parent.setdefault(key, {})
    parent[last] = value


def gltf_document(
    scene: Scene,
    textures: Mapping[str, str],
    *,
    name: str = "asphalt",
    tiles: int = 4,
    height: str | None = None,
    depth: float = 1.0,
    texture_size: int = 512,
) -> dict:
    """The glTF 2.0 JSON (a dict) of a ``tiles`` x ``tiles`` textured plane (module docstring).

    Args:
      scene: the config's scene: ``repeat`` (plane size), ``base_color``, ``shininess``.
      textures: export texture name (a key of :data:`TEXTURE_ROLES`) -> URI relative to the glTF file,
        e.g. ``{"normal": "normal.png"}``; names without a role are refused.
      name: the material's and mesh's name.
      tiles: texture repeats along each side of the plane (>= 1).
      height: the height map's URI, recorded in ``extras`` (no core glTF slot), or ``None``.
      depth: the normal map's ``depth`` (height 1.0 in texel spacings), recorded with the height.
      texture_size: texels per texture side, to state the height's world scale in ``extras``.

    Returns:
      A JSON-serializable dict (``json.dumps`` it into a ``.gltf`` file).

    Raises:
      ValueError: an unknown texture name or ``tiles < 1``.

    Example:
      >>> doc = gltf_document(cfg.scene, {"normal": "normal.png"}, height="height.png", depth=cfg.depth)
    """
    unknown = sorted(set(textures) - set(TEXTURE_ROLES))
    if unknown:
        raise ValueError(f"gltf_document: no glTF role for textures {unknown}; known: {sorted(TEXTURE_ROLES)}")
    tiles = int(tiles)
    if tiles < 1:
        raise ValueError(f"gltf_document: tiles must be >= 1, got {tiles}")
    repeat = float(scene.repeat)
    half = tiles / repeat / 2.0
    data, layout = _plane(half, float(tiles))

    views, accessors, attributes = [], [], {}
    for attr, (offset, length, count, kind, component, lo, hi) in layout.items():
        target = _ELEMENT_ARRAY_BUFFER if attr == "indices" else _ARRAY_BUFFER
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": length, "target": target})
        accessor = {"bufferView": len(views) - 1, "componentType": component, "count": count, "type": kind}
        if attr in ("POSITION", "indices"):  # POSITION must state its bounds (specification 3.7.2.1)
            accessor.update(min=lo, max=hi)
        accessors.append(accessor)
        attributes[attr] = len(accessors) - 1
    indices = attributes.pop("indices")

    base = [float(v) for v in scene.base_color]
    material: dict = {
        "name": name,
        "pbrMetallicRoughness": {
            "baseColorFactor": [*(min(max(v, 0.0), 1.0) for v in base), 1.0],
            "metallicFactor": 0.0,
            "roughnessFactor": roughness_from_shininess(float(scene.shininess)),
        },
    }
    images, gl_textures = [], []
    for texture_name, uri in textures.items():
        images.append({"uri": str(uri), "name": texture_name})
        gl_textures.append({"sampler": 0, "source": len(images) - 1, "name": texture_name})
        _put(material, TEXTURE_ROLES[texture_name].slot, {"index": len(gl_textures) - 1})
    if "roughness" in textures:  # the texture carries roughness in G: the factor multiplies it
        material["pbrMetallicRoughness"]["roughnessFactor"] = 1.0
    if "albedo" in textures:
        material["pbrMetallicRoughness"]["baseColorFactor"] = [1.0, 1.0, 1.0, 1.0]

    world_per_texel = 1.0 / (repeat * int(texture_size))
    extras = {"repeat": repeat, "tiles": tiles, "texture_size": int(texture_size)}
    if height is not None:
        extras.update(height=str(height), depth=float(depth), height_world_units=float(depth) * world_per_texel)
    material["extras"] = {"asphaltfit": extras}

    doc = {
        "asset": {"version": "2.0", "generator": "asphaltfit"},
        "scene": 0,
        "scenes": [{"name": name, "nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [{"name": name, "primitives": [{"attributes": attributes, "indices": indices, "material": 0}]}],
        "materials": [material],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [
            {
                "byteLength": len(data),
                "uri": "data:application/octet-stream;base64," + base64.b64encode(data).decode("ascii"),
            }
        ],
    }
    if images:
        doc["samplers"] = [
            {"magFilter": _LINEAR, "minFilter": _LINEAR_MIPMAP_LINEAR, "wrapS": _REPEAT, "wrapT": _REPEAT}
        ]
        doc["images"] = images
        doc["textures"] = gl_textures
    return doc
