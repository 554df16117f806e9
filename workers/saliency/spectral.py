"""Spectral mesh saliency of Song, Liu, Martin and Rosin (ACM TOG 33(1), 2014).

Algorithm 1 of the paper, on a QEM-simplified proxy M̂ of m vertices:

1. Gaussian-smooth M̂ at t_s ∈ {ε², 2ε², 3ε², 4ε², 5ε²} (Eq. 10–11, radius 2.5√t) and
   at the dynamic scales k(i)·t_s (Eq. 17, radius 2.5√(k(i)t_s)): ten smoothed meshes.
2. For each: geometric Laplacian (Eq. 1–4), its spectrum (Eq. 5), log-Laplacian
   spectrum (Eq. 6), 9-tap moving average (Eq. 7), spectral irregularity R (Eq. 8),
   spectral saliency S = B R Bᵀ W summed per row (Eq. 9).
3. Scale saliency |S(i, k(i)t) − S(i, t)| (Eq. 18–19), summed over the five scales.
4. Nearest-point mapping to the full mesh (k-d tree), Laplacian smoothing, log
   (Sec. 3.3, Algorithm 1); then min–max to [0, 1] (the registry's contract).

``_reference_compute`` is the straightforward dense implementation of the same
equations (full m × m matrices, the full product of Eq. 9, explicit loops) that the
tests and ``benchmarks/spectral.py`` check the fast path against.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import trimesh
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator
from threadpoolctl import threadpool_limits

from workers.config import job_threads
from workers.geometry.connectivity import unique_edges, vertex_adjacency
from workers.geometry.laplacian import (
    gaussian_smooth_points,
    mean_ring_distance,
    normalised_laplacian_dense,
)
from workers.geometry.measures import bounding_box_diagonal
from workers.geometry.normalisation import minmax_normalise
from workers.geometry.proxy import Proxy, build_proxy, map_to_full
from workers.progress import Progress, null_progress, scaled
from workers.saliency import Method, referenced_surface, register

# An eigenvalue |λ| at or below this is a null mode (one per connected component), and
# consecutive eigenvalues closer than this form one (numerically) degenerate cluster;
# per precision of the decomposition. float32: |λ| errors measured ≤ 2e-6 on
# 2,000-vertex proxies (the null mode at ~1e-7), ten times that as the tolerance;
# the first non-null |λ| there is ~1e-3.
_NULL_TOL = {"float64": 1e-9, "float32": 2e-5}
# precision='auto' decomposes in float32 from this many proxy vertices on.
_AUTO_FLOAT32_FROM = 1001
# Edge lengths are clamped to this fraction of the diagonal (zero-length edges).
_MIN_EDGE = 1e-9


class Params(BaseModel):
    """Parameters of spectral mesh saliency; defaults are the paper's values."""

    model_config = ConfigDict(extra="forbid")

    proxy_vertices: int = Field(
        default=2000,
        ge=4,
        le=6000,
        description=(
            "m, the vertex count of the QSlim-simplified mesh the spectra are computed on "
            "(Sec. 3.3; Fig. 11 uses 2,000, Fig. 18 shows 1,000–3,000 barely matter). "
            "Meshes with at most m vertices are used as they are. Cost grows as m³."
        ),
    )
    scales: list[float] = Field(
        default=[1.0, 2.0, 3.0, 4.0, 5.0],
        min_length=1,
        max_length=16,
        description="Scale parameters t_s in units of ε² (Sec. 3.2: ε², 2ε², …, 5ε²).",
    )
    epsilon_fraction: float = Field(
        default=0.002,
        gt=0.0,
        le=0.1,
        description="ε as a fraction of the bounding-box diagonal (Sec. 3.2: 0.2%).",
    )
    epsilon_min_edges: float = Field(
        default=0.4,
        ge=0.0,
        le=5.0,
        description=(
            "Lower bound on ε in mean edge lengths of the simplified mesh, so that the "
            "smallest scale's neighbourhood (2.5ε) reaches the 1-ring; 0 = the paper's ε "
            "alone, with which the Gaussian bank leaves a 2,000-vertex mesh all but "
            "unchanged (see Notes)."
        ),
    )
    radius_factor: float = Field(
        default=2.5,
        ge=1.0,
        le=5.0,
        description="Gaussian neighbourhood radius in units of √t (Sec. 3.1: 2.5√t).",
    )
    average_taps: int = Field(
        default=9,
        ge=1,
        le=101,
        description="n, the length of the moving average J_n of the log spectrum (Eq. 7: 9).",
    )
    eq9_weights: str = Field(
        default="row_normalised",
        pattern="^(row_normalised|distance)$",
        description=(
            "Which W closes Eq. 9: the row-normalised W of Eq. 3–4 (then S·1 = B R Bᵀ 1) "
            "or the un-normalised 1/‖p_i − p_j‖² adjacency."
        ),
    )
    smoothing_iterations: int = Field(
        default=15,
        ge=0,
        le=10_000,
        description=(
            "Laplacian smoothing iterations of the mapped map (Fig. 11: 15), at least; "
            "see smoothing_per_patch."
        ),
    )
    smoothing_per_patch: float = Field(
        default=0.3,
        ge=0.0,
        le=10.0,
        description=(
            "Iterations per full-mesh vertex per proxy vertex: the smoothing runs "
            "max(smoothing_iterations, ceil(smoothing_per_patch·n/m)) iterations so that "
            "it spans the nearest-point patches at any resolution; 0 = always "
            "smoothing_iterations."
        ),
    )
    min_edge_fraction: float = Field(
        default=0.3,
        ge=0.0,
        le=1.0,
        description=(
            "Edge lengths in Eq. 3 are clamped to at least this fraction of the simplified "
            "mesh's mean edge length, so that QEM slivers do not create near-null modes "
            "(0 = the paper's 1/‖p_i − p_j‖² unchanged; see Notes)."
        ),
    )
    precision: str = Field(
        default="auto",
        pattern="^(auto|float64|float32)$",
        description=(
            "Arithmetic of the eigendecompositions: float32 is about twice as fast "
            "(half the memory traffic) with |λ| errors ~1e-6; 'auto' = float32 for "
            "proxies above 1,000 vertices, float64 below (see Notes)."
        ),
    )
    eigensolver: str = Field(
        default="tridiagonal",
        pattern="^(tridiagonal|full)$",
        description=(
            "'tridiagonal': reduce L to tridiagonal form, take the tridiagonal's "
            "eigenvectors and apply the reflectors to two vectors only (B is never "
            "formed); 'full': LAPACK syevd, B formed. Same result to round-off."
        ),
    )
    parallel_spectra: int = Field(
        default=1,
        ge=0,
        le=16,
        description=(
            "How many of the ten decompositions run at once in threads, sharing the "
            "job's SALIENCE_THREADS as BLAS threads; 0 = one per thread. 1 (one "
            "decomposition with all threads) measured fastest on the 2-core machine "
            "(see Notes)."
        ),
    )
    log_floor: float = Field(
        default=1e-3,
        gt=0.0,
        le=1.0,
        description=(
            "The final log is log(S̃/max S̃ + log_floor): the floor keeps zero scale "
            "saliency finite and bounds the map's dynamic range (Algorithm 1 takes log S̃)."
        ),
    )

    @field_validator("scales")
    @classmethod
    def _positive(cls, v: list[float]) -> list[float]:
        if any(not np.isfinite(s) or s <= 0 for s in v):
            raise ValueError("scales must be positive finite numbers")
        return v


