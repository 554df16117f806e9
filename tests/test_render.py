"""The ray-cast renderer: geometry of the cameras, hits against a brute-force ray test,
colourings, viewpoint sets, best viewpoints, the image-based LOD error, thumbnails."""

from __future__ import annotations

import io
import json

import fast_simplification
import numpy as np
import pytest
import trimesh
from PIL import Image as PILImage

from tests.meshes import bumpy_sphere, encode, sphere
from workers import colormaps
from workers.metrics.image import ImageError, comparison_views
from workers.render import (
    ConstantColour,
    Renderer,
    ScalarColours,
    Shading,
    TextureColours,
    VertexColours,
    attention_views,
    best_view_set,
    best_viewpoint,
    mesh_colouring,
    picture,
    render,
    sphere_views,
    view_basis,
)

FLAT = Shading(ambient=0.0, diffuse=1.0, smooth=False)


# ---------------------------------------------------------------- cameras and hits
@pytest.mark.parametrize("view", [(0, 0), (90, 0), (180, 0), (270, 0), (0, 90), (0, -90)])
def test_unit_cube_along_an_axis_is_a_square_of_the_orthographic_area(view):
    cube = trimesh.creation.box()  # unit cube centred at the origin
    r = Renderer(cube)
    img = render(r, *view, 160, 120, shading=FLAT)
    side = 1.0 / img.camera.pixel_size  # the cube's side in pixels
    area = img.mask.sum()
    # Pixel centres inside a side-long square: the count differs from side² by at
    # most one row and one column of partly covered pixels.
    assert abs(area - side**2) <= 2 * side + 1, (area, side**2)
    rows, cols = np.nonzero(img.mask)
    h, w = rows.max() - rows.min() + 1, cols.max() - cols.min() + 1
    assert h * w == area and abs(h - w) <= 1  # a filled, axis-aligned square
    assert abs(h - side) <= 1
    # Centred in the image.
    assert abs((rows.min() + rows.max()) / 2 - 59.5) <= 0.5
    assert abs((cols.min() + cols.max()) / 2 - 79.5) <= 0.5
    # The visible face is flat at distance 0.5 from the centre, lit head-on.
    radius = r.frame.radius
    np.testing.assert_allclose(img.depth[img.mask], radius - 0.5, atol=1e-5)
    assert np.all(np.isinf(img.depth[~img.mask]))
    assert np.all(img.rgb[img.mask] == img.rgb[img.mask][0])
    assert np.all(img.rgb[~img.mask] == 255)


def test_pixel_area_scales_with_the_margin_and_the_image_size():
    cube = trimesh.creation.box()
    r = Renderer(cube)
    a = render(r, 0, 0, 100, 100, margin=0.0).mask.sum()
    b = render(r, 0, 0, 200, 300, margin=0.0).mask.sum()
    c = render(r, 0, 0, 100, 100, margin=1.0).mask.sum()
    assert abs(b / a - 4.0) < 0.15  # shorter side doubles → 4× the pixels
    assert abs(a / c - 4.0) < 0.3  # twice the field of view → a quarter


