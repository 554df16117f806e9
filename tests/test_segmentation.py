"""Salient-region segmentation by an MRF over scale labels (002 Sec. 5.2, Eq. 20–22)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from tests.meshes import bump_vertices, bumpy_sphere, sphere
from workers.saliency import lee2005, spectral
from workers.segmentation import mrf
from workers.segmentation.regions import region_count, region_statistics, threshold_mask


def _synthetic_maps(mesh, seed=0):
    """Five smooth-ish maps: each scale peaks around its own direction, plus noise."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(5, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    unit = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    d2 = ((unit[None] - centres[:, None]) ** 2).sum(-1)
    return np.exp(-d2 / 0.3) + 0.2 * rng.random((5, len(unit)))


def test_beta_zero_labels_every_salient_vertex_with_its_arg_max_scale():
    mesh = sphere(3)
    maps = _synthetic_maps(mesh)
    seg = mrf.segment(mesh.vertices, mesh.faces, maps, mrf.Params(beta=0.0))
    top = maps.max(axis=0)
    salient = top > mrf.Params().level * top.mean()
    assert 0 < salient.sum() < len(top)
    np.testing.assert_array_equal(seg.salient, salient)
    # Eq. 21: the lowest one-point cost is the arg-max scale (labels are 1-based).
    np.testing.assert_array_equal(seg.labels[salient], np.argmax(maps, axis=0)[salient] + 1)
    np.testing.assert_array_equal(seg.labels[~salient], 0)


def test_large_beta_gives_one_label_everywhere():
    mesh = sphere(3)
    maps = _synthetic_maps(mesh)
    loose = mrf.segment(mesh.vertices, mesh.faces, maps, mrf.Params(beta=0.5))
    assert len(np.unique(loose.labels)) > 1
    seg = mrf.segment(mesh.vertices, mesh.faces, maps, mrf.Params(beta=1e3))
    assert len(np.unique(seg.labels)) == 1


def test_expansion_lowers_the_energy_of_the_independent_labelling():
    mesh = sphere(3)
    maps = _synthetic_maps(mesh, seed=1)
    unary = mrf.observation_costs(maps, 1.0)
    pairs = mrf.neighbour_pairs(mesh.vertices, mesh.faces, 0.1)
    w = np.full(len(pairs), 0.2)
    start = np.argmin(unary, axis=1)
    labels, energy, _ = mrf.alpha_expansion(unary, pairs, w, start, 5)
    rows = np.arange(len(start))

    def e(lab):
        return unary[rows, lab].sum() + w[lab[pairs[:, 0]] != lab[pairs[:, 1]]].sum()

    assert energy == pytest.approx(e(labels))
    assert energy < e(start)
    # No single expansion move from the result lowers it further (a local minimum).
    for alpha in range(unary.shape[1]):
        for flip in (labels != alpha).nonzero()[0][:50]:
            trial = labels.copy()
            trial[flip] = alpha
            assert e(trial) >= energy - 1e-9


def _noisy_bump(noise=0.006):
    mesh = bumpy_sphere(4)
    rng = np.random.default_rng(0)
    v = mesh.vertices + rng.normal(scale=noise, size=mesh.vertices.shape)
    return trimesh.Trimesh(v, mesh.faces, process=False)


def test_bump_on_a_noisy_sphere_is_one_salient_region_while_thresholding_fragments():
    """002 Fig. 23 (e) against (f): the MRF on spectral's scales keeps the bump as one
    region; Lee's saliency thresholded at its 30th percentile breaks into several."""
    mesh = _noisy_bump()
    bump = bump_vertices(mesh)
    r = spectral.compute_scales(mesh, spectral.Params())
    seg = mrf.segment(mesh.vertices, mesh.faces, r.scales)
    assert region_count(seg.salient, mesh.faces) == 1
    assert seg.salient[bump].mean() > 0.8
    assert seg.salient[~bump].mean() < 0.1
    lee = lee2005.compute(mesh, lee2005.Params()).values
    assert region_count(threshold_mask(lee), mesh.faces) >= 3


@pytest.mark.parametrize("module", [spectral, lee2005])
def test_compute_scales_keeps_the_saliency_values(module):
    mesh = bumpy_sphere(3)
    p = module.Params()
    with_scales = module.compute_scales(mesh, p)
    np.testing.assert_array_equal(with_scales.values, module.compute(mesh, p).values)
    assert with_scales.scales.shape == (5, len(mesh.vertices))


def test_spectral_scale_maps_sum_to_the_summed_map():
    mesh = bumpy_sphere(4)
    p = spectral.Params(proxy_vertices=1000)
    r = spectral.compute_scales(mesh, p)
    np.testing.assert_allclose(r.scales.sum(axis=0), spectral.scale_saliency(mesh, p),
                               rtol=1e-9, atol=1e-12)


def test_unreferenced_vertices_are_unlabelled_and_statistics_add_up():
    mesh = sphere(3)
    v = np.vstack([mesh.vertices, [[5.0, 5.0, 5.0]]])
    maps = np.hstack([_synthetic_maps(mesh), np.ones((5, 1))])
    seg = mrf.segment(v, mesh.faces, maps, mrf.Params(beta=0.5))
    assert seg.labels[-1] == -1 and not seg.salient[-1]
    stats = region_statistics(seg.salient, maps.sum(axis=0), v, mesh.faces)
    assert stats["count"] == region_count(seg.salient, mesh.faces) >= 1
    assert sum(r["area_share"] for r in stats["regions"]) == pytest.approx(stats["area_share"])
    assert 0 < stats["area_share"] < 1


def test_neighbour_pairs_are_the_ball_and_the_edges_each_once():
    mesh = _noisy_bump()
    v, f = mesh.vertices, mesh.faces
    radius = 1.4 * float(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).mean())
    pairs = mrf.neighbour_pairs(v, f, radius)
    got = {tuple(p) for p in pairs.tolist()}
    assert len(got) == len(pairs) and all(i < j for i, j in got)
    d = np.linalg.norm(v[:, None] - v[None], axis=2)
    ball = {(i, j) for i, j in zip(*np.nonzero(np.triu(d <= radius, 1)), strict=True)}
    edges = {tuple(sorted(e)) for face in f.tolist() for e in
             ((face[0], face[1]), (face[1], face[2]), (face[2], face[0]))}
    assert ball - edges and edges - ball  # the radius neither covers nor misses the rings
    assert got == ball | edges


def test_expansion_stops_short_of_full_convergence_within_its_gain(monkeypatch):
    """The cycles stop once one gains less than CYCLE_GAIN; running them to no
    improvement at all lowers the energy by less than that again."""
    mesh = _noisy_bump(0.01)
    r = spectral.compute_scales(mesh, spectral.Params())
    quick = mrf.segment(mesh.vertices, mesh.faces, r.scales, mrf.Params(max_cycles=100))
    monkeypatch.setattr(mrf, "CYCLE_GAIN", 0.0)
    full = mrf.segment(mesh.vertices, mesh.faces, r.scales, mrf.Params(max_cycles=100))
    assert full.energy <= quick.energy <= full.energy * (1 + 2 * mrf.CYCLE_GAIN + 1e-4)
    assert quick.cycles <= full.cycles
    assert (quick.salient != full.salient).mean() < 0.01