# ---------------------------------------------------------------------------------------
# Input



# ---------------------------------------------------------------------------------------
# Section 2: spectral saliency of one mesh


def moving_average(values: NDArray[np.float64], taps: int) -> NDArray[np.float64]:
    """Centred moving average of ``taps`` samples, the window shrunk at the ends (Eq. 7)."""
    n = len(values)
    if n == 0:
        return values.copy()
    half = taps // 2
    c = np.concatenate([[0.0], np.cumsum(values)])
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + (taps - half), 0, n)
    return (c[hi] - c[lo]) / (hi - lo)


def spectral_weights(
    eigenvalues: NDArray[np.float64], taps: int, tolerance: float = _NULL_TOL["float64"]
) -> NDArray[np.float64]:
    """exp(R(f)) for an ascending spectrum |λ_f| (Eq. 6–8), null modes → 1.

    |λ| ≤ ``tolerance`` is a null mode. Degenerate clusters (consecutive eigenvalues
    within ``tolerance``) get the mean of their members' weights, so that S does not
    depend on the eigensolver's choice of basis inside an eigenspace.
    """
    lam = np.abs(np.asarray(eigenvalues, dtype=np.float64))
    g = np.ones(len(lam))
    live = lam > tolerance
    if live.any():
        log_spectrum = np.log(lam[live])  # Eq. 6
        average = moving_average(log_spectrum, taps)  # Eq. 7
        irregularity = np.abs(log_spectrum - average)  # Eq. 8
        g[live] = np.exp(irregularity)  # R = Diag{exp(R(f))}
    if len(lam) > 1:
        starts = np.concatenate([[True], np.diff(lam) > tolerance])
        label = np.cumsum(starts) - 1
        sums = np.bincount(label, g)
        counts = np.bincount(label)
        g = (sums / counts)[label]
    return g