def _moller_trumbore(origins, direction, tri, eps=1e-12):
    """Brute force: every ray against every triangle. Returns (t, face, u, v) of the
    nearest hit per ray (t = inf, face = −1 on a miss)."""
    v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(direction, e2)  # (m, 3)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > eps
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origins[:, None, :] - v0[None]  # (k, m, 3)
    u = np.einsum("kmj,mj->km", s, p) * inv
    q = np.cross(s, e1[None])
    v = np.einsum("j,kmj->km", direction, q) * inv
    t = np.einsum("mj,kmj->km", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(hit, t, np.inf)
    face = t.argmin(axis=1)
    best = t[np.arange(len(t)), face]
    face = np.where(np.isfinite(best), face, -1)
    k = np.arange(len(t))
    return best, face, u[k, face], v[k, face]


@pytest.mark.parametrize("view", [(20, 10), (200, -35), (75, 80)])
def test_face_ids_and_barycentrics_match_a_brute_force_ray_test(view):
    rng = np.random.default_rng(3)
    mesh = trimesh.creation.torus(1.0, 0.35, major_sections=24, minor_sections=12)
    mesh = trimesh.Trimesh(mesh.vertices + rng.normal(0, 0.02, mesh.vertices.shape),
                           mesh.faces, process=False)
    r = Renderer(mesh)
    hits = r.cast(r.camera(*view, 64, 48))
    cam = hits.camera
    origins, directions = cam.rays()
    c, radius = np.asarray(r.frame.centre), r.frame.radius
    o = origins.astype(np.float64) * radius + c
    d = directions[0].astype(np.float64)
    t, face, u, v = _moller_trumbore(o, d, mesh.vertices[mesh.faces])
    got = hits.face.ravel()
    assert (got >= 0).sum() > 150  # the torus fills a fair part of the picture
    same = got == face
    # Rays through an edge may pick either neighbour, at the same distance.
    differ = ~same
    assert differ.mean() < 0.01
    hit_both = differ & (got >= 0) & (face >= 0)
    depth = hits.depth.ravel()
    t_depth = (t - (4.0 - 1.0) * radius)  # rays start 4 radii out; depth from 1 radius
    np.testing.assert_allclose(depth[hit_both], t_depth[hit_both], atol=1e-4)
    m = same & (face >= 0)
    np.testing.assert_allclose(depth[m], t_depth[m], atol=1e-4)
    bary = hits.barycentric.reshape(-1, 3)
    np.testing.assert_allclose(bary[m, 1], u[m], atol=1e-4)
    np.testing.assert_allclose(bary[m, 2], v[m], atol=1e-4)
    np.testing.assert_allclose(bary[m].sum(axis=1), 1.0, atol=1e-5)


def test_culled_rays_would_all_have_missed():
    # Small faces plus a few long slivers: the culling grid's two cases.
    torus = trimesh.creation.torus(1.0, 0.3, major_sections=64, minor_sections=16)
    sliver = trimesh.Trimesh([[-1.6, -0.2, 0.9], [1.6, -0.25, 0.9], [1.6, -0.2, 0.95]],
                             [[0, 1, 2]])
    mesh = trimesh.util.concatenate([torus, sliver])
    r = Renderer(mesh)
    culled = 0
    for az, el in attention_views().viewpoints[::5]:
        cam = r.camera(az, el, 120, 90)
        hits = r.cast(cam)
        origins, directions = cam.rays()
        full = r._scene.intersect(origins, directions)[0]  # every pixel, no culling
        np.testing.assert_array_equal(hits.face.ravel() >= 0, full >= 0)
        culled += hits.rays < cam.width * cam.height
    assert culled >= 10  # the grid culls in most views


def test_direct_embree_hits_are_the_wrappers_hit_for_hit():
    # workers.render.embree calls Embree's C API itself; embreex's wrapper over the
    # same library is the reference: every ray's face, u, v and distance must agree.
    import sys

    from workers.render import embree

    if sys.platform.startswith("linux"):
        assert embree.direct_available()  # else the renderer runs the slow wrapper
    torus = trimesh.creation.torus(1.0, 0.3, major_sections=48, minor_sections=12)
    sliver = trimesh.Trimesh([[-1.6, -0.2, 0.9], [1.6, -0.25, 0.9], [1.6, -0.2, 0.95]],
                             [[0, 1, 2]])
    for mesh in (bumpy_sphere(3, direction=(1, 1, 0)), trimesh.util.concatenate([torus, sliver])):
        r = Renderer(mesh)
        wrapper = embree._WrapperScene(r._normalised, r.faces)
        rng = np.random.default_rng(0)
        for az, el in attention_views().viewpoints[::7]:
            origins, directions = r.camera(az, el, 80, 60).rays()
            got = r._scene.intersect(origins, directions)
            want = wrapper.intersect(origins, directions)
            assert (got[0] >= 0).any() and (got[0] < 0).any()
            for a, b in zip(got, want, strict=True):
                np.testing.assert_array_equal(a, b)
        # Rays in every direction, one direction row shared or one per ray.
        o = rng.normal(0, 2, (500, 3)).astype(np.float32)
        d = rng.normal(0, 1, (500, 3)).astype(np.float32)
        for a, b in zip(r._scene.intersect(o, d), wrapper.intersect(o, d), strict=True):
            np.testing.assert_array_equal(a, b)
        one = r._scene.intersect(o, d[:1])
        for a, b in zip(one, r._scene.intersect(o, np.repeat(d[:1], len(o), axis=0)),
                        strict=True):
            np.testing.assert_array_equal(a, b)


def test_embree_scene_refuses_faces_outside_the_vertices():
    from workers.render.embree import Scene

    v = np.eye(3, dtype=np.float32)
    for faces in ([[0, 1, 3]], [[0, -1, 2]]):
        with pytest.raises(ValueError, match="out of range"):
            Scene(v, np.asarray(faces))
    assert (Scene(v, np.asarray([[0, 1, 2]])).intersect(
        np.full((1, 3), 0.2, np.float32) - [[0, 0, 1]], np.array([[0, 0, 1]], np.float32))[0]
        == 0).all()


def test_views_cast_on_threads_give_the_hits_of_one_thread(monkeypatch):
    mesh = bumpy_sphere(4, direction=(0, 1, 1))
    r = Renderer(mesh)
    cams = [r.camera(az, el, 300, 260) for az, el in attention_views().viewpoints[::9]]
    monkeypatch.setenv("SALIENCE_THREADS", "1")
    one = [r.cast(c) for c in cams]
    monkeypatch.setenv("SALIENCE_THREADS", "4")
    from workers.render import raycast

    monkeypatch.setattr(raycast, "_CHUNK_RAYS", 4096)  # many chunks, on the pool
    many = [r.cast(c) for c in cams]
    for a, b in zip(one, many, strict=True):
        np.testing.assert_array_equal(a.face, b.face)
        np.testing.assert_array_equal(a.barycentric, b.barycentric)
        np.testing.assert_array_equal(a.depth, b.depth)


def test_hit_points_project_back_onto_their_pixels_and_nearest_vertex_is_nearest():
    mesh = bumpy_sphere(3, direction=(1, 1, 0))
    r = Renderer(mesh)
    img = render(r, 40, 25, 64, 48)
    pts = r.points(img.hits)
    m = img.mask
    px, depth = img.camera.project(pts[m])
    rows, cols = np.nonzero(m)
    np.testing.assert_allclose(px[:, 0], cols, atol=1e-3)
    np.testing.assert_allclose(px[:, 1], rows, atol=1e-3)
    np.testing.assert_allclose(depth, img.depth[m], atol=1e-4)
    back = img.camera.unproject(px, depth)
    np.testing.assert_allclose(back, pts[m], atol=1e-6)
    # Nearest vertex: brute force over the hit face's corners.
    fv = mesh.faces[img.face[m]]
    dist = np.linalg.norm(mesh.vertices[fv] - pts[m][:, None], axis=2)
    np.testing.assert_array_equal(img.nearest_vertex[m], fv[np.arange(len(fv)), dist.argmin(1)])
    assert np.all(img.nearest_vertex[~m] == -1)


def test_views_are_upright_and_right_handed():
    # A sphere whose upper half (y > 0, the default up axis) is red, +x half marked.
    mesh = sphere(3)
    colours = np.full((len(mesh.vertices), 3), 60, np.uint8)
    colours[mesh.vertices[:, 1] > 0, 0] = 255
    img = render(Renderer(mesh), 0, 0, 40, 40, VertexColours(colours), FLAT)
    top, bottom = img.rgb[8:14, 17:23, 0].mean(), img.rgb[26:32, 17:23, 0].mean()
    assert top > 150 > bottom
    # Azimuth 0 looks from +z: +x is on the right; the basis is right-handed.
    pos, right, up = view_basis(0, 0)
    np.testing.assert_allclose([pos, right, up], np.eye(3)[[2, 0, 1]], atol=1e-12)
    for az, el in sphere_views(20):
        pos, right, up = view_basis(az, el, "z")
        np.testing.assert_allclose(np.cross(right, up), pos, atol=1e-12)
        assert up[2] >= -1e-12  # up never points down (Matlab's camera)


def test_intersection_counts_cross_every_surface():
    mesh = trimesh.creation.torus(1.0, 0.3, major_sections=48, minor_sections=16)
    r = Renderer(mesh)
    o = np.array([[-3.0, 0.0, 0.0], [0.0, 0.0, 3.0], [1.0, 0.0, 3.0], [-3.0, 0.0, 0.9]])
    d = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    # In the torus's plane through both tubes: 4 crossings; down its axis: none;
    # down through one tube: 2; above the torus: none.
    np.testing.assert_array_equal(r.intersection_counts(o, d), [4, 0, 2, 0])
    np.testing.assert_array_equal(r.intersection_counts(o[:1], d[:1], max_hits=3), [3])


def test_ray_distances_to_the_first_hit_and_none_along_a_zero_direction():
    import warnings

    r = Renderer(trimesh.creation.box(extents=(2.0, 2.0, 2.0)))
    o = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 3.0], [0.0, 0.0, 3.0], [0.0, 0.0, 0.0]])
    d = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a zero direction is no division by zero
        dist = r.ray_distances(o, d)
    np.testing.assert_allclose(dist[:2], [1.0, 2.0], atol=1e-5)
    assert np.isinf(dist[2]) and np.isinf(dist[3])


