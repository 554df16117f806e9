"""Euclidean radius neighbourhoods and Gaussian-weighted averages of per-vertex fields.

Two evaluations of the same quantity (Lee et al. 2005, Sec. 3; Bulbul et al. 2010,
Eq. 4)::

    G(f, σ)(v) = Σ_{x ∈ N(v, ρσ)} f(x) exp(−‖x − v‖² / (2σ²)) / Σ_{x ∈ N(v, ρσ)} exp(...)

with ``N(v, d)`` the points closer than ``d`` to ``v`` and ρ = 2 in the papers:

- :func:`gaussian_weighted_averages` — exact: one k-d tree query at the largest radius,
  reused for every σ, processed in memory-bounded chunks of centres.
- :func:`gaussian_weighted_averages_grid` — fast approximation: splat onto a voxel grid
  of spacing ∝ σ, convolve with the ball-truncated Gaussian by FFT, interpolate back.
  Its cost is O(n) plus a grid term that depends on σ relative to the bounding box,
  not on the number of points.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np
import scipy.fft
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

ProgressFn = Callable[[float, str], None]


def _noop(fraction: float, stage: str) -> None:
    pass


def _as_points(points: ArrayLike, name: str) -> NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {p.shape}")
    return p


def _as_field(field: ArrayLike, n: int) -> tuple[NDArray[np.float64], bool]:
    f = np.asarray(field, dtype=np.float64)
    if f.shape[:1] != (n,) or f.ndim > 2:
        raise ValueError(f"field must have shape ({n},) or ({n}, c), got {f.shape}")
    return (f[:, None], True) if f.ndim == 1 else (f, False)


def _as_sigmas(sigmas: ArrayLike) -> NDArray[np.float64]:
    s = np.atleast_1d(np.asarray(sigmas, dtype=np.float64))
    if s.ndim != 1 or s.size == 0 or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"sigmas must be a non-empty list of positive numbers, got {sigmas!r}")
    return s


def radius_pairs(
    points: ArrayLike,
    radius: float,
    centres: ArrayLike | None = None,
    max_pairs: int = 4_000_000,
) -> Iterator[tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]]:
    """All (centre, point) pairs closer than ``radius``, in memory-bounded chunks.

    Parameters
    ----------
    points : (n, 3) array_like of float
        Source points (the members of the neighbourhoods).
    radius : float
        Neighbourhood radius d of N(v, d); pairs with distance < d are returned
        (the boundary distance itself is measure-zero).
    centres : (q, 3) array_like of float, optional
        Neighbourhood centres; defaults to ``points``.
    max_pairs : int, optional
        Approximate upper bound on the pairs held at once.

    Yields
    ------
    centre_index : ndarray of intp
        Index into ``centres``.
    point_index : ndarray of intp
        Index into ``points``.
    distance : ndarray of float64
        Euclidean distance of the pair.

    Notes
    -----
    Centres are visited in the leaf order of a k-d tree built on them, so every chunk
    is spatially compact and its tree-vs-tree search touches few nodes; the chunk
    sizes come from exact neighbour counts, so memory stays near ``max_pairs``
    triples whatever the density. Each centre appears in exactly one chunk.
    """
    for ci, pj, d, _ in _pair_chunks(points, radius, centres, max_pairs):
        yield ci, pj, d


def _pair_chunks(points, radius, centres, max_pairs):
    src = _as_points(points, "points")
    ctr = src if centres is None else _as_points(centres, "centres")
    if len(ctr) == 0 or len(src) == 0:
        return
    src_tree = cKDTree(src)
    order = cKDTree(ctr).indices
    counts = src_tree.query_ball_point(ctr[order], radius, return_length=True)
    cum = np.cumsum(counts)
    cuts = np.searchsorted(cum, np.arange(max_pairs, int(cum[-1]), max_pairs), side="right")
    bounds = np.unique(np.concatenate([[0], cuts, [len(order)]]))
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        chunk = order[a:b]
        res = cKDTree(ctr[chunk]).sparse_distance_matrix(src_tree, radius, output_type="ndarray")
        # sparse_distance_matrix uses <= radius; N(v, d) is an open ball.
        keep = res["v"] < radius
        yield (
            chunk[res["i"][keep]],
            res["j"][keep].astype(np.intp),
            res["v"][keep],
            b / len(order),
        )


def gaussian_weighted_averages(
    points: ArrayLike,
    field: ArrayLike,
    sigmas: ArrayLike,
    radius_factor: float = 2.0,
    centres: ArrayLike | None = None,
    *,
    max_pairs: int = 4_000_000,
    progress: ProgressFn | None = None,
) -> NDArray[np.float64]:
    """Exact Gaussian-weighted averages G(f, σ) of a field at many σ at once.

    Parameters
    ----------
    points : (n, 3) array_like of float
        Positions carrying the field (mesh vertices).
    field : (n,) or (n, c) array_like of float
        Per-point values; several channels share the neighbour search.
    sigmas : sequence of float
        Gaussian standard deviations, in the units of ``points``.
    radius_factor : float, optional
        ρ: the neighbourhood of scale σ is N(v, ρσ). Lee et al. use 2.
    centres : (q, 3) array_like of float, optional
        Where to evaluate; defaults to ``points``.
    max_pairs : int, optional
        Memory bound of the neighbour search (see :func:`radius_pairs`).
    progress : callable, optional
        ``progress(fraction, stage)``.

    Returns
    -------
    ndarray of float64, shape (s, q) or (s, q, c)
        ``G(f, σ_k)`` at every centre. A centre with no point within ρσ (possible only
        when ``centres`` are not the points) gets NaN.

    References
    ----------
    .. [1] Lee, Varshney, Jacobs. Mesh Saliency. SIGGRAPH 2005, Sec. 3 (G(C, σ) over
       N(v, 2σ)).
    .. [2] Bulbul et al. APGV 2010, Sec. 3.2, Eq. 4.

    Notes
    -----
    One k-d tree query at the largest radius ``ρ max(σ)``; every smaller σ reuses those
    pairs with a distance mask, so the search is paid once. The cost is proportional
    to the number of pairs at the largest radius, which grows as n² for a fixed radius
    relative to the object: use :func:`gaussian_weighted_averages_grid` for big inputs.
    """
    src = _as_points(points, "points")
    f, squeeze = _as_field(field, len(src))
    s = _as_sigmas(sigmas)
    ctr = src if centres is None else _as_points(centres, "centres")
    report = progress or _noop
    q, c = len(ctr), f.shape[1]
    num = np.zeros((len(s), q, c))
    den = np.zeros((len(s), q))
    radii = radius_factor * s
    r_max = float(radii.max())
    for ci, pj, d, frac in _pair_chunks(src, r_max, None if centres is None else ctr, max_pairs):
        d2 = d * d
        for k in range(len(s)):
            m = d < radii[k]
            ik, w = ci[m], np.exp(d2[m] * (-0.5 / s[k] ** 2))
            den[k] += np.bincount(ik, weights=w, minlength=q)
            fj = f[pj[m]]
            for ch in range(c):
                num[k, :, ch] += np.bincount(ik, weights=w * fj[:, ch], minlength=q)
        report(frac, "gaussian averages")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den[:, :, None]
    return out[:, :, 0] if squeeze else out


def _grid_frame(
    lo: NDArray[np.float64], hi: NDArray[np.float64], h: float
) -> tuple[NDArray[np.float64], tuple[int, int, int]]:
    # Nodes at centre + h * k, symmetric about the box centre, so a mirror-symmetric
    # input gives a mirror-symmetric grid (and output).
    centre = 0.5 * (lo + hi)
    half = np.ceil(0.5 * (hi - lo) / h).astype(np.int64) + 1
    origin = centre - h * half
    shape = tuple(int(x) for x in 2 * half + 1)
    return origin, shape  # type: ignore[return-value]


def _trilinear(
    p: NDArray[np.float64], origin: NDArray[np.float64], h: float, shape: tuple[int, int, int]
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Linear node indices (q, 8) and weights (q, 8) of trilinear interpolation."""
    t = (p - origin) / h
    i0 = np.clip(np.floor(t).astype(np.int64), 0, np.array(shape) - 2)
    fr = t - i0
    idx = np.empty((len(p), 8), dtype=np.int64)
    wts = np.empty((len(p), 8))
    sy, sz = shape[1] * shape[2], shape[2]
    for corner in range(8):
        bx, by, bz = (corner >> 2) & 1, (corner >> 1) & 1, corner & 1
        idx[:, corner] = (i0[:, 0] + bx) * sy + (i0[:, 1] + by) * sz + (i0[:, 2] + bz)
        wts[:, corner] = (
            (fr[:, 0] if bx else 1 - fr[:, 0])
            * (fr[:, 1] if by else 1 - fr[:, 1])
            * (fr[:, 2] if bz else 1 - fr[:, 2])
        )
    return idx, wts


