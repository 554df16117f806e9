"""Cotangent Laplacian, mixed areas, mean curvature and normals (Meyer et al. 2002)."""

import numpy as np
import pytest
import trimesh

from workers.geometry import (
    boundary_vertices,
    cotangent_laplacian,
    cotangent_weights,
    mean_curvature,
    mean_curvature_normal,
    mixed_voronoi_areas,
    vertex_normals,
)


def open_cylinder(r=1.0, nt=64, nz=30, height=3.0):
    t = np.arange(nt) * 2 * np.pi / nt
    z = np.linspace(0.0, height, nz)
    tt, zz = np.meshgrid(t, z, indexing="ij")
    v = np.stack([r * np.cos(tt).ravel(), r * np.sin(tt).ravel(), zz.ravel()], axis=1)
    idx = np.arange(nt * nz).reshape(nt, nz)
    nxt = np.roll(idx, -1, axis=0)
    a, b, c, d = idx[:, :-1], nxt[:, :-1], idx[:, 1:], nxt[:, 1:]
    f = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return v, f


def wavy_grid(n=25, amplitude=0.0, seed=0):
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    x = x + rng.uniform(-0.01, 0.01, x.shape)
    y = y + rng.uniform(-0.01, 0.01, y.shape)
    z = amplitude * np.sin(3 * x) * np.cos(2 * y)
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    f = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return v, f


@pytest.mark.parametrize("radius", [0.5, 2.5])
def test_sphere_mean_curvature_is_inverse_radius(radius):
    m = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    h = mean_curvature(m.vertices, m.faces)
    np.testing.assert_allclose(h, 1.0 / radius, rtol=0.02)
    np.testing.assert_allclose(
        mean_curvature(m.vertices, m.faces, signed=False), 1 / radius, rtol=0.02
    )


def test_uv_sphere_mean_curvature_away_from_poles():
    # A UV sphere's polar fans are thin triangles; the claim is for well-shaped ones.
    m = trimesh.creation.uv_sphere(radius=1.5, count=[64, 64])
    h = mean_curvature(m.vertices, m.faces)
    lat = np.arcsin(np.clip(m.vertices[:, 2] / 1.5, -1, 1))
    ok = np.abs(lat) < np.radians(70)
    np.testing.assert_allclose(h[ok], 1 / 1.5, rtol=0.02)


def test_flipped_winding_flips_sign():
    m = trimesh.creation.icosphere(subdivisions=3)
    h = mean_curvature(m.vertices, m.faces[:, ::-1])
    np.testing.assert_allclose(h, -1.0, rtol=0.02)


def test_cylinder_mean_curvature_including_signed_boundary():
    v, f = open_cylinder(r=2.0)
    h = mean_curvature(v, f)
    bd = boundary_vertices(f, len(v))
    np.testing.assert_allclose(h[~bd], 0.25, rtol=0.02)
    # Signed form projects out the open 1-ring's tangential term (documented Notes)...
    np.testing.assert_allclose(h[bd], 0.25, rtol=0.02)
    # ...which the unsigned Meyer form keeps.
    assert np.all(mean_curvature(v, f, signed=False)[bd] > 1.0)


def test_plane_has_zero_curvature_and_laplacian_has_linear_precision():
    v, f = wavy_grid(amplitude=0.0)
    np.testing.assert_allclose(mean_curvature(v, f), 0.0, atol=1e-9)
    lap = cotangent_laplacian(v, f)
    bd = boundary_vertices(f, len(v))
    lin = 2.0 * v[:, 0] - 3.0 * v[:, 1] + 1.0
    np.testing.assert_allclose((lap @ lin)[~bd], 0.0, atol=1e-9)


def test_laplacian_structure():
    v, f = wavy_grid(amplitude=0.2)
    lap = cotangent_laplacian(v, f)
    assert abs(lap - lap.T).max() < 1e-12
    np.testing.assert_allclose(lap @ np.ones(len(v)), 0.0, atol=1e-9)
    w = cotangent_weights(v, f)
    assert w.diagonal().sum() == 0
    # Positive semi-definite on a random vector.
    x = np.random.default_rng(1).normal(size=len(v))
    assert x @ (lap @ x) >= 0
    k = mean_curvature_normal(v, f)
    areas = mixed_voronoi_areas(v, f)
    np.testing.assert_allclose(k * areas[:, None], lap @ v, atol=1e-10)


@pytest.mark.parametrize(
    "mesh",
    [
        trimesh.creation.icosphere(subdivisions=2),
        trimesh.creation.box(),
        trimesh.creation.cone(radius=1.0, height=3.0, sections=7),
    ],
    ids=["icosphere", "box-right-angles", "cone-obtuse"],
)
def test_mixed_areas_sum_to_surface_area(mesh):
    areas = mixed_voronoi_areas(mesh.vertices, mesh.faces)
    assert np.all(areas > 0)
    assert areas.sum() == pytest.approx(mesh.area, rel=1e-12)


def test_vertex_normals_are_radial_on_sphere_and_area_weighted():
    m = trimesh.creation.icosphere(subdivisions=3)
    n = vertex_normals(m.vertices, m.faces)
    radial = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    assert np.min((n * radial).sum(1)) > 0.999
    # Area weighting: a face of area 50 with normal +z and one of area 0.5 with +x.
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, -1, 0], [0, 0, 1.0]])
    f = np.array([[0, 1, 2], [0, 4, 3]])
    expected = np.array([0.5, 0.0, 50.0])
    np.testing.assert_allclose(vertex_normals(v, f)[0], expected / np.linalg.norm(expected))


def test_unreferenced_vertex_gets_zero_everything():
    m = trimesh.creation.icosphere(subdivisions=1)
    v = np.vstack([m.vertices, [[5.0, 5, 5]]])
    assert mean_curvature(v, m.faces)[-1] == 0.0
    assert mixed_voronoi_areas(v, m.faces)[-1] == 0.0
    assert np.all(vertex_normals(v, m.faces)[-1] == 0.0)