def spectral_filter(
    lap: NDArray, rhs: NDArray[np.float64], taps: int, solver: str = "tridiagonal"
) -> NDArray[np.float64]:
    """B R Bᵀ rhs for the symmetric L = B Λ Bᵀ, R = Diag{exp R(f)} of its spectrum.

    Parameters
    ----------
    lap : (m, m) ndarray of float64 or float32
        Symmetric; overwritten. Its dtype is the arithmetic of the decomposition.
    rhs : (m,) ndarray
    taps : int
        n of the moving average (Eq. 7).
    solver : {'tridiagonal', 'full'}

    Returns
    -------
    (m,) ndarray of float64

    Notes
    -----
    'full' is LAPACK syevd: Householder reduction L = Q T Qᵀ, divide and conquer on
    T, and the back-transformation B = Q V that forms all m² entries of B (2m³ of
    syevd's roughly 4–5m³ flops). Eq. 9 summed per row needs only B (R (Bᵀ rhs)) =
    Q (V (R (Vᵀ (Qᵀ rhs)))), so 'tridiagonal' stops after the reduction (sytrd),
    takes T's eigenpairs by divide and conquer (stevd; faster than MRRR/stemr on
    these spectra, measured 1.2 vs 1.4 s in float64 and 0.56 vs 1.3 s in float32 at
    m = 2,000 under load 4.3) and applies Q's reflectors to two vectors (ormqr)
    instead of forming B. Same spectrum and same S to round-off.
    """
    precision = "float32" if lap.dtype == np.float32 else "float64"
    tol = _NULL_TOL[precision]
    m = len(lap)
    if solver == "full" or m < 3:
        lam, basis = scipy.linalg.eigh(lap, overwrite_a=True, check_finite=False, driver="evd")
        g = spectral_weights(lam, taps, tol)
        b = basis.astype(np.float64, copy=False)
        return b @ (g * (b.T @ rhs))
    sytrd, ormqr = scipy.linalg.lapack.get_lapack_funcs(("sytrd", "ormqr"), (lap,))
    # Eq. 5 in two steps: L = Q T Qᵀ (Householder; lower storage, so Q = diag(1, Q′)
    # with Q′ the QR-form product of the reflectors below the subdiagonal) ...
    packed, diag, sub, tau, info = sytrd(lap, lower=1, lwork=64 * m, overwrite_a=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"sytrd failed (info={info})")
    # ... and T = V Λ Vᵀ (divide and conquer, stevd).
    lam, v = scipy.linalg.eigh_tridiagonal(diag, sub, lapack_driver="stevd", check_finite=False)
    g = spectral_weights(lam, taps, tol).astype(lap.dtype)  # Eq. 6–8
    reflectors = packed[1:, : m - 1]
    y = np.asarray(rhs, dtype=lap.dtype).reshape(m, 1).copy()
    y[1:] = ormqr("L", "T", reflectors, tau, y[1:], lwork=64, overwrite_c=1)[0]  # Qᵀ rhs
    z = (v @ (g * (v.T @ y[:, 0]))).reshape(m, 1)
    z[1:] = ormqr("L", "N", reflectors, tau, z[1:], lwork=64, overwrite_c=1)[0]  # Q z
    return z[:, 0].astype(np.float64)


def spectral_saliency(
    vertices: NDArray[np.float64],
    edges: NDArray[np.int64],
    taps: int = 9,
    eq9_weights: str = "row_normalised",
    min_length: float = 0.0,
    precision: str = "float64",
    solver: str = "tridiagonal",
) -> NDArray[np.float64]:
    """Row sums of S = B R Bᵀ W (Song et al. 2014, Eq. 1–9) for one mesh.

    Parameters
    ----------
    vertices : (m, 3) ndarray
    edges : (e, 2) ndarray of int
        Unique edges of the mesh.
    taps : int
        n of the moving average (Eq. 7).
    eq9_weights : {'row_normalised', 'distance'}
        The W of Eq. 9 (see :class:`Params`).
    min_length : float
        Edge-length clamp.
    precision : {'float64', 'float32'}
        Arithmetic of the decomposition.
    solver : {'tridiagonal', 'full'}
        See :func:`spectral_filter`.

    Returns
    -------
    (m,) ndarray of float64

    Notes
    -----
    B are the orthonormal eigenvectors of the symmetric I − D^{-1/2} W D^{-1/2}, which
    has the spectrum of the row-normalised geometric Laplacian (Eq. 4). Summing S per
    row is S·1 = B (R (Bᵀ (W·1))): two matrix–vector products after the
    eigendecomposition instead of three m × m matrix products.
    """
    m = len(vertices)
    dtype = np.float32 if precision == "float32" else np.float64
    lap, degree = normalised_laplacian_dense(vertices, edges, m, min_length, dtype)  # Eq. 1–4
    ones = np.ones(m) if eq9_weights == "row_normalised" else degree  # W·1
    return spectral_filter(lap, ones, taps, solver)  # Eq. 5–9 summed per row


# ---------------------------------------------------------------------------------------
# Section 3: multi-scale