def grid_nodes(points: ArrayLike, sigma: float, cell: float = 0.5) -> int:
    """Number of nodes of the grid :func:`gaussian_weighted_averages_grid` uses for σ."""
    p = _as_points(points, "points")
    if len(p) == 0:
        return 0
    _, shape = _grid_frame(p.min(axis=0), p.max(axis=0), cell * sigma)
    return int(np.prod(shape, dtype=np.int64))


def _even_kernel_rfftn(
    kern: NDArray[np.float64], fft_shape: tuple[int, ...]
) -> NDArray[np.float64]:
    """``rfftn`` of a small kernel centred at index 0 and even along every axis.

    Evenness makes the transform real and separable into cosine sums, computed as
    three small matrix products instead of an FFT of a zero-padded full-size grid.
    """
    rc = kern.shape[0] // 2
    offsets = np.arange(-rc, rc + 1)
    lengths = list(fft_shape)
    n_freq = [lengths[0], lengths[1], lengths[2] // 2 + 1]
    cos = [
        np.cos(2 * np.pi * np.outer(np.arange(n_freq[d]), offsets) / lengths[d]) for d in range(3)
    ]
    t = np.tensordot(kern, cos[2], axes=([2], [1]))  # (a, b, k3)
    t = np.tensordot(cos[1], t, axes=([1], [1]))  # (k2, a, k3)
    return np.tensordot(cos[0], t, axes=([1], [1]))  # (k1, k2, k3)


def _convolve_and_sample(
    weights: NDArray[np.float64],
    flat: NDArray[np.int64],
    shape: tuple[int, int, int],
    fft_shape: tuple[int, ...],
    kern_hat: NDArray[np.float64],
    ctr_idx: NDArray[np.int64],
    ctr_wts: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Splat ``weights`` at node ``flat``, convolve by FFT, interpolate at the centres."""
    size = shape[0] * shape[1] * shape[2]
    grid = np.bincount(flat, weights=weights.ravel(), minlength=size).reshape(shape)
    spec = scipy.fft.rfftn(grid, s=fft_shape, workers=-1)
    del grid
    spec *= kern_hat
    conv = scipy.fft.irfftn(spec, s=fft_shape, workers=-1)
    del spec
    conv = np.ascontiguousarray(conv[: shape[0], : shape[1], : shape[2]]).ravel()
    return (conv[ctr_idx] * ctr_wts).sum(axis=1)


def gaussian_weighted_averages_grid(
    points: ArrayLike,
    field: ArrayLike,
    sigmas: ArrayLike,
    radius_factor: float = 2.0,
    centres: ArrayLike | None = None,
    *,
    cell: float = 0.5,
    max_nodes: int = 16_000_000,
    progress: ProgressFn | None = None,
) -> NDArray[np.float64]:
    """Fast approximation of :func:`gaussian_weighted_averages` on voxel grids.

    Parameters
    ----------
    points, field, sigmas, radius_factor, centres, progress
        As in :func:`gaussian_weighted_averages`.
    cell : float, optional
        Grid spacing in units of σ (``h = cell · σ``); smaller is more accurate and
        costs ``cell⁻³`` in grid size.
    max_nodes : int, optional
        Largest grid allowed (each node costs about 50 bytes at the peak); see
        :func:`grid_nodes`.

    Returns
    -------
    ndarray of float64, shape (s, q) or (s, q, c)

    Raises
    ------
    ValueError
        When a grid would exceed ``max_nodes`` (σ tiny relative to the bounding box;
        the exact path is cheap there).

    References
    ----------
    .. [1] Lee, Varshney, Jacobs. Mesh Saliency. SIGGRAPH 2005, Sec. 3.
    .. [2] Bulbul et al. APGV 2010, Sec. 3.2, Eq. 4.

    Notes
    -----
    For each σ the points' field and their count are splatted (trilinear,
    "cloud-in-cell") onto a grid of spacing ``h = cell·σ`` centred on the bounding
    box, both grids are convolved (FFT, linear not circular) with the Gaussian
    truncated to the same ball ``‖·‖ < ρσ`` as the exact definition, and numerator
    and denominator are interpolated trilinearly at the centres before dividing.
    This is the exact definition with every point's position blurred over a cell:
    splatting and interpolation each add variance ``h²/6`` per axis, which is
    compensated by using ``σ'² = σ² − h²/3`` inside the kernel; the ball boundary is
    softened over about one cell. Points are weighted by count, as in the paper
    (denser regions weigh more), not by area. The error is a smooth function of
    ``h/σ``, independent of the mesh resolution; the grid has about
    ``(box side / h)³`` nodes, i.e. fixed for σ given as a fraction of the diagonal.
    """
    src = _as_points(points, "points")
    f, squeeze = _as_field(field, len(src))
    s = _as_sigmas(sigmas)
    ctr = src if centres is None else _as_points(centres, "centres")
    if not 0.0 < cell <= 1.0:
        raise ValueError(f"cell must be in (0, 1], got {cell}")
    report = progress or _noop
    both = src if centres is None else np.vstack([src, ctr])
    lo, hi = both.min(axis=0), both.max(axis=0)
    biggest = grid_nodes(both, float(s.min()), cell)
    if biggest > max_nodes:
        raise ValueError(
            f"σ = {s.min():.3g} needs a grid of {biggest:,} nodes (max_nodes = {max_nodes:,}); "
            "use the exact path for scales this small relative to the bounding box"
        )
    c = f.shape[1]
    out = np.empty((len(s), len(ctr), c))
    # Big grids first for progress; cost ∝ σ⁻³.
    work = (1.0 / s) ** 3
    done = 0.0
    for k in np.argsort(s):
        sigma = float(s[k])
        h = cell * sigma
        origin, shape = _grid_frame(lo, hi, h)
        r = radius_factor * sigma
        rc = int(math.floor(r / h))
        g = np.arange(-rc, rc + 1) * h
        d2 = g[:, None, None] ** 2 + g[None, :, None] ** 2 + g[None, None, :] ** 2
        s2 = max(sigma**2 - h**2 / 3.0, 0.25 * sigma**2)
        kern = np.where(d2 < r * r, np.exp(-0.5 * d2 / s2), 0.0)
        # Circular convolution of length L ≥ n + rc never wraps data onto data (the
        # kernel's support is [−rc, rc]), so pad only that much; the kernel sits with
        # its centre at index 0. One channel at a time keeps memory at a few grids.
        fft_shape = tuple(scipy.fft.next_fast_len(n + rc, real=True) for n in shape)
        kern_hat = _even_kernel_rfftn(kern, fft_shape)
        src_idx, src_wts = _trilinear(src, origin, h, shape)
        ctr_idx, ctr_wts = (
            (src_idx, src_wts) if centres is None else _trilinear(ctr, origin, h, shape)
        )
        flat = src_idx.ravel()

        grid_args = (flat, shape, fft_shape, kern_hat, ctr_idx, ctr_wts)
        den = _convolve_and_sample(src_wts, *grid_args)
        # FFT round-off leaves ~1e-16·max in empty space; a real denominator is at
        # least exp(-ρ²/2)·(one point's splat), many orders larger.
        floor = 1e-9 * float(kern.max())
        for ch in range(c):
            num = _convolve_and_sample(src_wts * f[:, ch : ch + 1], *grid_args)
            with np.errstate(invalid="ignore", divide="ignore"):
                out[k, :, ch] = np.where(den > floor, num / den, np.nan)
        done += work[k]
        report(done / work.sum(), f"gaussian averages σ={sigma:.3g}")
    return out[:, :, 0] if squeeze else out
