"""Saliency-guided scan integration (002 Sec. 5.3)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from workers.geometry.measures import mean_edge_length
from workers.metrics.distance import SurfaceDistance
from workers.segmentation import scans as si

HEIGHT, WIDTH = 0.25, 0.2  # the bump of tests.meshes.bumpy_sphere


def _bumped(points):
    unit = points / np.linalg.norm(points, axis=1, keepdims=True)
    angle = np.arccos(np.clip(unit[:, 2], -1, 1))
    return unit * (1 + HEIGHT * np.exp(-(angle / WIDTH) ** 2))[:, None], angle


def _scan(subdivisions, rotation, keep, bump=False):
    """A range scan: the faces of a (rotated, so differently sampled) icosphere whose
    centroid satisfies ``keep``; with ``bump`` the sphere carries the bump."""
    m = trimesh.creation.icosphere(subdivisions)
    v = Rotation.from_euler("xyz", rotation, degrees=True).apply(m.vertices)
    angle = np.arccos(np.clip(v[:, 2] / np.linalg.norm(v, axis=1), -1, 1))
    if bump:
        v, angle = _bumped(v)
    faces = m.faces[keep(v[m.faces].mean(axis=1))]
    cut = trimesh.Trimesh(v, faces, process=False)
    used = np.unique(faces)
    cut.remove_unreferenced_vertices()
    return cut, angle[used]


def test_two_exactly_registered_scans_of_a_sphere_stay_on_the_sphere():
    top, _ = _scan(5, (0, 0, 0), lambda c: c[:, 2] > -0.3)
    bottom, _ = _scan(5, (17, 29, 41), lambda c: c[:, 2] < 0.3)
    scans = [si.Scan(m.vertices, m.faces, np.abs(m.vertices[:, 2]) < 0.1,
                     np.ones(len(m.vertices))) for m in (top, bottom)]
    out = si.integrate(scans)
    radius = np.linalg.norm(out.points, axis=1)
    h = mean_edge_length(top.vertices, top.faces)
    assert np.abs(radius - 1).max() < 0.1 * h
    # Both integration schemes ran, and the whole sphere is covered.
    assert out.salient.any() and (~out.salient).any()
    assert np.all(np.abs(np.einsum("ij,ij->i", out.normals, out.points / radius[:, None])) > 0.9)
    gaps, _ = trimesh.creation.icosphere(3).vertices, None
    nearest = np.min(np.linalg.norm(gaps[:, None] - out.points[None, ::7], axis=2), axis=1)
    assert nearest.max() < 0.2


def test_salient_icp_corrects_a_small_rigid_misregistration():
    """A bump seen by two noisy scans, one moved by about one sampling step: the
    salient-region ICP brings the integrated bump within the noise of the surface,
    plain averaging of the overlap leaves it half the misregistration away."""
    a, angle_a = _scan(5, (0, 0, 0), lambda c: c[:, 2] > -0.2, bump=True)
    b, angle_b = _scan(5, (11, 23, 37), lambda c: c[:, 2] > -0.5, bump=True)
    h = mean_edge_length(a.vertices, a.faces)
    sigma = 0.15 * h
    rng = np.random.default_rng(0)
    move = Rotation.from_euler("xyz", (0.4, -0.3, 0.2), degrees=True)
    va = a.vertices + rng.normal(scale=sigma, size=a.vertices.shape)
    vb = move.apply(b.vertices) + [0.3 * h, -0.2 * h, 1.0 * h]  # the scan added second
    vb = vb + rng.normal(scale=sigma, size=vb.shape)
    scans = [si.Scan(va, a.faces, angle_a < 0.45, np.ones(len(va))),
             si.Scan(vb, b.faces, angle_b < 0.45, np.ones(len(vb)))]
    truth, _ = _scan(6, (5, 7, 9), lambda c: c[:, 2] > -1.1, bump=True)
    distance = SurfaceDistance(truth)
    ours = si.integrate(scans)
    plain = si.plain_average(scans)
    on_bump = lambda s: s.points[_bumped(s.points)[1] < 0.3]  # noqa: E731
    assert distance(on_bump(ours)).mean() < sigma
    assert distance(on_bump(plain)).mean() > 2 * sigma


def test_one_scan_or_no_overlap_is_refused_saying_why():
    top, _ = _scan(3, (0, 0, 0), lambda c: c[:, 2] > 0.5)
    bottom, _ = _scan(3, (0, 0, 0), lambda c: c[:, 2] < -0.5)
    scan = lambda m: si.Scan(m.vertices, m.faces, np.zeros(len(m.vertices), bool),  # noqa: E731
                             np.zeros(len(m.vertices)))
    with pytest.raises(si.IntegrationError, match="two or more scans"):
        si.integrate([scan(top)])
    with pytest.raises(si.IntegrationError, match="do not overlap"):
        si.integrate([scan(top), scan(bottom)])


def test_icp_recovers_a_known_rigid_transform():
    rng = np.random.default_rng(1)
    dst, _ = _bumped(rng.normal(size=(3000, 3)))
    dst = dst[dst[:, 2] > 0.6]
    rot = Rotation.from_euler("xyz", (1.0, -0.5, 0.7), degrees=True).as_matrix()
    src = (dst - [0.01, 0.0, 0.02]) @ rot
    r, t, moved = si.icp(src, dst, 0.2, 100, 1e-12)
    np.testing.assert_allclose(moved, dst, atol=1e-6)
