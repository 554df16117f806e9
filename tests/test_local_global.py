"""Local-to-global mesh saliency (Song et al.): the paper's behaviour on built meshes.

The local stage of the paper uses the graph Laplacian only, so it sees geometry through
the triangulation: test meshes must have connectivity that follows their shape, as
scanned and remeshed meshes do. They are built here by marching cubes of an implicit
bumpy sphere (edges of roughly even 3D length), not by displacing an icosphere
(whose connectivity would ignore the bumps).
"""

import numpy as np
import pydantic
import pytest
import scipy.sparse as sp
import trimesh
from scipy.spatial.transform import Rotation
from skimage.measure import marching_cubes

from workers.geometry.connectivity import vertex_adjacency
from workers.geometry.graph import (
    ball,
    ball_sizes,
    coarsen_graph,
    coarsen_graphs,
    graph_laplacian,
    ring_max,
)
from workers.geometry.proxy import build_clustered_proxy
from workers.mesh.errors import MeshError
from workers.metrics.saliency_agreement import (
    normalise_map,
    pooled_saliency_error,
    saliency_error,
    similarity,
)
from workers.saliency import methods
from workers.saliency.local_global import (
    Params,
    compute,
    compute_details,
    global_distinctness,
    graph_details,
    local_saliency,
    scale_radii,
)

# Eight identical bumps and one more on the edge-midpoint directions of a cube (an orbit
# of the marching-cubes grid's symmetry group, so the bumps are triangulated alike).
_E = np.array(
    [
        [0, 1, 1], [0, 1, -1], [0, -1, 1], [0, -1, -1],
        [1, 0, 1], [-1, 0, 1], [1, 0, -1], [-1, 0, -1],
        [1, 1, 0],
    ],
    dtype=float,
) / np.sqrt(2.0)  # fmt: skip
_BASE = (0.3, 0.2)  # (height, width) of the repeated bumps


def implicit_bumpy_sphere(bumps, res=40):
    """Marching-cubes mesh of r = 1 + Σ h·exp(−d²/2w²) over directions (centre, h, w)."""
    g = np.linspace(-1.6, 1.6, res)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1)
    r = np.linalg.norm(x, axis=-1) + 1e-12
    u = x / r[..., None]
    radius = np.ones_like(r)
    for centre, height, width in bumps:
        c = np.asarray(centre, float) / np.linalg.norm(centre)
        d = np.linalg.norm(u - c, axis=-1)
        radius += height * np.exp(-(d**2) / (2 * width**2))
    v, f, _, _ = marching_cubes(r - radius, 0.0, spacing=(g[1] - g[0],) * 3)
    m = trimesh.Trimesh(v + g[0], f, process=False)
    m.merge_vertices()
    return trimesh.Trimesh(m.vertices, m.faces, process=False)


def near(mesh, direction, angle):
    u = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    return u @ d > np.cos(angle)


def literal_algorithm1(adjacency, max_iter=20, density=0.1):
    """Algorithm 1 exactly as printed, on whole sparse matrices (float64)."""
    a = sp.csr_matrix(adjacency, dtype=np.float64)
    m = a.shape[0]
    l_hat = abs(graph_laplacian(a)).tocsr()

    def rows(x):
        return (sp.diags(1.0 / np.asarray(x.sum(axis=1)).ravel()) @ x).tocsr()

    f = rows(l_hat)
    diffs, nnz = [], [np.diff(f.indptr)]
    for h in range(2, max_iter + 1):
        g = f
        for _ in range(h - 1):
            g = g @ l_hat
        g = g.tocsr()
        g.data = np.arctan(h**1.5 * g.data)
        diffs.append(np.asarray(abs(g - f).sum(axis=1)).ravel())
        f = rows(g)
        nnz.append(np.diff(f.indptr))
        if f.nnz / m > density * m:
            break
    total = np.sum(diffs, axis=0)
    total = (total - total.min()) / (total.max() - total.min())
    return np.pi / 2 - np.arctan(total), np.array(diffs), h, nnz