# ---------------------------------------------------------------- colours
def test_colourings_give_their_colours_head_on():
    quad = trimesh.Trimesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]],
                           [[0, 1, 2], [0, 2, 3]], process=False)
    r = Renderer(quad)
    # Texture: 2×2 texels, v = 0 at the bottom (trimesh's convention).
    tex = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 0]]], np.uint8)
    tex = np.kron(tex, np.ones((4, 4, 1), np.uint8))  # 8×8: quadrants of 4×4 texels
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    img = render(r, 0, 0, 40, 40, TextureColours(uv, tex), FLAT, margin=0.0)
    # Texture row 0 is the top of the image; the quad spans 40/√2 pixels, so the
    # quadrants' centres are 7 pixels from the image centre.
    assert tuple(img.rgb[13, 13]) == (255, 0, 0) and tuple(img.rgb[13, 26]) == (0, 255, 0)
    assert tuple(img.rgb[26, 13]) == (0, 0, 255) and tuple(img.rgb[26, 26]) == (255, 255, 0)
    # A scalar through a colour map: exactly the map's colours where lit head-on.
    values = np.array([0.0, 0.0, 1.0, 1.0])
    img = render(r, 0, 0, 40, 40, ScalarColours(values, "heat"), FLAT, margin=0.0)
    s = img.camera.pixel_size
    for row in (10, 20, 27):
        value = ((20 - row - 0.5) * s + 1.0) / 2.0  # interpolated along the quad's height
        expect = colormaps.apply("heat", value).astype(int)
        assert np.abs(img.rgb[row, 20].astype(int) - expect).max() <= 1, row
    lut = colormaps.apply("heat", np.linspace(0, 1, 256))
    col = img.rgb[img.mask[:, 20], 20]
    index = [int(np.abs(lut.astype(int) - c).sum(1).argmin()) for c in col]
    assert index == sorted(index, reverse=True)  # brighter values higher up
    # The mesh's own colours: vertex colours and a constant.
    quad.visual.vertex_colors = np.tile([10, 200, 30, 255], (4, 1)).astype(np.uint8)
    assert isinstance(mesh_colouring(quad), VertexColours)
    img = render(r, 0, 0, 20, 20, mesh_colouring(quad), FLAT)
    assert tuple(img.rgb[10, 10]) == (10, 200, 30)
    img = render(r, 0, 0, 20, 20, ConstantColour((90, 90, 90)), FLAT, background=(0, 0, 0))
    assert tuple(img.rgb[10, 10]) == (90, 90, 90) and tuple(img.rgb[0, 0]) == (0, 0, 0)