def dynamic_scale(vertices: NDArray[np.float64], edges: NDArray[np.int64]) -> NDArray:
    """k(i) = c·n_i / Σ_{j∈N(i)} ‖p_i − p_j‖ + 1, c = mean edge length (Eq. 17)."""
    e = np.asarray(edges, dtype=np.int64)
    c = float(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1).mean())
    ring = mean_ring_distance(vertices, e, len(vertices))
    with np.errstate(divide="ignore", invalid="ignore"):
        k = c / ring + 1.0
    # A vertex with no neighbours (or only zero-length edges) keeps Lowe's k = 2.
    return np.where(np.isfinite(k), k, 2.0)


def _mean_edge(vertices, edges) -> float:
    e = np.asarray(edges, dtype=np.int64)
    return float(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1).mean())


def scale_unit(vertices, edges, diagonal: float, p: Params) -> float:
    """ε: ``epsilon_fraction`` of the diagonal, at least ``epsilon_min_edges`` mean edges."""
    e = np.asarray(edges, dtype=np.int64)
    mean_edge = float(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1).mean())
    return max(p.epsilon_fraction * diagonal, p.epsilon_min_edges * mean_edge)


def smoothing_bank(
    vertices: NDArray[np.float64], edges: NDArray[np.int64], diagonal: float, p: Params
) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]], NDArray[np.float64]]:
    """The banks M̂(t_s) and M̂(k(i)t_s) of Algorithm 1 (Eq. 10–11, 17).

    Returns
    -------
    fixed, dynamic : lists of (m, 3) arrays, one per scale
    k : (m,) dynamic scale factors
    """
    eps = scale_unit(vertices, edges, diagonal, p)
    k = dynamic_scale(vertices, edges)
    fixed, dynamic = [], []
    for s in p.scales:
        t = s * eps * eps
        fixed.append(gaussian_smooth_points(vertices, np.sqrt(t), p.radius_factor))
        dynamic.append(gaussian_smooth_points(vertices, np.sqrt(k * t), p.radius_factor))
    return fixed, dynamic, k