@pytest.fixture(scope="module")
def small():
    return implicit_bumpy_sphere([((0, 0, 1), 0.4, 0.25), ((1, 0, 0), 0.3, 0.2)], res=24)


@pytest.fixture(scope="module")
def bumpy():
    """Fig. 3's bumpy sphere: six bumps of one shape on a sphere."""
    dirs = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    mesh = implicit_bumpy_sphere([(d, 0.35, 0.25) for d in dirs], res=36)
    return mesh, dirs


def test_registered_with_paper_defaults():
    assert "local_global" in methods()
    p = Params()
    assert (p.density, p.scale_exponent, p.n_features) == (0.1, 1.5, 100)
    assert (p.average_pool_fraction, p.global_maxima_fraction) == (0.1, 0.5)
    assert (p.c, p.alpha) == (0.01, 0.005)
    with pytest.raises(pydantic.ValidationError):
        Params(unknown=1)


def test_algorithm1_matches_the_literal_matrices(small):
    adjacency = vertex_adjacency(small.faces, len(small.vertices))
    saliency, diffs, H, nnz = literal_algorithm1(adjacency)
    local = local_saliency(adjacency)
    assert local.H == H
    np.testing.assert_allclose(local.difference_maps, diffs, rtol=1e-9)
    np.testing.assert_allclose(local.saliency, saliency, rtol=1e-9, atol=1e-12)
    # The neighbourhood at scale h = the non-zeros of the rows of F⁽ʰ⁾ = balls of R_h.
    assert local.mean_sizes == pytest.approx([float(np.mean(x)) for x in nnz])
    for h in (2, H):
        np.testing.assert_array_equal(ball_sizes(adjacency, local.radii[h - 1]), nnz[h - 1])


def test_termination_and_neighbourhoods_grow_with_h(small):
    adjacency = vertex_adjacency(small.faces, len(small.vertices))
    m = adjacency.shape[0]
    local = local_saliency(adjacency)
    # Sec. 2: stop at the first scale whose mean neighbourhood exceeds 10% of m.
    assert local.mean_sizes[-1] > 0.1 * m >= local.mean_sizes[-2]
    assert np.all(np.diff(local.mean_sizes) > 0) and np.all(np.diff(local.radii) > 0)
    assert local.radii == scale_radii(local.H)[: local.H] == [1, 2, 4, 7, 11, 16][: local.H]
    # A looser density stops later, MaxIter caps the loop.
    assert local_saliency(adjacency, Params(density=0.3)).H > local.H
    capped = local_saliency(adjacency, Params(max_iter=3))
    assert capped.H == 3 and capped.difference_maps.shape == (2, m)
    # Feature neighbourhood = the median scale (H = 7 → 4th scale, as for Fig. 1's girl).
    assert local.feature_scale == (1 + local.H) // 2


def test_bumps_are_salient(bumpy):
    mesh, dirs = bumpy
    d = compute_details(mesh.vertices, mesh.faces)
    on_bump = np.any([near(mesh, c, 0.25) for c in dirs], axis=0)
    off_bump = ~np.any([near(mesh, c, 0.7) for c in dirs], axis=0)
    local, final = d.local.saliency, d.combined
    assert local[on_bump].mean() > local[off_bump].mean() + 0.05
    assert final[on_bump].mean() > final[off_bump].mean() + 0.05
    # Every bump holds a locally salient vertex and a feature point (Sec. 3 pooling).
    for c in dirs:
        region = np.flatnonzero(near(mesh, c, 0.4))
        assert np.isin(d.locally_salient, region).any()
        assert np.isin(d.feature_points, region).any()
    s = compute(mesh, Params()).values
    assert s.min() == 0.0 and s.max() == 1.0


