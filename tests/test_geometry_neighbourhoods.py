"""Radius neighbourhoods and Gaussian-weighted averages G(f, σ) (Lee et al. 2005, Sec. 3)."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.distance import cdist

from workers.geometry import (
    bounding_box,
    bounding_box_diagonal,
    face_areas,
    gaussian_weighted_averages,
    gaussian_weighted_averages_grid,
    grid_nodes,
    mean_edge_length,
    radius_pairs,
)


def brute_force(points, field, sigma, rho=2.0, centres=None):
    centres = points if centres is None else centres
    d = cdist(centres, points)
    w = np.exp(-(d**2) / (2 * sigma**2)) * (d < rho * sigma)
    return (w @ field) / w.sum(axis=1)


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1, 1, size=(600, 3))
    return pts, np.sin(3 * pts[:, 0]) + rng.normal(scale=0.3, size=len(pts))


def test_radius_pairs_are_exactly_the_open_ball(cloud):
    pts, _ = cloud
    d = cdist(pts, pts)
    expected = set(zip(*np.nonzero(d < 0.4), strict=True))
    got = set()
    for i, j, dist in radius_pairs(pts, 0.4, max_pairs=500):  # many small chunks
        np.testing.assert_allclose(dist, d[i, j])
        got |= set(zip(i.tolist(), j.tolist(), strict=True))
    assert got == expected


def test_exact_average_matches_brute_force_at_every_scale(cloud):
    pts, f = cloud
    sigmas = [0.1, 0.2, 0.35]
    g = gaussian_weighted_averages(pts, f, sigmas, max_pairs=2000)
    for k, s in enumerate(sigmas):
        np.testing.assert_allclose(g[k], brute_force(pts, f, s), rtol=1e-12, atol=1e-12)
    # Separate centres and several channels share one search.
    centres = pts[:50] + 0.01
    g2 = gaussian_weighted_averages(pts, np.stack([f, 2 * f], 1), sigmas, centres=centres)
    assert g2.shape == (3, 50, 2)
    np.testing.assert_allclose(g2[1, :, 1], 2 * brute_force(pts, f, 0.2, centres=centres))


def test_radius_factor_is_the_truncation(cloud):
    pts, f = cloud
    g = gaussian_weighted_averages(pts, f, [0.2], radius_factor=3.0)[0]
    np.testing.assert_allclose(g, brute_force(pts, f, 0.2, rho=3.0), rtol=1e-12)


def test_constant_field_stays_constant_and_smoothing_reduces_variance():
    m = trimesh.creation.icosphere(subdivisions=4)
    rng = np.random.default_rng(0)
    f = rng.normal(size=len(m.vertices))
    sig = np.array([0.05, 0.1, 0.2])
    for fn in (gaussian_weighted_averages, gaussian_weighted_averages_grid):
        np.testing.assert_allclose(fn(m.vertices, np.full(len(f), 3.5), sig), 3.5, rtol=1e-9)
        g = fn(m.vertices, f, sig)
        variances = [f.var(), *g.var(axis=1)]
        assert all(a > b for a, b in zip(variances[:-1], variances[1:], strict=True))
        # Averages lie within the field's range.
        assert g.min() >= f.min() and g.max() <= f.max()


def test_grid_approximation_tracks_exact_on_a_surface():
    m = trimesh.creation.icosphere(subdivisions=5)
    v = m.vertices
    f = np.sin(5 * v[:, 0]) * np.cos(4 * v[:, 1]) + 0.3 * np.random.default_rng(2).normal(
        size=len(v)
    )
    eps = 0.003 * bounding_box_diagonal(v)
    sig = np.array([2, 4, 6, 12]) * eps
    exact = gaussian_weighted_averages(v, f, sig)
    fast = gaussian_weighted_averages_grid(v, f, sig)
    for k in range(len(sig)):
        assert np.corrcoef(exact[k], fast[k])[0, 1] > 0.99
    # The centre-surround difference (Lee Sec. 3) survives the approximation too.
    assert np.corrcoef(exact[0] - exact[1], fast[0] - fast[1])[0, 1] > 0.97
    # A finer grid is closer to exact.
    finer = gaussian_weighted_averages_grid(v, f, sig[1:2], cell=0.25)
    assert np.abs(finer[0] - exact[1]).mean() < np.abs(fast[1] - exact[1]).mean()


def test_grid_is_mirror_symmetric():
    m = trimesh.creation.icosphere(subdivisions=3)
    v = m.vertices + np.array([3.0, 0.0, 0.0])
    mirror = v * np.array([-1, 1, 1]) + np.array([6.0, 0, 0])
    perm = np.argmin(cdist(mirror, v), axis=1)
    f = v[:, 0] ** 3 + np.cos(9 * v[:, 2])
    f_sym = f + f[perm]
    g = gaussian_weighted_averages_grid(v, f_sym, [0.15, 0.3])
    np.testing.assert_allclose(g, g[:, perm], rtol=1e-9, atol=1e-12)


def test_bad_inputs():
    box = trimesh.creation.box().vertices
    assert grid_nodes(box, 0.1) == 23**3
    with pytest.raises(ValueError, match="max_nodes"):
        gaussian_weighted_averages_grid(box, np.ones(8), [0.1], max_nodes=1000)
    pts = np.zeros((4, 3))
    with pytest.raises(ValueError, match="sigmas"):
        gaussian_weighted_averages(pts, np.ones(4), [0.0])
    with pytest.raises(ValueError, match="field"):
        gaussian_weighted_averages(pts, np.ones(5), [1.0])
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        gaussian_weighted_averages_grid(np.zeros((4, 2)), np.ones(4), [1.0])


def test_measures():
    box = trimesh.creation.box(extents=[1.0, 2.0, 2.0])
    assert bounding_box_diagonal(box.vertices) == pytest.approx(3.0)
    # Unit right triangle: edges 1, 1, √2, each counted once even if shared.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    assert mean_edge_length(v, [[0, 1, 2]]) == pytest.approx((2 + np.sqrt(2)) / 3)
    assert mean_edge_length(v, [[0, 1, 2], [1, 3, 2]]) == pytest.approx((4 + np.sqrt(2)) / 5)
    assert bounding_box_diagonal(np.zeros((0, 3))) == 0.0
    # The one-pass extent is numpy's max − min, bit for bit (any order, one row, -0.0).
    rng = np.random.default_rng(3)
    for pts in (rng.normal(0, 5, (1001, 3)), rng.normal(0, 5, (1, 3)),
                np.array([[0.0, -0.0, 1.0], [-0.0, 0.0, -1.0]])):
        assert bounding_box_diagonal(pts) == float(
            np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
        lo, hi = bounding_box(pts)
        assert np.array_equal(lo, pts.min(axis=0)) and np.array_equal(hi, pts.max(axis=0))
    with pytest.raises(ValueError):
        bounding_box(np.zeros((0, 3)))
    # Face areas: the unit right triangle, a 3-4-5 triangle off the axes, trimesh's.
    tilted = np.array([[1, 1, 1], [1, 4, 1], [1, 1, 5]], float)
    np.testing.assert_allclose(face_areas(v, [[0, 1, 2], [1, 3, 2]]), [0.5, 0.5])
    np.testing.assert_allclose(face_areas(tilted, [[0, 1, 2]]), [6.0])
    sphere = trimesh.creation.icosphere(subdivisions=3)
    np.testing.assert_allclose(face_areas(sphere.vertices, sphere.faces), sphere.area_faces,
                               rtol=1e-12)  # fmt: skip
    assert face_areas(v, np.zeros((0, 3), int)).shape == (0,)
