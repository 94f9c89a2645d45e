"""glTF 2.0 files of hdlr's meshes with a physically based (metallic-roughness) material, so Drake's
RenderEngineVtk renders them with specular highlights (its Phong path and RenderEngineGl take only a
diffuse colour and map). Plain numpy and json; the buffer is embedded as a data URI, a base-colour
texture is a PNG beside the file.

glTF is y-up and Drake turns it z-up on loading, so the vertices are written turned the other way:
the mesh lands in Drake exactly where the OBJ it came from does (tests/test_appearance.py renders both).
"""

import base64
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# p_gltf = R_GD p_drake, the inverse of Drake's y-up to z-up turn (+90 degrees about x).
_R_GLTF_DRAKE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass
class PbrMaterial:
    """glTF's metallic-roughness material: base colour (times the texture, if any), metalness and
    roughness in [0, 1]."""

    base_rgba: list
    metallic: float
    roughness: float
    texture_png: str | None = None  # file name of the base-colour texture, beside the .gltf


def read_obj(path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (N, 3), normals (N, 3), uvs (N, 2), triangles (M, 3)) of an OBJ whose faces index
    vertex, uv and normal alike (`v/v/v`, as hdlr.models.objects.make_objects writes them)."""
    v, vn, vt, faces = [], [], [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vn":
            vn.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            vt.append([float(x) for x in parts[1:3]])
        elif parts[0] == "f":
            corners = [[int(i) - 1 for i in p.split("/")] for p in parts[1:]]
            if len(corners) != 3 or any(len(set(c)) != 1 for c in corners):
                raise ValueError(f"{path}: only triangles indexing v/vt/vn alike are read, got {line!r}")
            faces.append([c[0] for c in corners])
    vertices = np.array(v, float)
    if len(vn) != len(v) or len(vt) != len(v):
        raise ValueError(f"{path}: needs one normal and one uv per vertex")
    return vertices, np.array(vn, float), np.array(vt, float), np.array(faces, np.uint32)


def box_mesh(size) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A box of `size` (x, y, z) centred at the origin: 24 vertices (flat normals), 12 triangles."""
    half = np.asarray(size, float) / 2
    vertices, normals, uvs, faces = [], [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            a, b = [k for k in range(3) if k != axis]
            corners = []
            for ua, ub in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis], p[a], p[b] = sign * half[axis], ua * half[a], ub * half[b]
                corners.append(p)
            start = len(vertices)
            vertices += corners
            normals += [n] * 4
            uvs += [(0, 0), (1, 0), (1, 1), (0, 1)]
            quad = [(0, 1, 2), (0, 2, 3)]
            # Counter-clockwise seen from outside: flip where the corner order winds inward.
            if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), n) < 0:
                quad = [(0, 2, 1), (0, 3, 2)]
            faces += [[start + i for i in tri] for tri in quad]
    return np.array(vertices), np.array(normals), np.array(uvs, float), np.array(faces, np.uint32)


def gltf_document(vertices, normals, uvs, faces, material: PbrMaterial) -> dict:
    """The glTF JSON of one mesh (metres, Drake's z-up frame) with `material`."""
    v = (np.asarray(vertices, float) @ _R_GLTF_DRAKE.T).astype(np.float32)
    n = (np.asarray(normals, float) @ _R_GLTF_DRAKE.T).astype(np.float32)
    uv = np.asarray(uvs, float).astype(np.float32).copy()
    uv[:, 1] = 1.0 - uv[:, 1]  # glTF's uv origin is the top left, OBJ's the bottom left
    blobs = [v.tobytes(), n.tobytes(), uv.tobytes(), np.asarray(faces, np.uint32).tobytes()]
    offsets = np.cumsum([0] + [len(b) for b in blobs])
    data = b"".join(blobs)
    views = [{"buffer": 0, "byteOffset": int(offsets[i]), "byteLength": len(blob),
              "target": 34962 if i < 3 else 34963} for i, blob in enumerate(blobs)]
    accessors = [
        {"bufferView": 0, "componentType": 5126, "count": len(v), "type": "VEC3",
         "min": v.min(axis=0).tolist(), "max": v.max(axis=0).tolist()},
        {"bufferView": 1, "componentType": 5126, "count": len(n), "type": "VEC3"},
        {"bufferView": 2, "componentType": 5126, "count": len(uv), "type": "VEC2"},
        {"bufferView": 3, "componentType": 5125, "count": int(np.asarray(faces).size), "type": "SCALAR"},
    ]
    pbr = {"baseColorFactor": [float(c) for c in material.base_rgba],
           "metallicFactor": float(material.metallic), "roughnessFactor": float(material.roughness)}
    document = {
        "asset": {"version": "2.0", "generator": "hdlr.perception.gltf_mesh"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2},
                                    "indices": 3, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": pbr}],
        "buffers": [{"byteLength": len(data),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(data).decode()}],
        "bufferViews": views, "accessors": accessors,
    }
    if material.texture_png is not None:
        document["images"] = [{"uri": material.texture_png}]
        document["samplers"] = [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}]
        document["textures"] = [{"source": 0, "sampler": 0}]
        pbr["baseColorTexture"] = {"index": 0}
    return document


def write_gltf(path, vertices, normals, uvs, faces, material: PbrMaterial) -> str:
    """Writes the .gltf (atomically: parallel builds never read half a file); returns its path."""
    path = Path(path)
    text = json.dumps(gltf_document(vertices, normals, uvs, faces, material))
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(handle, "w") as f:
        f.write(text)
    os.replace(temporary, path)
    return str(path)


def content_name(*parts) -> str:
    """A short hash of `parts` (arrays and plain values): a file name that is its content."""
    digest = hashlib.sha256()
    for part in parts:
        digest.update(np.ascontiguousarray(part).tobytes() if isinstance(part, np.ndarray) else repr(part).encode())
    return digest.hexdigest()[:24]