def test_every_stage_does_what_the_paper_says(bumpy):
    mesh, _ = bumpy
    p = Params()
    d = compute_details(mesh.vertices, mesh.faces, p)
    adjacency = vertex_adjacency(mesh.faces, len(mesh.vertices))
    I = d.local.saliency
    assert np.pi / 4 - 1e-12 <= I.min() < I.max() <= np.pi / 2 + 1e-12  # arccot of [0, 1]
    # Max-pooling: locally salient = maxima of their feature neighbourhoods.
    pooled = ring_max(I, adjacency, d.local.feature_radius)
    np.testing.assert_array_equal(d.locally_salient, np.flatnonzero(I >= pooled))
    k = d.feature_points[0]
    assert I[ball(adjacency, k, d.local.feature_radius)].max() == pooled[k]
    # Layer 3 holds the top half by local saliency; n_f feature points drawn from it.
    top = np.argsort(-I, kind="stable")[: int(np.ceil(0.5 * len(I)))]
    assert np.isin(top, d.layer3).all()
    assert np.isin(d.feature_points, d.layer3).all()
    assert 90 <= len(d.feature_points) <= p.n_features
    # Global distinctness has zero mean over the feature points, and S = I + αS.
    assert abs(d.distinctness.mean()) < 1e-12 and np.ptp(d.distinctness) > 0
    np.testing.assert_allclose(d.combined, I + p.alpha * d.global_saliency)
    assert np.abs(d.global_saliency).max() > 0
    np.testing.assert_array_equal(
        compute_details(mesh.vertices, mesh.faces, Params(alpha=0.0)).combined, I
    )


def test_global_distinctness_prefers_the_unique_descriptor():
    rng = np.random.default_rng(1)
    background = rng.normal(0.0, 0.02, (60, 4)) + 0.5
    repeated = np.tile([0.9, 0.2, 0.3, 0.4], (8, 1)) + rng.normal(0, 0.01, (8, 4))
    unique = np.array([[0.1, 0.9, 0.2, 0.8]])
    s = global_distinctness(np.vstack([background, repeated, unique]))
    assert abs(s.mean()) < 1e-12
    assert s[-1] > s[60:68].max() > s[:60].max()
    assert np.all(global_distinctness(np.ones((5, 3))) == 0)


def _bump_ratios(mesh, seeds=(0, 1, 2)):
    """Mean S/I over each of the nine bump regions, averaged over k-means seeds."""
    regions = [near(mesh, c, 0.3) for c in _E]
    out = []
    for seed in seeds:
        d = compute_details(mesh.vertices, mesh.faces, Params(seed=seed))
        ratio = d.combined / d.local.saliency
        out.append([ratio[r].mean() for r in regions])
    return np.mean(out, axis=0)


def test_global_adjustment_raises_the_unique_bump():
    """Sec. 4: of nine locally salient bumps, the one unlike the others gains the most.

    The nine regions are compared by S/I (the global term relative to local saliency);
    a control mesh whose ninth bump is like the others shows the gain is not due to
    where the ninth bump sits.
    """
    unique = implicit_bumpy_sphere([(c, *_BASE) for c in _E[:8]] + [(_E[8], 0.6, 0.25)])
    control = implicit_bumpy_sphere([(c, *_BASE) for c in _E])
    r = _bump_ratios(unique)
    rc = _bump_ratios(control)
    assert r[8] > r[:8].max()
    assert r[8] - r[:8].mean() > 2 * abs(rc[8] - rc[:8].mean())


def test_invariant_to_rigid_motion_and_scale(small):
    base = compute(small, Params()).values

    def run(vertices, params=None):
        mesh = trimesh.Trimesh(vertices, small.faces, process=False)
        return compute(mesh, params or Params()).values

    # A power-of-two scale changes no rounding: the result is identical.
    np.testing.assert_array_equal(run(small.vertices * 8.0), base)
    # Other motions change rounding, and marching-cubes vertices have exact distance
    # ties that k-means can break either way; the maps stay the same to within that.
    rot = Rotation.from_euler("xyz", [0.4, -1.1, 2.0]).as_matrix()
    for v in (small.vertices * 7.3, small.vertices * 0.01, small.vertices @ rot.T + [3, -2, 5]):
        s = run(v)
        assert np.corrcoef(s, base)[0, 1] > 0.9999
        assert np.abs(s - base).max() < 0.05
    # In model units (the literal formula) the global term depends on the size.
    lit = run(small.vertices, Params(reference_diagonal=None))
    lit_scaled = run(small.vertices * 8.0, Params(reference_diagonal=None))
    assert np.abs(lit - lit_scaled).max() > 1e-3


