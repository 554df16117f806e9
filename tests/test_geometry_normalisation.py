"""Itti non-linear normalisation and min–max normalisation on a mesh."""

import numpy as np
import pytest
import trimesh

from workers.geometry import itti_normalise, local_maxima, minmax_normalise, vertex_adjacency


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=4)
    return m, vertex_adjacency(m.faces, len(m.vertices))


def peaks_map(vertices, centres, heights, width=0.15):
    out = np.zeros(len(vertices))
    for c, h in zip(centres, heights, strict=True):
        d = np.linalg.norm(vertices - c, axis=1)
        out = np.maximum(out, h * np.exp(-(d**2) / (2 * width**2)))
    return out


def test_minmax():
    np.testing.assert_allclose(minmax_normalise([2.0, 4.0, 3.0]), [0, 1, 0.5])
    np.testing.assert_allclose(minmax_normalise([2.0, 4.0, 3.0], upper=10), [0, 10, 5])
    for constant in ([5.0] * 4, [0.0] * 3, [1e300] * 2):
        out = minmax_normalise(constant)
        assert np.all(out == 0) and np.all(np.isfinite(out))
    assert minmax_normalise([]).size == 0
    with pytest.raises(ValueError):
        minmax_normalise([1.0, np.nan])


def test_local_maxima_on_a_path():
    # Path graph 0-1-2-3-4-5.
    f = np.array([[0, 1, 1], [1, 2, 2], [2, 3, 3], [3, 4, 4], [4, 5, 5]])
    a = vertex_adjacency(f, 7)  # vertex 6 is isolated
    x = np.array([1.0, 3.0, 2.0, 2.0, 5.0, 0.0, 9.0])
    assert np.flatnonzero(local_maxima(x, a)).tolist() == [1, 4]
    # A two-vertex plateau is a peak; the map minimum never is.
    assert np.flatnonzero(local_maxima(np.array([0, 1, 1, 0, 0, 0, 0.0]), a)).tolist() == [1, 2]
    assert not local_maxima(np.zeros(7), a).any()


def test_itti_promotes_one_strong_peak_over_many_equal_peaks(sphere):
    m, a = sphere
    rng = np.random.default_rng(3)
    centres = rng.normal(size=(12, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    one = peaks_map(m.vertices, centres, [1.0] + [0.1] * 11)
    many = peaks_map(m.vertices, centres, [1.0] * 12)
    n_one, n_many = itti_normalise(one, a), itti_normalise(many, a)
    # Same peak height (1 after mapping to [0, 1]); the factor (M − m̄)² decides.
    assert n_one.max() > 0.7
    assert n_many.max() < 0.01
    assert n_one.max() > 50 * n_many.max()
    # Within one map the operator is monotone: it only rescales.
    np.testing.assert_allclose(n_one / n_one.max(), minmax_normalise(one))


def test_itti_single_peak_keeps_full_weight_and_constant_gives_zeros(sphere):
    m, a = sphere
    single = peaks_map(m.vertices, [[0, 0, 1.0]], [2.0])
    np.testing.assert_allclose(itti_normalise(single, a), minmax_normalise(single))
    np.testing.assert_allclose(itti_normalise(single, a, upper=4.0), 64 * minmax_normalise(single))
    const = itti_normalise(np.full(len(m.vertices), 0.3), a)
    assert np.all(const == 0)
    noisy = itti_normalise(np.random.default_rng(0).random(len(m.vertices)), a)
    assert np.all(np.isfinite(noisy)) and noisy.max() < 0.5
