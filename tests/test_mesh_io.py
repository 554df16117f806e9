"""Mesh input/output: loading every format, bad input, welding and repair, GLB/NPZ export."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh
from PIL import Image

from tests.gltf_validator import assert_all_valid, assert_valid_glb
from workers import colormaps
from workers.mesh.errors import CODES, MeshError
from workers.mesh.export import export_npz, export_saliency_glb, saliency_attribute_name
from workers.mesh.gltf_container import read_glb, write_glb
from workers.mesh.load import FORMATS, load_mesh
from workers.mesh.repair import prepare_surface

ICO = trimesh.creation.icosphere(subdivisions=2)  # 162 vertices, 320 faces, closed


def write(tmp_path, data: bytes | str, name: str = "upload.bin"):
    path = tmp_path / name
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def encode(mesh: trimesh.Trimesh, fmt: str) -> bytes:
    if fmt == "gltf":
        files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(mesh), embed_buffers=True)
        return files["model.gltf"]
    data = mesh.export(file_type=fmt)
    return data.encode() if isinstance(data, str) else data


def textured_sphere() -> trimesh.Trimesh:
    mesh = trimesh.creation.uv_sphere(count=[12, 16])  # has a UV seam
    uv = np.c_[np.arctan2(mesh.vertices[:, 1], mesh.vertices[:, 0]) / (2 * np.pi) + 0.5,
               mesh.vertices[:, 2] * 0.5 + 0.5]  # fmt: skip
    pixels = (np.random.default_rng(1).random((8, 8, 3)) * 255).astype(np.uint8)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(pixels))
    return mesh


SEAM_OBJ = """# a unit square in two triangles; vertex 1 and 3 appear with two UVs each
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vt 0.5 0.5
vt 0.25 0.25
f 1/1 2/2 3/3
f 1/5 3/6 4/4
"""


# ---------------------------------------------------------------- loading


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_every_format(tmp_path, fmt):
    loaded = load_mesh(write(tmp_path, encode(ICO, fmt)), fmt)
    assert loaded.format == fmt and loaded.n_meshes == 1
    assert loaded.input.faces.shape[1] == 3 and len(loaded.input.faces) == 320
    surface = prepare_surface(loaded.input)
    # STL stores three private vertices per triangle; welding restores the sphere.
    assert len(surface.mesh.vertices) == 162 and len(surface.mesh.faces) == 320
    assert surface.stats["is_watertight"] and surface.stats["components"] == 1
    np.testing.assert_allclose(surface.mesh.area, ICO.area, rtol=1e-5)
    assert json.loads(json.dumps(loaded.summary()))["faces"] == 320


def test_vertex_order_is_the_files(tmp_path):
    for fmt in ("ply", "off", "glb", "obj"):
        loaded = load_mesh(write(tmp_path, encode(ICO, fmt)), fmt)
        np.testing.assert_allclose(loaded.input.vertices, ICO.vertices, atol=1e-6)


@pytest.mark.parametrize(
    ("fmt", "text"),
    [
        ("obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\nf 1 2 3 4\nf 2 5 6 3\n"),
        ("off", "OFF\n6 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n2 1 0\n4 0 1 2 3\n4 1 4 5 2\n"),
        (
            "ply",
            "ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\n"
            "property float z\nelement face 2\nproperty list uchar int vertex_indices\n"
            "end_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n2 1 0\n4 0 1 2 3\n4 1 4 5 2\n",
        ),
    ],
)
def test_quads_are_triangulated(tmp_path, fmt, text):
    loaded = load_mesh(write(tmp_path, text), fmt)
    assert loaded.input.faces.shape == (4, 3)
    surface = prepare_surface(loaded.input)
    np.testing.assert_allclose(surface.mesh.area, 2.0)
    assert surface.stats["boundary_edges"] == 6 and surface.stats["degenerate_faces"] == 0


def test_obj_seam_is_welded_and_mapped_back(tmp_path):
    loaded = load_mesh(write(tmp_path, SEAM_OBJ), "obj")
    mesh = loaded.input
    assert len(mesh.vertices) == 6 and loaded.input.visual.uv.shape == (6, 2)
    surface = prepare_surface(mesh)
    assert len(surface.mesh.vertices) == 4 and surface.stats["welded_vertices"] == 2
    assert surface.stats["boundary_edges"] == 4 and surface.stats["components"] == 1
    # Seam copies share a surface vertex, so they get one value back.
    values = np.arange(4, dtype=float)
    back = surface.to_input(values)
    np.testing.assert_array_equal(surface.mesh.vertices[surface.to_surface], mesh.vertices)
    np.testing.assert_array_equal(back, values[surface.to_surface])
    for position in np.unique(mesh.vertices, axis=0):
        same = np.all(mesh.vertices == position, axis=1)
        assert len(set(back[same])) == 1


def test_latin1_comment_obj_loads(tmp_path):
    data = "# créé à Zürich\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".encode("latin-1")
    assert len(load_mesh(write(tmp_path, data), "obj").input.faces) == 1


def test_textured_glb_keeps_uv_and_texture(tmp_path):
    mesh = textured_sphere()
    loaded = load_mesh(write(tmp_path, encode(mesh, "glb")), "glb")
    assert loaded.input.visual.kind == "texture"
    np.testing.assert_allclose(loaded.input.visual.uv, mesh.visual.uv, atol=1e-6)
    assert loaded.input.visual.material.baseColorTexture.size == (8, 8)


def test_scene_nodes_are_baked_and_concatenated(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(), node_name="a")
    scene.add_geometry(
        trimesh.creation.box(),
        node_name="b",
        transform=trimesh.transformations.translation_matrix([10.0, 0.0, 0.0]),
    )
    loaded = load_mesh(write(tmp_path, scene.export(file_type="glb")), "glb")
    assert loaded.n_meshes == 2 and len(loaded.input.vertices) == 16
    np.testing.assert_allclose(loaded.input.bounds, [[-0.5, -0.5, -0.5], [10.5, 0.5, 0.5]])
    assert "concatenated" in loaded.notes[0]
    surface = prepare_surface(loaded.input)
    assert surface.stats["components"] == 2 and surface.stats["is_watertight"]


def test_mirrored_node_keeps_outward_winding(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(ICO, node_name="m", transform=np.diag([-1.0, 1.0, 1.0, 1.0]))
    loaded = load_mesh(write(tmp_path, scene.export(file_type="glb")), "glb")
    assert loaded.input.volume > 0


# ---------------------------------------------------------------- bad input


def expect(tmp_path, data, fmt, code, *fragments):
    with pytest.raises(MeshError) as info:
        load_mesh(write(tmp_path, data), fmt)
    assert info.value.code == code, info.value.message
    for fragment in fragments:
        assert fragment in info.value.message
    assert info.value.to_dict() == {"code": code, "message": info.value.message}
    return info.value


def test_nan_and_inf_coordinates(tmp_path):
    text = (
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n" + "v nan 0 0\nv 0 nan 1\nv 1 1 nan\n" + "v inf 1 1\n"
    )
    text += "f 1 2 3\nf 1 3 4\nf 1 5 6\nf 1 7 8\n"
    error = expect(tmp_path, text, "obj", "non_finite", "OBJ has 3 vertices with NaN")
    assert "first at vertex 4" in error.message and "1 vertex with infinite" in error.message


def test_zero_faces(tmp_path):
    expect(tmp_path, "v 0 0 0\nv 1 0 0\nv 1 1 0\n", "obj", "no_faces", "3 vertices but no faces")
    ply = (
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n0 0 0\n1 1 1\n"
    )
    expect(tmp_path, ply, "ply", "no_faces")
    expect(tmp_path, "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", "off", "no_faces")


def test_out_of_range_face_index(tmp_path):
    ply = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\n"
        "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 7\n"
    )
    expect(tmp_path, ply, "ply", "bad_face_index", "refers to vertex 7", "3 vertices")
    # trimesh's OFF and OBJ parsers check indices themselves; their words are kept.
    off = "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 -4\n"
    expect(tmp_path, off, "off", "unparseable_mesh", "outside the range")
    expect(tmp_path, "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n", "obj", "unparseable_mesh", "OBJ")


GARBAGE = bytes(np.random.default_rng(7).integers(0, 256, 3000, dtype=np.uint8))


@pytest.mark.parametrize("fmt", FORMATS)
def test_garbage_gives_mesh_error(tmp_path, fmt):
    with pytest.raises(MeshError) as info:
        load_mesh(write(tmp_path, GARBAGE), fmt)
    assert info.value.code in ("unparseable_mesh", "empty_mesh", "no_faces")
    assert fmt.upper() in info.value.message


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("keep", [0.0, 0.3, 0.9])
def test_truncated_files_give_mesh_error(tmp_path, fmt, keep):
    data = encode(ICO, fmt)
    cut = data[: int(len(data) * keep)]
    try:
        loaded = load_mesh(write(tmp_path, cut), fmt)
    except MeshError as exc:
        assert exc.code in CODES
    else:
        # Text formats cut at a line end can still be a valid, smaller mesh.
        assert fmt in ("obj", "off", "ply") and len(loaded.input.faces) < 320


def test_truncated_glb_and_stl_messages(tmp_path):
    glb = encode(ICO, "glb")
    expect(tmp_path, glb[:1000], "glb", "unparseable_mesh", f"declares {len(glb)} bytes")
    stl = encode(ICO, "stl")
    expect(tmp_path, stl[:-50], "stl", "unparseable_mesh", "declares 320 triangles")
    expect(tmp_path, b"", "stl", "empty_mesh")


def test_gltf_external_buffer_is_refused(tmp_path):
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(ICO))
    (tmp_path / "gltf_buffer_0.bin").write_bytes(b"\0" * 16)  # must never be read
    expect(tmp_path, files["model.gltf"], "gltf", "external_resource", "gltf_buffer", "data: URI")


def test_gltf_node_cycle_is_refused(tmp_path):
    gltf = {
        "asset": {"version": "2.0"},
        "scenes": [{"nodes": [0]}],
        "nodes": [{"children": [1]}, {"children": [0]}],
    }
    expect(tmp_path, json.dumps(gltf), "gltf", "unparseable_mesh", "cycle")


def test_gltf_1_is_refused(tmp_path):
    expect(tmp_path, '{"asset": {"version": "1.0"}}', "gltf", "unparseable_mesh", "2.0")


def test_unsupported_format_and_error_codes(tmp_path):
    expect(tmp_path, "v 0 0 0", "xyz", "unsupported_format", "xyz")
    with pytest.raises(ValueError):
        MeshError("made_up", "x")


# ---------------------------------------------------------------- repair


def test_degenerate_and_duplicate_faces_are_dropped():
    vertices = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [0, 5, 0]]
    faces = [
        [0, 1, 2],
        [0, 1, 1],  # repeated index
        [0, 1, 3],  # collinear: zero area
        [2, 0, 1],  # same triangle, rotated
        [0, 2, 1],  # same triangle, flipped
    ]
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    surface = prepare_surface(mesh)
    stats = surface.stats
    assert stats["degenerate_faces"] == 2 and stats["duplicate_faces"] == 2
    assert stats["surface_faces"] == 1 and stats["surface_vertices"] == 3
    assert stats["unreferenced_vertices"] == 2
    # Unreferenced vertices map to their nearest surface vertex: (2,0,0) -> (1,0,0).
    assert surface.to_surface.tolist()[:4] == [0, 1, 2, 1]
    np.testing.assert_array_equal(surface.mesh.vertices[surface.to_surface[4]], [0, 1, 0])
    assert json.loads(json.dumps(stats)) == stats


def test_only_degenerate_faces_is_an_error():
    mesh = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2], [0, 0, 1]], process=False)
    with pytest.raises(MeshError) as info:
        prepare_surface(mesh)
    assert info.value.code == "degenerate_mesh" and "2 faces" in info.value.message


def test_weld_tolerance_and_negative_zero():
    vertices = np.array(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [-0.0, 0, 0], [1 + 1e-9, 0, 0], [0, 0, 1]]
    )
    faces = [[0, 1, 2], [3, 5, 4]]
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    exact = prepare_surface(mesh)
    assert exact.stats["welded_vertices"] == 1  # -0.0 == 0.0, 1+1e-9 != 1
    loose = prepare_surface(mesh, tolerance=1e-6)
    assert loose.stats["welded_vertices"] == 2 and loose.stats["weld_tolerance"] == 1e-6
    # Surface vertices come in order of first appearance in the input.
    assert loose.to_surface.tolist() == [0, 1, 2, 0, 1, 3]


def test_topology_counts():
    closed = prepare_surface(trimesh.creation.box()).stats
    assert closed["boundary_edges"] == 0 and closed["is_watertight"]
    fan = trimesh.Trimesh(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, -1, 0]],
        [[0, 1, 2], [0, 1, 3], [0, 1, 4]],
        process=False,
    )
    stats = prepare_surface(fan).stats
    assert stats["non_manifold_edges"] == 1 and not stats["is_watertight"]


def test_stl_welds_to_shared_vertices(tmp_path):
    loaded = load_mesh(write(tmp_path, encode(trimesh.creation.box(), "stl")), "stl")
    assert len(loaded.input.vertices) == 36
    surface = prepare_surface(loaded.input)
    assert len(surface.mesh.vertices) == 8 and surface.stats["welded_vertices"] == 28
    # Every box corner is shared by at least three of the 12 triangles.
    assert np.bincount(surface.to_surface).min() >= 3


# ---------------------------------------------------------------- export


def glb_json(path) -> dict:
    gltf, _ = read_glb(path.read_bytes())
    return gltf


def read_back(path) -> trimesh.Trimesh:
    scene = trimesh.load(path, file_type="glb", process=False)
    (mesh,) = scene.geometry.values()
    return mesh


def fake_saliency(mesh: trimesh.Trimesh) -> dict[str, np.ndarray]:
    z = mesh.vertices[:, 2]
    s = (z - z.min()) / np.ptp(z)
    return {"lee2005": s, "song2014": 1.0 - s}


def check_export(mesh: trimesh.Trimesh, path, colormap: str = "heat") -> trimesh.Trimesh:
    saliency = fake_saliency(mesh)
    export_saliency_glb(mesh, saliency, "lee2005", colormap, path)
    back = read_back(path)
    assert len(back.vertices) == len(mesh.vertices)
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-6)
    for name, values in saliency.items():
        got = back.vertex_attributes[saliency_attribute_name(name)]
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got.reshape(-1), values.astype(np.float32))
    gltf = glb_json(path)
    (primitive,) = gltf["meshes"][0]["primitives"]
    colour = gltf["accessors"][primitive["attributes"]["COLOR_0"]]
    assert (colour["componentType"], colour["type"]) == (5126, "VEC3")
    assert "NORMAL" in primitive["attributes"]
    # COLOR_0 is the colour map in linear RGB.
    _, binary = read_glb(path.read_bytes())
    view = gltf["bufferViews"][colour["bufferView"]]
    data = np.frombuffer(binary, np.float32, len(mesh.vertices) * 3, view["byteOffset"])
    expected = colormaps.apply_linear(colormap, saliency["lee2005"])
    np.testing.assert_allclose(data.reshape(-1, 3), expected, atol=1e-7)
    return back


def test_export_plain_mesh(tmp_path):
    back = check_export(ICO, tmp_path / "plain.glb")
    assert back.visual.kind == "vertex"
    np.testing.assert_allclose(back.vertex_normals, ICO.vertex_normals, atol=1e-6)
    assert_valid_glb(tmp_path / "plain.glb")


def test_export_keeps_texture_and_uvs(tmp_path):
    mesh = textured_sphere()
    back = check_export(mesh, tmp_path / "textured.glb", colormap="ember")
    assert back.visual.kind == "texture"
    assert "color" in back.visual.vertex_attributes  # trimesh's place for COLOR_0 + texture
    np.testing.assert_allclose(back.visual.uv, mesh.visual.uv, atol=1e-6)
    gltf = glb_json(tmp_path / "textured.glb")
    assert gltf["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] == {"index": 0}
    assert (
        len(gltf["images"]) == 1
        and "TEXCOORD_0" in gltf["meshes"][0]["primitives"][0]["attributes"]
    )
    assert_valid_glb(tmp_path / "textured.glb")


def test_export_of_loaded_inputs_is_valid(tmp_path):
    """Load real files of every kind, export, and validate all GLBs in one go."""
    cases = {
        "seam.obj": (SEAM_OBJ.encode(), "obj"),
        "ico.stl": (encode(ICO, "stl"), "stl"),
        "coloured.ply": (encode(_coloured(ICO), "ply"), "ply"),
        "textured.glb": (encode(textured_sphere(), "glb"), "glb"),
        "ico.gltf": (encode(ICO, "gltf"), "gltf"),
        "quads.off": (b"OFF\n5 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n9 9 9\n4 0 1 2 3\n", "off"),
    }
    outputs = []
    for name, (data, fmt) in cases.items():
        loaded = load_mesh(write(tmp_path, data, name), fmt)
        surface = prepare_surface(loaded.input)
        z = surface.mesh.vertices[:, 2]
        values = surface.to_input((z - z.min()) / max(np.ptp(z), 1e-12))
        out = tmp_path / f"{name}.out.glb"
        export_saliency_glb(loaded.input, {"lee2005": values}, "lee2005", "heat", out)
        back = read_back(out)
        assert len(back.vertices) == len(loaded.input.vertices)
        outputs.append(out)
    reports = assert_all_valid(outputs)
    # trimesh's export plus our bufferView targets leave no warnings at all.
    assert all(r["numWarnings"] == 0 for r in reports), reports


def _coloured(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    mesh = mesh.copy()
    mesh.visual.vertex_colors = np.tile([200, 10, 10, 255], (len(mesh.vertices), 1))
    return mesh


def test_input_vertex_colours_are_replaced(tmp_path):
    loaded = load_mesh(write(tmp_path, encode(_coloured(ICO), "ply")), "ply")
    assert loaded.input.visual.kind == "vertex"
    export_saliency_glb(loaded.input, {"a": np.zeros(162)}, "a", "gray", tmp_path / "g.glb")
    colours = read_back(tmp_path / "g.glb").visual.vertex_colors
    assert (colours[:, :3] == 0).all()  # gray at 0 is black, not the input's red
    assert list(loaded.input.visual.vertex_colors[0]) == [200, 10, 10, 255]  # input untouched


def test_bad_normals_become_unit(tmp_path):
    # An unreferenced vertex and a zero-area face have no normal of their own.
    mesh = trimesh.Trimesh(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [2, 0, 0]],
        [[0, 1, 2], [0, 1, 4]],
        process=False,
    )
    export_saliency_glb(mesh, {"a": np.linspace(0, 1, 5)}, "a", "heat", tmp_path / "n.glb")
    normals = read_back(tmp_path / "n.glb").vertex_normals
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    assert_valid_glb(tmp_path / "n.glb")


def _awkward_mesh() -> trimesh.Trimesh:
    """A jittered sphere plus a sliver, a zero-area face, a repeated-corner face and an
    unreferenced vertex: every branch of the normal computation."""
    rng = np.random.default_rng(7)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    v = sphere.vertices * rng.uniform(0.8, 1.2, (len(sphere.vertices), 1))
    n = len(v)
    v = np.vstack([v, [[0.0, 0.0, 1.0 + 1e-12]], [[1.0, 1e-13, 0.0]], [[9.0, 9.0, 9.0]]])
    f = np.vstack([sphere.faces, [[0, 1, n]], [[0, 0, 1]], [[2, 3, 3]], [[0, n + 1, 1]]])
    return trimesh.Trimesh(v, f, process=False)


@pytest.mark.parametrize("mesh", [ICO, _awkward_mesh(), textured_sphere()],
                         ids=["ico", "awkward", "uv_sphere"])
def test_angle_weighted_normals_are_trimeshs(mesh):
    """The export's one-pass normals are trimesh's vertex_normals, bit for bit."""
    from workers.mesh.normals import angle_weighted_normals

    fresh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    ours = angle_weighted_normals(mesh.vertices, mesh.faces)
    assert np.array_equal(ours, np.asarray(fresh.vertex_normals))


def test_export_keeps_the_files_own_normals(tmp_path):
    """Normals the input file carried are written as they are, not recomputed."""
    own = np.tile([0.0, 0.6, 0.8], (len(ICO.vertices), 1))
    mesh = trimesh.Trimesh(ICO.vertices, ICO.faces, vertex_normals=own, process=False)
    export_saliency_glb(mesh, {"a": np.zeros(len(own))}, "a", "heat", tmp_path / "own.glb")
    np.testing.assert_allclose(read_back(tmp_path / "own.glb").vertex_normals, own, atol=1e-6)


def test_export_extras_and_atomic_write(tmp_path):
    path = tmp_path / "e.glb"
    export_saliency_glb(ICO, fake_saliency(ICO), "song2014", "heat", path, extras={"v": 1})
    assert glb_json(path)["extras"] == {"salience": {"v": 1}}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.glb"]


def test_export_rejects_bad_saliency(tmp_path):
    path = tmp_path / "x.glb"
    with pytest.raises(ValueError, match="colour_by"):
        export_saliency_glb(ICO, {"a": np.zeros(162)}, "b", "heat", path)
    with pytest.raises(ValueError, match="162 vertices"):
        export_saliency_glb(ICO, {"a": np.zeros(10)}, "a", "heat", path)
    with pytest.raises(ValueError, match="non-finite"):
        export_saliency_glb(ICO, {"a": np.full(162, np.nan)}, "a", "heat", path)
    with pytest.raises(ValueError, match="colour map"):
        export_saliency_glb(ICO, {"a": np.zeros(162)}, "a", "jet", path)
    assert not path.exists()


def test_saliency_is_clipped_to_unit_interval(tmp_path):
    export_saliency_glb(ICO, {"a": np.linspace(-1, 2, 162)}, "a", "heat", tmp_path / "c.glb")
    got = read_back(tmp_path / "c.glb").vertex_attributes["_SALIENCY_A"]
    assert got.min() == 0.0 and got.max() == 1.0


def test_export_npz(tmp_path):
    saliency = fake_saliency(ICO)
    export_npz(saliency, tmp_path / "s.npz")
    with np.load(tmp_path / "s.npz") as data:
        assert sorted(data.files) == ["lee2005", "song2014"]
        assert data["lee2005"].dtype == np.float32
        np.testing.assert_array_equal(data["song2014"], saliency["song2014"].astype(np.float32))


def test_glb_container_round_trip():
    gltf = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": 3}]}
    data = write_glb(gltf, b"abc")
    assert len(data) % 4 == 0 and struct.unpack_from("<I", data, 8)[0] == len(data)
    back, binary = read_glb(data)
    assert back == gltf and binary[:3] == b"abc"
    with pytest.raises(ValueError, match="declares"):
        read_glb(data[:-4])


def test_data_uri_gltf_with_texture_loads(tmp_path):
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(textured_sphere()), embed_buffers=True)
    gltf = json.loads(files["model.gltf"])
    assert all(b["uri"].startswith("data:") for b in gltf["buffers"])
    loaded = load_mesh(write(tmp_path, files["model.gltf"]), "gltf")
    assert loaded.input.visual.kind == "texture"


# --- PLY triangle strips ---------------------------------------------------------------


def _grid(w: int, h: int) -> np.ndarray:
    """Vertices of a w × h grid in the z = 0 plane, row by row."""
    x, y = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    return np.c_[x.ravel(), y.ravel(), np.zeros(w * h)]


def _row_strip(w: int, r: int) -> list[int]:
    """The strip over grid row r: 2(w − 1) triangles, all facing +z."""
    strip = []
    for c in range(w):
        strip += [(r + 1) * w + c, r * w + c]
    return strip


def _strips_ply(vertices, strips, fmt, colours=None) -> bytes:
    props = "property float x\nproperty float y\nproperty float z\n"
    if colours is not None:
        props += "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    head = (f"ply\nformat {fmt} 1.0\ncomment element tristrips in a comment\n"
            f"element vertex {len(vertices)}\n{props}element tristrips {len(strips)}\n"
            "property list int int vertex_indices\nend_header\n").encode()  # fmt: skip
    if fmt == "ascii":
        rows = [" ".join(f"{v:g}" for v in p) + ("" if colours is None else
                " " + " ".join(str(int(c)) for c in colours[i]))
                for i, p in enumerate(vertices)]  # fmt: skip
        rows += [" ".join(str(x) for x in [len(s), *s]) for s in strips]
        return head + ("\n".join(rows) + "\n").encode()
    order = "<" if fmt == "binary_little_endian" else ">"
    fields = [("p", order + "f4", (3,))] + ([("c", "u1", (3,))] if colours is not None else [])
    vert = np.empty(len(vertices), dtype=fields)
    vert["p"] = vertices
    if colours is not None:
        vert["c"] = colours
    body = b"".join(np.array([len(s), *s], dtype=order + "i4").tobytes() for s in strips)
    return head + vert.tobytes() + body


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_triangle_strips_are_read_as_their_triangles(tmp_path, fmt):
    w, h = 5, 4
    vertices = _grid(w, h)
    # Rows 0 and 1 in one strip restarted by -1; row 2 in a strip of its own that
    # starts with its first vertex twice more, as strip stitching does: two zero-area
    # triangles that must be dropped and that count for the winding's parity.
    # Strips of different lengths, which trimesh's binary reader alone cannot read.
    row2 = _row_strip(w, 2)
    strips = [_row_strip(w, 0) + [-1] + _row_strip(w, 1), row2[:1] * 2 + row2]
    colours = np.arange(3 * w * h).reshape(-1, 3) % 256
    mesh = load_mesh(write(tmp_path, _strips_ply(vertices, strips, fmt, colours)), "ply").input
    assert len(mesh.faces) == 3 * 2 * (w - 1)  # every cell twice, no join triangle
    np.testing.assert_allclose(mesh.vertices, vertices)
    # Each grid cell is covered once, and the strip's alternating winding gives every
    # triangle the same orientation.
    assert np.allclose(mesh.face_normals, [0, 0, 1])
    np.testing.assert_allclose(mesh.area_faces, 0.5)
    assert mesh.is_winding_consistent
    assert len({tuple(sorted(f)) for f in mesh.faces.tolist()}) == len(mesh.faces)
    np.testing.assert_array_equal(mesh.visual.vertex_colors[:, :3], colours)


def test_ply_strips_that_cannot_be_read_say_why(tmp_path):
    vertices = _grid(3, 2)
    good = _strips_ply(vertices, [_row_strip(3, 0)], "binary_little_endian")
    expect(tmp_path, good[:-6], "ply", "unparseable_mesh", "tristrips element is truncated")
    lying = _strips_ply(vertices, [_row_strip(3, 0)], "ascii").replace(b"\n6 3 0", b"\n9 3 0")
    expect(tmp_path, lying, "ply", "unparseable_mesh", "does not hold its count")


@pytest.mark.parametrize("collide", [False, True])
def test_weld_groups_are_the_equal_rows_in_first_seen_order(collide, monkeypatch):
    from workers.mesh import repair
    from workers.mesh.repair import weld_groups

    if collide:  # every row in one hash slot: the table must tell rows apart by their bits
        monkeypatch.setattr(repair, "_HASH_MASK", np.uint64(0))
    rng = np.random.default_rng(3)
    base = rng.normal(size=(500, 3))
    base[:20, 0] = 0.0
    rows = base[rng.integers(0, len(base), 3000)]
    rows[rng.random(len(rows)) < 0.3, 0] *= -1.0  # -0.0 where the value is 0.0
    for cell in (0.0, 0.25):
        group, first = weld_groups(rows, cell)
        key = (np.round(rows / cell) if cell else rows) + 0.0
        # same group exactly when the (snapped) rows are equal
        _, inverse = np.unique(key, axis=0, return_inverse=True)
        pairs = {(int(a), int(b)) for a, b in zip(group, inverse.ravel(), strict=True)}
        assert len(pairs) == len(first) == len({b for _, b in pairs})
        # ids in first-seen order; each group's first row is its lowest index
        assert np.all(np.diff(first) > 0) and np.array_equal(group[first], np.arange(len(first)))
        assert all(group[i] <= group[:i + 1].max() for i in range(0, len(rows), 97))
        seen = np.full(len(first), -1)
        for i, g in enumerate(group):
            if seen[g] < 0:
                seen[g] = i
        assert np.array_equal(seen, first)