def test_clustered_proxy(small):
    v, f = np.asarray(small.vertices), np.asarray(small.faces)
    proxy = build_clustered_proxy(v, f, 300)
    assert 250 <= len(proxy.vertices) <= 350 and not proxy.identity
    assert np.isin(np.arange(len(proxy.vertices)), proxy.faces).all()
    # Every full vertex maps to a proxy vertex within about one cell.
    cell = np.sqrt(small.area / 300)
    assert np.linalg.norm(v - proxy.vertices[proxy.nearest], axis=1).max() < 2 * cell
    assert build_clustered_proxy(v, f, len(v)).identity


def test_coarsen_graph(small):
    adjacency = vertex_adjacency(small.faces, len(small.vertices))
    n = adjacency.shape[0]
    labels, coarse = coarsen_graph(adjacency, 300)
    assert coarse.shape == (300, 300) and labels.shape == (n,)
    assert set(np.unique(labels)) == set(range(300))
    # Clusters hold about the same number of vertices (n / 300 ≈ 6 here).
    sizes = np.bincount(labels)
    assert sizes.max() <= 2 * n / 300 and sizes.min() >= 1
    # The coarse graph is the quotient: clusters adjacent iff an input edge joins them.
    i, j = adjacency.nonzero()
    keep = labels[i] != labels[j]
    quotient = sp.csr_matrix(
        (np.ones(keep.sum()), (labels[i][keep], labels[j][keep])), shape=(300, 300)
    )
    np.testing.assert_array_equal((quotient > 0).toarray(), coarse.toarray() > 0)
    assert coarse.diagonal().sum() == 0 and set(np.unique(coarse.data)) == {1.0}
    # Every cluster is connected in the input graph.
    for c in range(0, 300, 37):
        members = np.flatnonzero(labels == c)
        sub = adjacency[members][:, members]
        assert sp.csgraph.connected_components(sub, directed=False)[0] == 1
    # Repeats sharing their first levels (down to 600 clusters) still differ at the end
    # and are each a coarsening to the target.
    (la, ca), (lb, cb) = coarsen_graphs(adjacency, 300, [0, 1], shared_factor=2.0)
    assert ca.shape == cb.shape == (300, 300)
    assert not np.array_equal(la, lb)
    # A graph with at most the target count is its own coarsening.
    same, full = coarsen_graph(adjacency, n)
    np.testing.assert_array_equal(same, np.arange(n))
    assert (full != adjacency).nnz == 0


def test_proxy_path_follows_the_exact_path():
    mesh = implicit_bumpy_sphere(
        [((0, 0, 1), 0.5, 0.25), ((1, 0, 0), 0.3, 0.2), ((0, -1, -1), 0.4, 0.3)], res=44
    )
    n = len(mesh.vertices)
    assert n > 3500
    exact = compute(mesh, Params(algorithm="exact")).values
    proxy = compute(mesh, Params(algorithm="proxy", proxy_vertices=2000)).values
    auto = compute(mesh, Params(exact_max_vertices=1000, proxy_vertices=2000)).values
    np.testing.assert_array_equal(auto, proxy)
    # A proxy as large as the mesh merges nothing: the exact result, bit for bit.
    np.testing.assert_array_equal(
        compute(mesh, Params(algorithm="proxy", proxy_vertices=n)).values, exact
    )
    cluster = compute(
        mesh, Params(algorithm="proxy", proxy_vertices=2000, proxy_method="cluster")
    ).values
    qem = compute(mesh, Params(algorithm="proxy", proxy_vertices=2000, proxy_method="qem")).values
    # The local stage reads only the connectivity: the graph coarsening keeps its ring
    # growth and follows the exact map best (measured 0.87 here, 0.96–0.99 on SHREC
    # meshes of 15K–35K vertices, see the Notes of compute); an even-edged (clustered)
    # proxy less well (0.74), QEM's curvature-adaptive one least (0.44).
    r_graph, r_cluster, r_qem = (np.corrcoef(exact, s)[0, 1] for s in (proxy, cluster, qem))
    assert r_graph > 0.83
    assert r_graph > r_cluster + 0.1
    assert r_cluster > 0.7
    assert r_cluster > r_qem + 0.1