def test_lambert_falls_off_with_the_angle_and_specular_adds_a_highlight():
    mesh = sphere(4)
    r = Renderer(mesh)
    plain = render(r, 0, 0, 60, 60, ConstantColour((200, 200, 200)),
                   Shading(ambient=0.0, diffuse=1.0)).rgb[30, :, 0].astype(int)
    shiny = render(r, 0, 0, 60, 60, ConstantColour((200, 200, 200)),
                   Shading(ambient=0.0, diffuse=1.0, specular=0.3)).rgb[30, :, 0].astype(int)
    inside = plain[plain < 255]
    left = inside[: len(inside) // 2]
    assert np.all(np.diff(left) >= 0) and left[-1] - left[0] > 100  # brighter to the centre
    assert shiny[30] > plain[30] and abs(int(shiny[5]) - int(plain[5])) <= 2


def test_picture_is_antialiased_rgba():
    r = Renderer(sphere(3))
    rgba = picture(r, 0, 0, 32, 24, supersample=3)
    assert rgba.shape == (24, 32, 4)
    alpha = rgba[..., 3]
    assert alpha[0, 0] == 0 and alpha[12, 16] == 255
    assert ((alpha > 0) & (alpha < 255)).sum() > 10  # partly covered edge pixels


# ---------------------------------------------------------------- viewpoint sets
def test_attention_views_layout():
    vs = attention_views()
    assert vs.viewpoints.shape == (62, 2) and vs.sets.shape == (18, 4)
    dirs = np.array([view_basis(az, el)[0] for az, el in vs.viewpoints])
    assert len(np.unique(np.round(dirs, 9), axis=0)) == 62  # 62 distinct viewpoints
    assert vs.sets.size - len(np.unique(vs.sets)) == 10  # 10 members repeat a viewpoint
    assert len(np.unique(vs.sets)) == 62  # every viewpoint is in a set
    for s in vs.sets:
        assert len(set(s)) == 4
        az, el = vs.viewpoints[s].T
        if np.all(el == el[0]):  # ring set: camera turned by 90° about the vertical
            np.testing.assert_allclose(np.mod(np.diff(az), 360.0), 90.0)
        else:  # meridian set: a great circle in 90° steps
            d = dirs[s]
            np.testing.assert_allclose(np.abs(d @ d.T), np.eye(4) + np.eye(4, k=2) +
                                       np.eye(4, k=-2), atol=1e-12)
    d0 = dirs[vs.sets[0]]  # the horizon ring: pairwise perpendicular or opposite
    np.testing.assert_allclose(np.abs(d0 @ d0.T), np.eye(4) + np.eye(4, k=2) + np.eye(4, k=-2),
                               atol=1e-12)


def test_sphere_views_are_uniform():
    views = sphere_views(400)
    dirs = np.array([view_basis(az, el)[0] for az, el in views])
    assert abs(dirs.mean(axis=0)).max() < 0.01
    # Equal-area: as many views above elevation 30° as the cap's area says (1/4).
    assert abs((views[:, 1] > 30).mean() - 0.25) < 0.01


# ---------------------------------------------------------------- best viewpoints
def test_best_viewpoint_looks_at_the_salient_bump():
    from workers.saliency import methods

    direction = np.array([0.5, -0.3, -0.8])
    direction /= np.linalg.norm(direction)
    mesh = bumpy_sphere(4, direction=direction)
    method = methods()["lee2005"]
    sal = method.compute(mesh, method.params(), lambda *a: None).values
    r = Renderer(mesh)
    best = best_viewpoint(r, sal)
    pos = view_basis(*best.best)[0]
    assert np.degrees(np.arccos(pos @ direction)) < 25.0
    cosines = np.array([view_basis(az, el)[0] @ direction for az, el in best.viewpoints])
    opposite = best.scores[int(np.argmin(cosines))]
    assert best.scores.max() > 1.5 * opposite
    # The best of the 18 sets contains a view close to the bump.
    sets = best_view_set(r, sal)
    d = np.array([view_basis(az, el)[0] for az, el in sets.best_viewpoints])
    assert (d @ direction).max() > np.cos(np.radians(50))


def test_depth_test_counts_vertices_of_subpixel_faces():
    mesh = sphere(5)  # 20K faces: far more than the pixels of a 24×24 render
    r = Renderer(mesh)
    hits = r.cast(r.camera(0, 0, 24, 24))
    by_faces = r.visible_vertices(hits, depth_test=False)
    both = r.visible_vertices(hits)
    front = mesh.vertices[:, 2] > 0.3  # facing the camera (not grazing)
    assert by_faces.sum() < 0.5 * front.sum()  # pixel centres miss most faces
    assert both[front].mean() > 0.97  # the depth test finds the visible hemisphere
    assert both[mesh.vertices[:, 2] < -0.1].sum() == 0  # and never the far side


def test_depth_test_on_a_vertex_subset_sees_the_same_vertices():
    """``tested`` ids: the pass visits only them, and marks them as the full test does."""
    mesh = sphere(4)
    r = Renderer(mesh)
    hits = r.cast(r.camera(30, 10, 32, 32))
    ids = np.flatnonzero(np.random.default_rng(0).random(len(mesh.vertices)) < 0.3)
    full, part = r.visible_vertices(hits), r.visible_vertices(hits, tested=ids)
    assert np.array_equal(part[ids], full[ids])
    by_faces = r.visible_vertices(hits, depth_test=False)
    others = np.setdiff1d(np.arange(len(mesh.vertices)), ids)
    assert np.array_equal(part[others], by_faces[others])  # the rest: by their faces only


def test_frame_and_culling_bounds_are_those_of_the_used_vertices_bit_for_bit():
    """The one-pass bounds give the array expressions' values exactly, with unused
    vertices (far away) left out."""
    from workers.render.views import Frame

    mesh = bumpy_sphere(3)
    rng = np.random.default_rng(5)
    v = np.vstack([np.asarray(mesh.vertices) * rng.uniform(0.5, 2.0, 3) + rng.normal(size=3),
                   [[50.0, 50.0, 50.0]]])  # an unused vertex far out
    f = np.asarray(mesh.faces)
    frame = Frame.of(v, f)
    used = v[:-1]
    c = 0.5 * (used.min(axis=0) + used.max(axis=0))
    assert frame.centre == tuple(float(x) for x in c)
    assert frame.radius == float(np.sqrt(((used - c) ** 2).sum(axis=1).max()))
    whole = Frame.of(v)  # without faces every vertex counts
    assert whole.radius > 40
    r = Renderer(trimesh.Trimesh(v, f, process=False))
    normalised = ((v - np.asarray(frame.centre)) / frame.radius).astype(np.float32)
    u = normalised[:-1].astype(np.float64)
    assert r._reach == float(np.sqrt((u**2).sum(axis=1).max()))
    assert np.array_equal(r._corners.min(axis=0), u.min(axis=0))
    assert np.array_equal(r._corners.max(axis=0), u.max(axis=0))
    assert np.array_equal(r._used_normalised, normalised[:-1])


def test_visible_sum_is_the_map_summed_over_the_visible_vertices():
    """The score's sum comes from the depth test's own pass: it equals the map summed
    over :meth:`visible_vertices`' vertices (of ``tested`` only, when given)."""
    mesh = sphere(4)
    r = Renderer(mesh)
    hits = r.cast(r.camera(30, 10, 32, 32))
    values = np.random.default_rng(1).random(len(mesh.vertices))
    seen, total = r.visible_sum(hits, values)
    assert np.array_equal(seen, r.visible_vertices(hits))
    assert 0 < seen.sum() < len(seen)
    assert total == pytest.approx(values[seen].sum(), rel=1e-12)
    ids = np.flatnonzero(np.random.default_rng(0).random(len(mesh.vertices)) < 0.3)
    seen, total = r.visible_sum(hits, values, tested=ids)
    assert total == pytest.approx(values[ids][seen[ids]].sum(), rel=1e-12)
    assert total < values[r.visible_vertices(hits)].sum()


def test_smooth_normals_area_weighted_and_shared_across_seams():
    from workers.geometry import vertex_normals
    from workers.mesh.repair import prepare_surface

    mesh = bumpy_sphere(3)
    welded = prepare_surface(mesh).mesh
    reference = vertex_normals(welded.vertices, welded.faces)
    got = Renderer(welded).vertex_normals
    np.testing.assert_allclose(got, reference, atol=1e-6)
    assert np.array_equal(Renderer(welded, welded=True).vertex_normals, got)
    # Split every face's corners apart (as an STL is): copies at one position share it.
    split = trimesh.Trimesh(welded.vertices[welded.faces].reshape(-1, 3),
                            np.arange(3 * len(welded.faces)).reshape(-1, 3), process=False)
    np.testing.assert_allclose(Renderer(split).vertex_normals,
                               reference[welded.faces.ravel()], atol=1e-6)


# ---------------------------------------------------------------- image error
def test_ssim_error_is_zero_for_identical_meshes_and_grows_with_simplification():
    mesh = sphere(4)
    err = ImageError(mesh, size=(160, 120))
    assert err(mesh)["mean"] == 0.0
    values = []
    for reduction in (0.5, 0.8, 0.95, 0.99):
        v, f = fast_simplification.simplify(mesh.vertices, mesh.faces, reduction)
        values.append(err(trimesh.Trimesh(v, f, process=False))["mean"])
    assert values[0] > 0 and values == sorted(values), values
    assert len(err(mesh)["per_view"]) == 6


def test_comparison_views_are_the_best_set_plus_top_and_bottom():
    mesh = bumpy_sphere(3, direction=(0, 1, 0.2))
    views = comparison_views(Renderer(mesh), mesh.vertices[:, 1] - mesh.vertices[:, 1].min())
    assert views.shape == (6, 2)
    np.testing.assert_array_equal(views[4:], [[0, 90], [0, -90]])
    assert views[0, 1] > 0  # a set that looks from above, at the salient top


# ---------------------------------------------------------------- pipeline
@pytest.fixture(scope="module")
def thumb_run(tmp_path_factory):
    from workers.pipeline import run_pipeline
    from workers.spec import resolve_spec

    tmp = tmp_path_factory.mktemp("thumbs")
    path = tmp / "bump.ply"
    path.write_bytes(encode(bumpy_sphere(3), "ply"))
    spec = resolve_spec({"methods": ["lee2005"], "lods": [0.3],
                         "thumbnail": {"width": 96, "height": 64}})
    return tmp / "out", run_pipeline(path, "ply", spec, tmp / "out")


def test_thumbnails_are_job_artifacts(thumb_run):
    out, result = thumb_run
    for name in ("thumbnail.png", "thumbnail_saliency.png"):
        assert name in result.artifacts
        img = PILImage.open(io.BytesIO((out / name).read_bytes()))
        assert img.format == "PNG" and img.size == (96, 64) and img.mode == "RGBA"
        alpha = np.asarray(img)[..., 3]
        assert 0.1 < (alpha > 0).mean() < 0.9  # the mesh, on a transparent background
    report = json.loads((out / "report.json").read_text())
    assert report["thumbnail"]["view"] and len(report["thumbnail"]["view"]) == 2
    lod = report["lods"][0]["render_ssim"]
    assert 0 < lod["mean"] < 1 and len(lod["per_view"]) == 6


def test_thumbnail_null_skips_and_defaults_are_on(tmp_path):
    from workers.pipeline import run_pipeline
    from workers.spec import SpecError, resolve_spec

    default = resolve_spec({}).thumbnail
    assert (default.width, default.height) == (256, 192)
    assert resolve_spec({"thumbnail": None}).thumbnail is None
    with pytest.raises(SpecError) as exc:
        resolve_spec({"thumbnail": {"width": 0, "height": 10}})
    assert exc.value.field == "thumbnail.width"
    path = tmp_path / "s.ply"
    path.write_bytes(encode(sphere(2), "ply"))
    result = run_pipeline(path, "ply", resolve_spec({"thumbnail": None}), tmp_path / "out")
    assert not any(a.startswith("thumbnail") for a in result.artifacts)
    assert not list((tmp_path / "out").glob("*.png"))


def test_png_is_served_as_image_png():
    from workers.store.blobs import ARTIFACT_MEDIA_TYPES

    assert ARTIFACT_MEDIA_TYPES[".png"] == "image/png"


def test_pruned_view_choice_is_the_full_rules(monkeypatch):
    from tests.meshes import bumpy_sphere
    from workers.render import Renderer, attention_views, best_view_set, best_viewpoint, select
    from workers.render.views import sphere_views

    mesh = bumpy_sphere(5, direction=(1.0, 0.5, 0.2))
    unit = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    sal = np.clip(unit @ (np.array([1.0, 0.5, 0.2]) / np.linalg.norm([1.0, 0.5, 0.2])), 0, 1)
    r = Renderer(mesh)
    views = sphere_views(128)
    full = best_viewpoint(r, sal, views)
    full_set = best_view_set(r, sal)
    # The single view prunes at every size; a 10K-vertex mesh is below the sets' size.
    default = best_viewpoint(r, sal, views, prune=True)
    assert default.best == full.best and not np.isfinite(default.scores).all()
    assert np.isfinite(best_view_set(r, sal, prune=True).view_scores).all()
    # the sets' estimate on a "large" mesh, the estimate counting a fifth of its vertices
    monkeypatch.setattr(select, "PRUNE_VERTICES", 1000)
    monkeypatch.setattr(select, "PRUNE_SAMPLE", 2000)
    pruned = best_viewpoint(r, sal, views, prune=True)
    assert pruned.best == full.best
    scored = np.isfinite(pruned.scores)
    assert 0 < scored.sum() < len(views)  # some views were left out
    assert np.array_equal(pruned.scores[scored], full.scores[scored])
    pruned_set = best_view_set(r, sal, prune=True)
    assert pruned_set.best_set == full_set.best_set
    assert np.isfinite(pruned_set.view_scores).sum() < len(attention_views().viewpoints)
