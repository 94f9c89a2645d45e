"""The peg and slab meshes agree with their geometry, frames and BOP model info."""

import json
from collections import Counter

import numpy as np
import pytest

from hdlr.models.objects import (
    BOP_MODELS_DIR,
    PEG_OBJ_PATH,
    SLAB_OBJ_PATH,
    PegGeometry,
    SlabGeometry,
    hole_diameters,
    hole_frames,
    make_objects,
    peg_diameter,
)
from hdlr.perception.bop import load_ply


def _obj_vertices(path):
    return np.array([[float(v) for v in line.split()[1:4]]
                     for line in path.read_text().splitlines() if line.startswith("v ")])


def _edge_use(vertices, faces):
    """How many faces use each undirected edge, after welding vertices by position."""
    keys = {tuple(np.round(v, 6)) for v in vertices}
    index = {k: i for i, k in enumerate(sorted(keys))}
    welded = np.array([index[tuple(np.round(v, 6))] for v in vertices])
    counts = Counter()
    for a, b, c in welded[faces]:
        for e in ((a, b), (b, c), (c, a)):
            counts[tuple(sorted(e))] += 1
    return counts


@pytest.mark.parametrize("obj_id", [1, 2])
def test_meshes_are_closed_and_outward(obj_id):
    vertices, faces = load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
    assert set(_edge_use(vertices, faces).values()) == {2}, "every edge must join exactly two triangles"
    # Closed and outward-oriented: the signed volume is positive and matches the solid.
    v = vertices[faces]
    volume = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0
    if obj_id == 1:
        peg = PegGeometry()
        expected = np.pi * (peg.diameter * 500) ** 2 * peg.length * 1000  # mm^3, chamfer ignored
        assert 0.97 * expected < volume < expected
    else:
        slab = SlabGeometry()
        holes = sum(np.pi * (d * 500) ** 2 for d in slab.hole_diameters) * slab.thickness * 1000
        expected = slab.width * slab.height * slab.thickness * 1e9 - holes
        assert volume == pytest.approx(expected, rel=2e-3)


def test_frames_match_geometry_and_obj_is_metres():
    peg, slab = PegGeometry(), SlabGeometry()
    info = json.loads((BOP_MODELS_DIR / "models_info.json").read_text())
    assert info["1"]["symmetries_continuous"] == [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
    # O1 at the tip face centre, body along -z.
    assert info["1"]["min_z"] == pytest.approx(-peg.length * 1000)
    assert info["1"]["min_z"] + info["1"]["size_z"] == pytest.approx(0.0)
    assert info["1"]["size_x"] == pytest.approx(peg.diameter * 1000, abs=0.01)
    # O2 at the front-face centre, +z into the slab.
    assert info["2"]["min_z"] == pytest.approx(0.0) and info["2"]["size_z"] == pytest.approx(slab.thickness * 1000)
    assert info["2"]["min_x"] == pytest.approx(-slab.width * 500)
    assert info["2"]["size_y"] == pytest.approx(slab.height * 1000)
    diagonal = np.linalg.norm([slab.width, slab.height, slab.thickness])
    assert info["2"]["diameter"] == pytest.approx(1000 * diagonal, rel=1e-6)
    for obj_path, obj_id in ((PEG_OBJ_PATH, 1), (SLAB_OBJ_PATH, 2)):
        obj = _obj_vertices(obj_path)
        ply, _ = load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
        np.testing.assert_allclose(obj * 1000.0, ply, atol=1e-3)


def test_hole_frames_lie_on_front_face_at_hole_centres():
    slab = SlabGeometry()
    frames = hole_frames(slab)
    assert len(frames) == len(hole_diameters()) == 4
    vertices, faces = load_ply(BOP_MODELS_DIR / "obj_000002.ply")
    for X_O2H, d in zip(frames, hole_diameters()):
        assert X_O2H.rotation().IsExactlyIdentity()
        p = X_O2H.translation() * 1000
        assert p[2] == 0.0
        # The bore: mesh vertices at radius d/2 around the hole centre exist on the front face.
        radius = np.linalg.norm(vertices[:, :2] - p[:2], axis=1)
        ring = vertices[(np.abs(vertices[:, 2]) < 1e-6) & (np.abs(radius - d * 500) < 1e-3)]
        assert len(ring) >= 32
        assert d > peg_diameter()
    assert len(set(hole_diameters())) == 4, "holes have different diameters"


def test_committed_meshes_are_what_the_script_makes(tmp_path):
    make_objects.main(tmp_path)
    for name in ("peg.obj", "slab.obj", "peg.mtl", "slab.mtl"):
        assert (tmp_path / name).read_text() == (PEG_OBJ_PATH.parent / name).read_text(), name
    for name in ("obj_000001.ply", "obj_000002.ply", "models_info.json"):
        assert (tmp_path / "bop" / name).read_text() == (BOP_MODELS_DIR / name).read_text(), name


def test_bad_slab_geometry_is_refused():
    with pytest.raises(ValueError, match="overlap"):
        hole_frames(SlabGeometry(hole_centres_x=[0.0, 0.02, -0.09, 0.09]))
    with pytest.raises(ValueError, match="fit"):
        hole_frames(SlabGeometry(hole_diameters=[0.09, 0.048, 0.052, 0.056]))
    with pytest.raises(ValueError, match="same"):
        hole_frames(SlabGeometry(hole_diameters=[0.044]))