def test_graph_details_equal_compute_details(small):
    v, f = np.asarray(small.vertices), np.asarray(small.faces)
    a = compute_details(v, f).combined
    b = graph_details(v, vertex_adjacency(f, len(v))).combined
    np.testing.assert_array_equal(a, b)


def test_unreferenced_vertices_and_bad_input(small):
    v = np.vstack([small.vertices, [[5.0, 5.0, 5.0]]])
    s = compute(trimesh.Trimesh(v, small.faces, process=False), Params()).values
    assert s[-1] == 0.0 and s[:-1].max() == 1.0
    with pytest.raises(MeshError) as err:
        compute(trimesh.Trimesh(small.vertices, np.zeros((0, 3), int), process=False), Params())
    assert err.value.code == "no_faces"
    bad = small.vertices.copy()
    bad[0, 0] = np.nan
    with pytest.raises(MeshError) as err:
        compute(trimesh.Trimesh(bad, small.faces, process=False), Params())
    assert err.value.code == "non_finite"
    # A surface of zero area cannot be clustered in space: a clear error, not a crash.
    line = np.zeros((3000, 3))
    line[:, 0] = np.arange(3000)
    strip = np.stack([np.arange(2998), np.arange(1, 2999), np.arange(2, 3000)], axis=1)
    degenerate = trimesh.Trimesh(line, strip, process=False)
    with pytest.raises(MeshError) as err:
        compute(
            degenerate,
            Params(exact_max_vertices=100, proxy_vertices=500, proxy_method="cluster"),
        )
    assert err.value.code == "degenerate_mesh"
    # The graph coarsening needs only the connectivity, like the exact path.
    s = compute(degenerate, Params(exact_max_vertices=100, proxy_vertices=500)).values
    assert np.isfinite(s).all() and s.max() == 1.0


# Eq. 8–9 against values computed by hand.


def test_saliency_error_by_hand():
    s = [0.0, 2.0, 4.0]  # range-normalised: 0, 0.5, 1
    gt = [1.0, 1.0, 3.0]  # range-normalised: 0, 0, 1
    assert saliency_error(s, gt) == pytest.approx(0.5 / 3)
    assert saliency_error(s, s) == 0.0
    assert saliency_error(s, gt, normalisation="none") == pytest.approx((1 + 1 + 1) / 3)
    # Per class: every vertex of every mesh counts once.
    pooled = pooled_saliency_error([(s, gt), ([0.0, 1.0], [1.0, 0.0])])
    assert pooled == pytest.approx((0.5 + 2.0) / 5)


def test_similarity_by_hand():
    s = [1.0, 1.0, 2.0]  # sum-normalised: 0.25, 0.25, 0.5
    gt = [0.0, 3.0, 1.0]  # sum-normalised: 0, 0.75, 0.25
    assert similarity(s, gt) == pytest.approx(0.0 + 0.25 + 0.25)
    assert similarity(gt, gt) == pytest.approx(1.0)
    assert similarity([1.0, 0.0], [0.0, 1.0]) == 0.0
    assert similarity(s, gt, normalisation="none") == pytest.approx(0 + 1 + 1)
    np.testing.assert_allclose(normalise_map([-1.0, 1.0], "sum"), [0.0, 1.0])
    np.testing.assert_allclose(normalise_map([2.0, 2.0], "sum"), [0.5, 0.5])
    with pytest.raises(ValueError):
        similarity([1.0, 2.0], [1.0])
    with pytest.raises(ValueError):
        saliency_error([np.nan], [1.0])
