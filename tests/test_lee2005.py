"""Lee, Varshney, Jacobs 2005 mesh saliency: the paper's behaviour on built meshes."""

import numpy as np
import pydantic
import pytest
import trimesh
from scipy.spatial import cKDTree

from workers.geometry import (
    bounding_box_diagonal,
    gaussian_weighted_averages,
    itti_normalise,
    mean_curvature,
    vertex_adjacency,
)
from workers.saliency import lee2005, methods
from workers.saliency.lee2005 import Params, centre_surround_maps, combine_maps, compute

EXACT = Params(algorithm="exact")
FAST = Params(algorithm="fast")


def bumped_sphere(bumps=(((0, 0, 1), 0.15, 0.15),), subdivisions=5):
    """Unit icosphere displaced along its normals by Gaussian bumps (centre, height, width)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    n = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    r = np.ones(len(n))
    for centre, height, width in bumps:
        c = np.asarray(centre, float) / np.linalg.norm(centre)
        d = np.linalg.norm(n - c, axis=1)
        r += height * np.exp(-(d**2) / (2 * width**2))
    return trimesh.Trimesh(n * r[:, None], m.faces, process=False)


def chord(mesh, centre):
    n = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    return np.linalg.norm(n - np.asarray(centre) / np.linalg.norm(centre), axis=1)


def pearson(a, b):
    return float(np.corrcoef(a, b)[0, 1])


@pytest.fixture(scope="module")
def one_bump():
    return bumped_sphere()


@pytest.fixture(scope="module")
def featured():
    """A sphere with features of several sizes, a dent included."""
    return bumped_sphere(
        (
            ((0, 0, 1), 0.15, 0.15),
            ((1, 0.2, 0), 0.08, 0.06),
            ((-0.5, 1, -0.3), -0.1, 0.1),
            ((0.3, -1, -0.8), 0.05, 0.25),
        )
    )


_CACHE: dict[tuple[str, str], np.ndarray] = {}


def one_bump_result(kind: str, params: Params) -> np.ndarray:
    """Cached results on the one-bump sphere: each grid-path call costs ~1 s."""
    key = (kind, params.algorithm)
    if key not in _CACHE:
        mesh = bumped_sphere()
        raw = centre_surround_maps(mesh, params)
        _CACHE["raw", params.algorithm] = raw
        _CACHE["saliency", params.algorithm] = combine_maps(raw, mesh.faces, params)
        # The split is what compute() does.
        if params is EXACT:
            np.testing.assert_array_equal(_CACHE["saliency", "exact"], compute(mesh, EXACT).values)
    return _CACHE[key]


@pytest.fixture(scope="module")
def exact_featured(featured):
    return compute(featured, EXACT).values


@pytest.fixture(scope="module")
def fast_featured(featured):
    return compute(featured, FAST).values


@pytest.mark.parametrize("params", [EXACT, FAST], ids=["exact", "fast"])
def test_the_bump_is_the_most_salient_region(one_bump, params):
    s = one_bump_result("saliency", params)
    d = chord(one_bump, (0, 0, 1))
    # The bump's support (displacement > 1% of its height, d < 3 widths) is 5% of the
    # vertices; its top, the top 3% of saliency and the maximum all lie on it.
    bump, top, far = d < 0.45, d < 0.15, d > 0.7
    assert 0.04 < bump.mean() < 0.06
    assert d[np.argmax(s)] < 0.45
    assert s.max() == 1.0 and s.min() == 0.0
    assert s[top].mean() > 100 * s[far].mean()
    assert np.all(bump[s >= np.quantile(s, 0.97)])


@pytest.mark.parametrize("params", [EXACT, FAST], ids=["exact", "fast"])
def test_plain_sphere_has_negligible_centre_surround_differences(one_bump, params):
    sphere = trimesh.creation.icosphere(subdivisions=5)
    raw_plain = centre_surround_maps(sphere, params)
    raw_bump = one_bump_result("raw", params)
    # Per scale, the plain sphere's largest difference is below a millionth... of the
    # bumped sphere's, and of its own curvature (1); this is what "low saliency" means
    # before normalisation, which by design rescales any non-constant map.
    assert np.all(raw_plain.max(axis=1) < 1e-4 * raw_bump.max(axis=1))
    assert raw_plain.max() < 1e-5


def test_centre_surround_is_zero_on_constant_curvature_and_gaussian_smooths():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=3.0)
    c = mean_curvature(sphere.vertices, sphere.faces)
    np.testing.assert_allclose(c, 1 / 3.0, rtol=0.02)
    bumped = bumped_sphere()
    cb = mean_curvature(bumped.vertices, bumped.faces)
    eps = 0.003 * bounding_box_diagonal(bumped.vertices)
    g = gaussian_weighted_averages(bumped.vertices, cb, np.array([2, 4, 8, 16]) * eps)
    variances = [cb.var(), *g.var(axis=1)]
    assert all(a > b for a, b in zip(variances[:-1], variances[1:], strict=True))


@pytest.mark.parametrize("params", [EXACT, FAST], ids=["exact", "fast"])
def test_invariant_to_scaling_translation_rotation(featured, exact_featured, fast_featured, params):
    base = exact_featured if params is EXACT else fast_featured
    rot = trimesh.transformations.random_rotation_matrix(np.random.default_rng(5).random(3))
    transforms = {
        "scale": trimesh.transformations.scale_matrix(3.7),
        "translate": trimesh.transformations.translation_matrix([10.0, -5.0, 2.0]),
        "rotate": rot,
    }
    if params is FAST:  # the grid path costs ~1 s a call: all three at once
        transforms = {"all": transforms["translate"] @ transforms["rotate"] @ transforms["scale"]}
    for name, matrix in transforms.items():
        moved = featured.copy()
        moved.apply_transform(matrix)
        r = pearson(base, compute(moved, params).values)
        assert r >= 0.99, (name, r)


@pytest.mark.parametrize("params", [EXACT, FAST], ids=["exact", "fast"])
def test_mirror_symmetric_shape_gives_mirror_symmetric_saliency(params):
    # The icosphere is symmetric under x → −x, so are these bumps.
    m = bumped_sphere(
        (((0.6, 0, 0.8), 0.12, 0.1), ((-0.6, 0, 0.8), 0.12, 0.1), ((0, 1, 0), 0.06, 0.2))
    )
    mirror = m.vertices * np.array([-1.0, 1.0, 1.0])
    dist, perm = cKDTree(m.vertices).query(mirror)
    assert dist.max() < 1e-9
    s = compute(m, params).values
    np.testing.assert_allclose(s, s[perm], atol=1e-6)
    assert s.max() == 1.0


@pytest.mark.parametrize(
    "name",
    ["featured", "torus", "open_hemisphere"],
)
def test_fast_path_agrees_with_exact_on_small_meshes(name, featured, exact_featured, fast_featured):
    if name == "featured":
        assert pearson(exact_featured, fast_featured) >= 0.95
        return
    if name == "torus":
        mesh = trimesh.creation.torus(
            major_radius=1.0, minor_radius=0.35, major_sections=96, minor_sections=48
        )
        v = mesh.vertices.copy()
        v[:, 2] *= 1 + 0.3 * np.exp(-((v[:, 0] - 1.2) ** 2 + v[:, 1] ** 2) / 0.05)
        mesh = trimesh.Trimesh(v, mesh.faces, process=False)
        exact = compute(mesh, EXACT).values
    else:
        full = bumped_sphere((((0, 0, 1), 0.1, 0.1), ((1, 0, 0.2), 0.08, 0.08)))
        keep = full.vertices[full.faces].mean(axis=1)[:, 2] > -0.2
        mesh = trimesh.Trimesh(full.vertices, full.faces[keep], process=False)
        mesh.remove_unreferenced_vertices()
        assert len(mesh.outline().entities) == 1  # really open
        exact = compute(mesh, EXACT).values
    fast = compute(mesh, FAST).values
    assert pearson(exact, fast) >= 0.95


def test_auto_uses_exact_below_the_threshold_and_fast_above_reporting_progress(one_bump):
    auto = compute(one_bump, Params()).values
    np.testing.assert_array_equal(auto, one_bump_result("saliency", EXACT))
    calls = []
    auto_fast = compute(one_bump, Params(exact_max_vertices=100),
                        lambda f, s: calls.append((f, s))).values
    np.testing.assert_array_equal(auto_fast, one_bump_result("saliency", FAST))
    fractions = [f for f, _ in calls]
    assert len(calls) >= 5  # stages and one report per grid scale
    assert all(0.0 <= f <= 1.0 for f in fractions)
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert all(isinstance(s, str) and s for _, s in calls)


def test_itti_stage_promotes_one_bump_over_many_equal_bumps():
    # Lee Sec. 3 / Itti: a scale map with one outstanding peak is promoted over one with
    # many comparable peaks. Twelve identical bumps on the icosahedron's vertices (equal
    # by symmetry) against one of them alone; both maps peak at 1 after mapping to
    # [0, 1], so the maximum of the normalised map is the factor (1 − m̄)². The DoG ring
    # around every bump adds many small 1-ring maxima to both, so the margin is modest.
    bump = (0.06, 0.06)
    ico = trimesh.creation.icosahedron().vertices
    one = bumped_sphere(((ico[0], *bump),))
    twelve = bumped_sphere(tuple((c, *bump) for c in ico))
    adjacency = vertex_adjacency(one.faces, len(one.vertices))
    raw_one, raw_twelve = centre_surround_maps(one, EXACT), centre_surround_maps(twelve, EXACT)
    for k in range(len(EXACT.scales)):
        factor_one = itti_normalise(raw_one[k], adjacency).max()
        factor_twelve = itti_normalise(raw_twelve[k], adjacency).max()
        assert factor_one > 1.1 * factor_twelve, k


def test_normalisation_none_is_the_plain_sum_of_raw_maps(one_bump):
    s = compute(one_bump, Params(algorithm="exact", normalisation="none")).values
    raw = one_bump_result("raw", EXACT).sum(axis=0)
    np.testing.assert_allclose(s, (raw - raw.min()) / np.ptp(raw), atol=1e-12)


def tetrahedron():
    return trimesh.Trimesh(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]],
        [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        process=False,
    )


def odd_meshes():
    tri = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]], [[0, 1, 2]], process=False)
    a = bumped_sphere(subdivisions=3)
    b = trimesh.creation.box()
    b.apply_translation([5.0, 0, 0])
    two = trimesh.util.concatenate([a, b])
    extra = trimesh.Trimesh(np.vstack([a.vertices, [[9.0, 9, 9]]]), a.faces, process=False)
    flat = trimesh.Trimesh(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]], [[0, 1, 2], [1, 3, 2]], process=False
    )
    return {
        "tetrahedron": tetrahedron(),
        "triangle": tri,
        "two_components": two,
        "unreferenced_vertex": extra,
        "flat_square": flat,
    }


# Unreferenced vertices are dropped before either path runs, so exact covers that case.
ODD_CASES = [
    pytest.param(name, params, id=f"{p_id}-{name}")
    for name in odd_meshes()
    for params, p_id in ((EXACT, "exact"), (FAST, "fast"))
    if not (name == "unreferenced_vertex" and params is FAST)
]


@pytest.mark.parametrize(("name", "params"), ODD_CASES)
def test_small_open_and_multi_component_meshes_never_crash(name, params):
    mesh = odd_meshes()[name]
    s = compute(mesh, params).values
    assert s.shape == (len(mesh.vertices),) and s.dtype == np.float64
    assert np.all(np.isfinite(s)) and s.min() >= 0.0 and s.max() <= 1.0
    if name in ("tetrahedron", "triangle", "flat_square"):
        # Smaller than the smallest neighbourhood: every map is constant.
        assert np.all(s == 0.0)
    if name == "unreferenced_vertex":
        assert s[-1] == 0.0
        np.testing.assert_allclose(s[:-1], compute(bumped_sphere(subdivisions=3), params).values)


@pytest.mark.parametrize(
    ("mesh", "message"),
    [
        (trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), int), process=False), "no faces"),
        (
            trimesh.Trimesh([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False),
            "NaN",
        ),
        (trimesh.Trimesh(np.ones((3, 3)), [[0, 1, 2]], process=False), "one point"),
    ],
    ids=["no-faces", "nan", "collapsed"],
)
def test_unusable_input_raises_value_error(mesh, message):
    with pytest.raises(ValueError, match=message):
        compute(mesh, Params())


def test_scales_too_small_for_a_grid_fall_back_to_exact_sums(one_bump):
    # ε = 0.001% of the diagonal would need a grid of ~10¹⁴ nodes; those sums run exactly
    # (each neighbourhood is the vertex alone, so every map is 0).
    tiny = Params(algorithm="fast", epsilon_fraction=1e-5)
    assert np.all(compute(one_bump, tiny).values == 0.0)
    mixed = Params(algorithm="fast", scales=[0.01, 6.0])
    maps = centre_surround_maps(one_bump, mixed)
    assert np.all(maps[0] == 0.0) and maps[1].max() > 0


def test_registered_with_documented_parameters():
    method = methods()["lee2005"]
    assert method is lee2005.METHOD and method.compute is compute and method.params is Params
    schema = Params.model_json_schema()
    for name, prop in schema["properties"].items():
        assert prop.get("description"), name
    p = Params()
    assert p.scales == [2, 3, 4, 5, 6] and p.epsilon_fraction == 0.003
    assert p.surround_factor == 2 and p.radius_factor == 2 and p.normalisation == "itti"
    for bad in (
        {"scales": []},
        {"scales": [2, -1]},
        {"epsilon_fraction": 0},
        {"surround_factor": 1.0},
        {"algorithm": "magic"},
        {"unknown": 1},
    ):
        with pytest.raises(pydantic.ValidationError):
            Params(**bad)