def proxy_saliency(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    diagonal: float,
    p: Params,
    progress: Progress = null_progress,
) -> NDArray[np.float64]:
    """Σ_s |S(i, k(i)t_s) − S(i, t_s)| on the (simplified) mesh (Eq. 18–19)."""
    edges = unique_edges(faces)
    progress(0.0, "smoothing bank")
    fixed, dynamic, _ = smoothing_bank(vertices, edges, diagonal, p)
    min_length = max(_MIN_EDGE * diagonal, p.min_edge_fraction * _mean_edge(vertices, edges))
    precision = decomposition_precision(len(vertices), p)
    # A smoothing that changed nothing shares its spectrum.
    unique = {x.tobytes(): x for pair in zip(fixed, dynamic, strict=True) for x in pair}

    def one(positions):
        return spectral_saliency(
            positions, edges, p.average_taps, p.eq9_weights, min_length, precision,
            p.eigensolver,
        )

    budget = job_threads()
    workers = p.parallel_spectra or budget
    done: dict[bytes, NDArray[np.float64]] = {}
    progress(0.0, f"spectrum 0/{len(unique)}")
    # The job's threads shared out: `workers` concurrent decompositions (LAPACK
    # releases the GIL), each with the rest as BLAS threads; see Notes of compute.
    blas = max(1, budget // workers)
    with threadpool_limits(limits=blas, user_api="blas"), ThreadPoolExecutor(workers) as pool:
        for idx, (key, s) in enumerate(
            zip(unique, pool.map(one, unique.values()), strict=True)
        ):
            done[key] = s
            progress((idx + 1) / len(unique), f"spectrum {idx + 1}/{len(unique)}")
    total = np.zeros(len(vertices))
    for a, b in zip(fixed, dynamic, strict=True):
        total += np.abs(done[b.tobytes()] - done[a.tobytes()])  # Eq. 19
    return total


def decomposition_precision(m: int, p: Params) -> str:
    """'float64' or 'float32' for an m-vertex proxy (``Params.precision``)."""
    if p.precision != "auto":
        return p.precision
    return "float32" if m >= _AUTO_FLOAT32_FROM else "float64"


def smoothing_iterations(n_full: int, n_proxy: int, p: Params) -> int:
    """Iterations of the final Laplacian smoothing (see ``Params.smoothing_per_patch``)."""
    extra = int(np.ceil(p.smoothing_per_patch * n_full / max(n_proxy, 1)))
    return max(p.smoothing_iterations, extra)


def final_log(summed: NDArray[np.float64], floor: float) -> NDArray[np.float64]:
    """log S̃ (Algorithm 1), as log(S̃ / max S̃ + floor), min–max to [0, 1]."""
    top = float(summed.max()) if summed.size else 0.0
    if not top > 0:
        return np.zeros_like(summed)
    return minmax_normalise(np.log(np.maximum(summed, 0.0) / top + floor))


def simplified(vertices: NDArray[np.float64], faces: NDArray[np.int64], m: int) -> Proxy:
    """The QEM proxy of the mesh in a canonical pose (centred, principal axes, unit scale).

    fast-simplification's collapse thresholds are absolute and its choices among
    near-equal collapse costs depend on round-off, so simplifying the mesh as given
    makes the proxy (and the map) depend on its scale, position and orientation;
    every later stage is invariant to all three. Nearest-point mapping uses the
    proxy's own vertex ids, so the frame never needs undoing.
    """
    return build_proxy(_canonical(vertices), faces, m)


def _canonical(vertices: NDArray[np.float64]) -> NDArray[np.float64]:
    """Vertices centred on their mean, in their principal axes, with unit box diagonal."""
    centred = vertices - vertices.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    frame = centred @ vecs
    # Fix each axis's sign by the third moment (then a rotated copy lands on the same
    # coordinates up to round-off).
    signs = np.where(np.sum(frame**3, axis=0) < 0, -1.0, 1.0)
    return frame * signs / bounding_box_diagonal(frame)


def compute(
    mesh: trimesh.Trimesh, params: Params, progress: Progress = null_progress
) -> NDArray[np.float64]:
    """Spectral mesh saliency of every vertex, in [0, 1].

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Welded triangle mesh; may be open, have several components or few vertices.
    params : Params
    progress : callable
        ``progress(fraction, stage)``.

    Returns
    -------
    (n_vertices,) ndarray of float64
        Min–max normalised log saliency; all zeros when the scale saliency is zero
        everywhere; 0 at vertices no face references.

    Raises
    ------
    MeshError
        For a mesh without vertices or faces, bad face indices, non-finite
        coordinates, or all vertices at one point.

    References
    ----------
    .. [1] R. Song, Y. Liu, R. R. Martin, P. L. Rosin. Mesh saliency via spectral
       processing. ACM TOG 33(1), 2014: Sec. 2.1 (Eq. 1–5), Sec. 2.2 (Eq. 6–9),
       Sec. 3.1–3.2 (Eq. 10–11, 17–18), Sec. 3.3 (Eq. 19, mapping, smoothing),
       Algorithm 1.
    .. [2] M. Garland, P. Heckbert. Surface simplification using quadric error
       metrics. SIGGRAPH 1997 (QSlim; here fast-simplification's QEM).

    Notes
    -----
    Readings of what the paper leaves open, and deviations:

    - **Simplifier and m.** fast-simplification (QEM, like QSlim) to about
      ``proxy_vertices`` = 2,000 vertices (Fig. 11; Fig. 10 and 18 show the simplifier
      and m in 1,000–3,000 barely matter; Table I's ~23 s for ten decompositions on
      a 2013 dual core fits m ≈ 2,000). A mesh with ≤ m vertices is its own proxy
      and then gets no final smoothing (there are no patches to hide).
    - **Symmetry of L.** After row normalisation (Eq. 3–4) W is not symmetric, so
      "L is symmetric" and "B orthogonal" cannot both hold literally. We use the
      symmetric I − D^{-1/2} W D^{-1/2}, similar to I − D^{-1} W: the same spectrum
      Λ (Eq. 5, taken as |λ|, so the sign convention of L = W − D does not matter),
      and B its orthonormal eigenvectors.
    - **W in Eq. 9.** W denotes the row-normalised matrix after Eq. 3, so W·1 = 1
      and S·1 = B R Bᵀ 1 (``eq9_weights='row_normalised'``); the un-normalised
      1/‖p_i − p_j‖² weights are available as ``eq9_weights='distance'``.
    - **Short edges (deviation).** QEM leaves a few slivers (edges down to 0.1 of
      the mean edge); with weights 1/‖p_i − p_j‖² such a pair is nearly decoupled
      from the rest, its near-null mode (λ ~ 1e-5) gets by far the largest exp(R),
      and the map becomes a map of slivers (one 10K bumped sphere, as simplified
      in its input pose: bump AUC 0.62 at m = 2,000 vs 0.99 at m = 1,000). Edge
      lengths in Eq. 3 are therefore clamped to ≥ 0.3 mean edges
      (``min_edge_fraction``; then 0.99 at both in that pose); 0 restores the
      literal weights.
    - **Pose.** fast-simplification's thresholds are absolute and its tie-breaking
      depends on round-off, so the mesh is simplified in a canonical pose (centred,
      principal axes with third-moment signs, unit box diagonal); every later stage
      is invariant to scale, position and rotation. The diagonal of ε is therefore
      that of the bounding box in principal axes (rotation-invariant; the floor on ε
      decides at m = 2,000 anyway).
    - **Eigenvalue 0 under the log (Eq. 6).** log 0 = −∞, and exp(R) would then give
      the null modes infinite weight, making S constant. Null modes (|λ| ≤ 1e-9, one
      per connected component) are left out of the log spectrum and its moving
      average and get R = 0 (weight exp(0) = 1: "not irregular"). With every weight 1,
      S·1 = B Bᵀ 1 = 1, so S·1 − 1 is exactly the contribution of irregular frequencies.
    - **Moving average (Eq. 7).** Centred 9-tap window; at the ends of the spectrum
      the window shrinks to the available frequencies (no padding values invented).
    - **Degenerate eigenvalues.** Within an eigenspace the eigenvectors are
      arbitrary, yet Eq. 8 gives neighbouring equal eigenvalues different R (their
      windows differ), which would make S depend on the solver. Eigenvalues closer
      than 1e-9 share the mean of their exp(R); then S is basis-independent (and
      mirror-symmetric on a mirror-symmetric mesh).
    - **Gaussian bank (Eq. 10–11).** Smoothing moves vertex positions: F(p_i, t) is
      the Gaussian-weighted mean (σ = √t) of the positions within 2.5√t of p_i (p_i
      included); M̂(k(i)t) uses σ_i = √(k(i)t) and radius 2.5√(k(i)t) at vertex i
      (Sec. 3.2). Both banks smooth M̂ itself, not each other; the connectivity is
      M̂'s, so S(i, ·) of Eq. 19 compares the same vertex across the two meshes.
    - **ε at the resolution used.** With ε = 0.2% of the diagonal the largest
      radius 2.5√(5)ε is 1.1% of the diagonal, below the mean edge of a
      2,000-vertex proxy (≈ 2–4% of the diagonal): the t-bank would leave M̂
      unchanged and the k(i)t bank would touch only its densest spots, so Eq. 19
      would be ~0. Keeping the intent (five Gaussian scales a factor √5 apart in σ,
      the smallest reaching the 1-ring), ε is at least 0.4 mean proxy edges
      (``epsilon_min_edges``; 2.5·0.4 = 1 edge). ``epsilon_min_edges=0`` is the
      literal paper; the tests show its bank moves < 5% of the vertices (those on
      slivers) of a 2,000-vertex proxy.
    - **k(i) (Eq. 17).** c, "the average inter-point distance", is the mean edge
      length of M̂, so k(i) = 1 + c / (mean 1-ring distance of i): 2 on a uniform
      mesh (Lowe's λ = 1), larger where M̂ is denser; computed once on M̂.
    - **Order of sum and mapping.** Algorithm 1 maps each scale map to M, then sums
      and smooths; nearest-point mapping and smoothing are linear, so summing on M̂
      first and mapping once gives the same map.
    - **Smoothing iterations.** Fig. 11 uses 15 on a mesh of unstated size. An
      umbrella iteration with step ½ diffuses by about h/√2 (h = full-mesh edge);
      nearest-point patches are ≈ h·√(n/m) across, so hiding their jumps needs a
      count ∝ n/m: max(15, ⌈0.3·n/m⌉) (15 up to n/m = 50, e.g. 100K → 2,000;
      150 at 1M).
    - **Final log.** log(S̃/max S̃ + 10⁻³): S̃ can be 0 (log −∞); the floor bounds
      the dynamic range at three decades before min–max to [0, 1].
    - Unreferenced vertices are dropped before the method runs and get 0.

    Known weakness (measured, see tests marked xfail): the map is sensitive to the
    proxy's tessellation. Maps of one 10K shape at m = 1,000 and 2,000 correlate
    only ≈ 0.2 (the paper's Fig. 18 shows little change), and a broad bump on a
    sphere is found at some m and proxies (AUC 0.99) but not others (0.51–0.86):
    the weights exp(R) of near-degenerate low modes, and so the mix of their
    eigenvectors in S, change with the tessellation. The alternative reading
    L = D − W (symmetric, as the paper says) with Eq. 9's W·1 = degrees was no
    better (0.39; bump AUC 0.64–0.85). Also tried (Pearson of the m = 1,000 and
    2,000 maps: creature / armadillo / bunny; bump AUC at m = 500 / 1,000 / 2,000;
    the defaults give 0.18 / 0.34 / 0.82; 0.51 / 0.85 / 0.39): an m-independent
    floor on ε (0.4 mean edges of a uniform 1,000-vertex tessellation of the same
    area) 0.44 / 0.39 / 0.91; 0.32 / 0.83 / 0.29; the same with the Eq. 3 length
    clamp m-independent too 0.27 / 0.37 / 0.90; 0.74 / 0.70 / 0.32; replicate
    padding of the moving average (Hou and Zhang's imfilter) 0.02 / 0.32 / 0.86;
    0.23 / 0.84 / 0.66; that floor plus area-weighted Gaussian smoothing (Eq. 10
    as a surface integral) 0.28 / 0.54 / 0.93; 0.17 / 0.99 / 0.64; un-normalised
    W in Eq. 9 (``eq9_weights='distance'``) 0.40 / 0.41 / —; 0.67 / 0.86 / 0.87;
    with the area floor 0.42 / 0.56 / —; 0.64 / 0.87 / 0.89; with the area floor
    and area weights 0.46 / 0.66 / —; 0.70 / 0.95 / 0.91. None reaches 0.8; the
    maps without the final log correlate no better (0.23 / 0.38), so the log is
    not the amplifier.

    Speed (same equations as :func:`_reference_compute`; in float64 equal to it to
    1e-6 in the tests): Eq. 9 summed per row as B (R (Bᵀ (W·1))) — two O(m²)
    products instead of three O(m³) ones; sparse/k-d tree neighbourhoods; bank
    meshes that a smoothing left unchanged share one decomposition; one mapping of
    the summed map instead of five. What remains is ten dense symmetric
    eigenproblems (O(m³)), made cheaper three ways:

    - **B is never formed** (``eigensolver='tridiagonal'``, see
      :func:`spectral_filter`): Householder reduction, divide and conquer on the
      tridiagonal, reflectors applied to two vectors; syevd's back-transformation
      (most of its flops) is skipped. Same S as syevd to ~1e-12 (float64).
    - **float32** (``precision``; 'auto' = float32 for proxies of more than 1,000
      vertices): half the memory traffic of the (memory-bound) reduction. |λ|
      errors ≤ 2e-6 at m = 2,000 (the first non-null |λ| is ~1e-3), so the null
      and degenerate-cluster tolerance is 2e-5 instead of 1e-9 (a float32 null
      eigenvalue is ~1e-7 and, with the float64 tolerance, would enter the log with
      a huge exp(R)). Maps in float32 vs float64: Pearson 0.99998 (max |Δ| 0.01) on
      a 10K creature at m = 2,000, 0.99996 on rocker-arm, 0.9998 on igea. Below
      1,000 vertices the cost is small and float64 keeps the 1e-6 equality with
      the straightforward implementation.
    - **BLAS threads.** One decomposition at a time, with the job's
      ``SALIENCE_THREADS`` as BLAS threads. On the quiet 2-core machine two
      threads take igea (m = 2,000) from 6.3–6.8 s to 5.2–5.7 s; two concurrent
      single-threaded decompositions (``parallel_spectra=2``) were no faster
      (6.4–6.8 s): the reduction is bound by memory bandwidth. Under load OpenBLAS
      threads spin while the other core is busy (two threads measured 1.1–3.5×
      slower than one then), so the service gives each worker process's jobs
      cores ÷ workers threads.

    Measured per decomposition at m = 2,000 (igea's proxy, float32, quiet
    machine): reduction 0.33 s on one BLAS thread, 0.24 s on two; tridiagonal
    divide and conquer 0.20 / 0.17 s. Whole method at m = 2,000
    (``benchmarks/spectral.py``, two BLAS threads, load 0.3–1.7): igea (134K)
    4.99 s (spectra 4.21 s) vs 10.94 s for the float64 syevd path; rocker-arm
    (10K) 4.78 s vs 10.48 s (the straightforward implementation: 26.67 s); 1M
    vertices 12.37 s, 1.18 GB peak. That is still above the 3-s target at 100K
    at m = 2,000: ten reductions alone take 2.4 s. Computing only the
    eigenvectors whose exp(R) differs from 1 (the lowest few hundred) was tried:
    on igea's proxy the lowest 200 / 400 / 800 give r = 0.990 / 0.997 / 0.9998
    against all, but subsets of tridiagonal eigenvectors (MRRR or bisection and
    inverse iteration) cost 0.3–0.6 ms per vector, no less than divide and
    conquer for all of them. At m = 1,000 igea takes 2.10 s.
    """
    p = params
    progress(0.0, "validate")
    surface = referenced_surface(mesh, "spectral")
    v, f = surface.vertices, surface.faces
    progress(0.02, "simplify")
    proxy = simplified(v, f, p.proxy_vertices)
    summed = proxy_saliency(proxy.vertices, proxy.faces, 1.0, p, scaled(progress, 0.1, 0.85))
    progress(0.85, "map to mesh")
    full = map_to_full(proxy, summed, f, smoothing_iterations(len(v), len(proxy.vertices), p))
    progress(0.97, "log")
    progress(1.0, "done")
    return surface.scatter(final_log(full, p.log_floor))


# ---------------------------------------------------------------------------------------
# The straightforward implementation of the same equations (tests and benchmark)


def _reference_spectral_saliency(vertices, faces, p: Params, min_length: float):
    """Eq. 1–9 with full dense matrices and the full product of Eq. 9."""
    m = len(vertices)
    A = np.zeros((m, m))  # Eq. 2
    for tri in faces:
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            A[a, b] = A[b, a] = 1.0
    dist = np.linalg.norm(vertices[:, None, :] - vertices[None, :, :], axis=2)
    W_raw = np.where(A > 0, 1.0 / np.maximum(dist, min_length) ** 2, 0.0)  # Eq. 3
    d = W_raw.sum(axis=1)
    W = W_raw / d[:, None]  # rows sum to 1
    # Eq. 4 with its symmetric similar form D^{1/2} (I − W) D^{-1/2}.
    L_sym = np.diag(np.sqrt(d)) @ (np.eye(m) - W) @ np.diag(1.0 / np.sqrt(d))
    L_sym = 0.5 * (L_sym + L_sym.T)
    lam, B = np.linalg.eigh(L_sym)  # Eq. 5
    order = np.argsort(np.abs(lam), kind="stable")
    lam, B = np.abs(lam[order]), B[:, order]
    tol = _NULL_TOL["float64"]
    live = [f for f in range(m) if lam[f] > tol]
    Lg = {f: np.log(lam[f]) for f in live}  # Eq. 6
    half = p.average_taps // 2
    g = np.ones(m)
    for pos, f in enumerate(live):
        window = live[max(0, pos - half) : pos - half + p.average_taps]
        avg = sum(Lg[x] for x in window) / len(window)  # Eq. 7
        g[f] = np.exp(abs(Lg[f] - avg))  # Eq. 8, R = Diag{exp R(f)}
    start = 0
    for f in range(1, m + 1):  # degenerate clusters share their mean weight
        if f == m or lam[f] - lam[f - 1] > tol:
            g[start:f] = g[start:f].mean()
            start = f
    W9 = W if p.eq9_weights == "row_normalised" else W_raw
    S = B @ np.diag(g) @ B.T @ W9  # Eq. 9
    return S.sum(axis=1)


def _reference_smooth(points, sigma, radius_factor):
    dist = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    out = np.empty_like(points)
    for i in range(len(points)):
        s = sigma[i]
        hood = dist[i] <= radius_factor * s
        hood[i] = True
        w = np.exp(-dist[i, hood] ** 2 / (2 * s * s)) if s > 0 else np.ones(hood.sum())
        out[i] = (w[:, None] * points[hood]).sum(axis=0) / w.sum()
    return out


def _reference_proxy_saliency(vertices, faces, diagonal, p: Params):
    m = len(vertices)
    rings: list[set[int]] = [set() for _ in range(m)]
    for tri in faces:
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            rings[a].add(int(b))
            rings[b].add(int(a))
    edge_lengths = [np.linalg.norm(vertices[i] - vertices[j]) for i in range(m) for j in rings[i]]
    c = float(np.mean(edge_lengths))  # each edge twice: same mean
    k = np.array(
        [c * len(r) / sum(np.linalg.norm(vertices[i] - vertices[j]) for j in r) + 1 for i, r in
         enumerate(rings)]
    )  # Eq. 17
    eps = max(p.epsilon_fraction * diagonal, p.epsilon_min_edges * c)
    min_length = max(_MIN_EDGE * diagonal, p.min_edge_fraction * c)
    total = np.zeros(m)
    for s in p.scales:
        t = s * eps * eps
        fixed = _reference_smooth(vertices, np.full(m, np.sqrt(t)), p.radius_factor)
        dyn = _reference_smooth(vertices, np.sqrt(k * t), p.radius_factor)
        s_t = _reference_spectral_saliency(fixed, faces, p, min_length)
        s_kt = _reference_spectral_saliency(dyn, faces, p, min_length)
        total += np.abs(s_kt - s_t)  # Eq. 19
    return total


def _reference_compute(mesh: trimesh.Trimesh, p: Params):
    """Algorithm 1 written out plainly: dense matrices, loops, brute-force nearest point."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    proxy = simplified(v, f, p.proxy_vertices)
    summed = _reference_proxy_saliency(proxy.vertices, proxy.faces, 1.0, p)
    if proxy.identity:
        full = summed
    else:
        cv, pv = _canonical(v), proxy.vertices
        sq = (cv**2).sum(axis=1)[:, None] - 2 * cv @ pv.T + (pv**2).sum(axis=1)[None, :]
        full = summed[np.argmin(sq, axis=1)]  # brute-force nearest point
        adjacency = vertex_adjacency(f, len(v))  # sparse: a dense n × n would not fit
        degree = np.asarray(adjacency.sum(axis=1)).ravel()
        for _ in range(smoothing_iterations(len(v), len(proxy.vertices), p)):
            mean = adjacency @ full / degree
            full = full + 0.5 * (mean - full)
    top = full.max()
    if not top > 0:
        return np.zeros(len(v))
    s = np.log(full / top + p.log_floor)  # Algorithm 1: log
    return (s - s.min()) / (s.max() - s.min()) if s.max() > s.min() else np.zeros(len(v))


METHOD = register(
    Method(
        name="spectral",
        params=Params,
        compute=compute,
        title="Mesh saliency via spectral processing (Song, Liu, Martin, Rosin 2014)",
        reference=(
            "Song, Liu, Martin, Rosin. Mesh saliency via spectral processing. "
            "ACM TOG 33(1), 2014"
        ),
    )
)
