"""Normalisation of per-vertex maps: Itti's non-linear normalisation and min–max."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray


def minmax_normalise(values: ArrayLike, upper: float = 1.0) -> NDArray[np.float64]:
    """Affinely map a map onto ``[0, upper]``.

    Parameters
    ----------
    values : (n,) array_like of float
    upper : float, optional
        The value the maximum maps to.

    Returns
    -------
    (n,) ndarray of float64
        ``upper * (x − min) / (max − min)``; all zeros when the map is constant (or
        empty), so a map that carries no contrast contributes nothing and never NaN.

    Raises
    ------
    ValueError
        If ``values`` contains NaN or infinity.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        return x.copy()
    if not np.all(np.isfinite(x)):
        raise ValueError("cannot normalise a map containing NaN or infinite values")
    lo, hi = float(x.min()), float(x.max())
    span = hi - lo
    # A span at rounding level of the values' magnitude is a constant map.
    if span <= 8 * np.finfo(np.float64).eps * max(abs(lo), abs(hi)) or span == 0.0:
        return np.zeros_like(x)
    # Divide first: (hi − lo) / span is exactly 1, so the maximum maps exactly to upper.
    return np.clip((x - lo) / span, 0.0, 1.0) * upper


def local_maxima(
    values: ArrayLike, adjacency: sp.csr_matrix, threshold: float | None = None
) -> NDArray[np.bool_]:
    """Vertices whose value is not below any 1-ring neighbour's.

    Parameters
    ----------
    values : (n,) array_like of float
    adjacency : scipy.sparse.csr_matrix, shape (n, n)
        Vertex adjacency (:func:`workers.geometry.vertex_adjacency`).
    threshold : float, optional
        Only values ``≥ threshold`` can be maxima; by default any value above the
        map's minimum.

    Returns
    -------
    (n,) ndarray of bool

    Notes
    -----
    Ties count (``≥``) so that a peak spread over two equal vertices is still a peak;
    vertices at the global minimum and vertices without neighbours are never maxima.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    a = adjacency.tocsr()
    n = len(x)
    if a.shape != (n, n):
        raise ValueError(f"adjacency has shape {a.shape}, expected ({n}, {n})")
    deg = np.diff(a.indptr)
    has = deg > 0
    nbr_max = np.full(n, -np.inf)
    if a.nnz:
        # reduceat over the non-empty rows only: empty segments would return garbage.
        starts = a.indptr[:-1][has]
        nbr_max[has] = np.maximum.reduceat(x[a.indices], starts)
    if n == 0:
        return np.zeros(0, dtype=bool)
    above = x > x.min() if threshold is None else (x >= threshold) & (x > x.min())
    return has & (x >= nbr_max) & above


def itti_normalise(
    values: ArrayLike, adjacency: sp.csr_matrix, upper: float = 1.0, threshold: float = 0.1
) -> NDArray[np.float64]:
    """Itti's non-linear normalisation operator on a mesh.

    Parameters
    ----------
    values : (n,) array_like of float
        A feature map (e.g. one centre-surround difference map).
    adjacency : scipy.sparse.csr_matrix, shape (n, n)
        Vertex adjacency defining the 1-ring used to find local maxima.
    upper : float, optional
        M, the fixed range the map is first mapped to.
    threshold : float, optional
        Local maxima below ``threshold · M`` are ignored (default 0.1, as in Itti's
        implementation); 0 takes every local maximum, as Lee's text reads.

    Returns
    -------
    (n,) ndarray of float64
        ``N(x) = x' (M − m̄)²`` with ``x'`` the map min–max normalised to ``[0, M]`` and
        ``m̄`` the mean of the local maxima of ``x'`` excluding the global maximum (0
        when there is no other local maximum). A constant map gives zeros.

    References
    ----------
    .. [1] Itti, Koch, Niebur. A model of saliency-based visual attention for rapid
       scene analysis. IEEE PAMI 20(11), 1998, Sec. II (operator N(.)).
    .. [2] Lee, Varshney, Jacobs. Mesh Saliency. SIGGRAPH 2005, Sec. 3 (suppression
       operator on the mesh, m̄ over local maxima excluding the global maximum).
    .. [3] Bulbul et al. APGV 2010, Sec. 3.3 (restates it, factor |M − a|²).
    .. [4] iLab Neuromorphic Vision C++ Toolkit, ``Image/fancynorm.C``,
       ``maxNormalizeStd``: local maxima counted only at ``≥ min + (max − min)/10``.

    Notes
    -----
    A map with one outstanding peak keeps a factor ≈ M², one with many comparable
    peaks is suppressed towards 0. Exactly one vertex (the first index attaining the
    maximum) is excluded as "the global maximum", so a map with several equal top
    peaks is suppressed rather than promoted. Local maxima are taken over the 1-ring
    with ties allowed (see :func:`local_maxima`). The papers' text averages *all*
    other local maxima; on a mesh every ripple of round-off or tessellation is one,
    and hundreds of near-zero maxima drag m̄ to 0 so that nothing is suppressed.
    Itti's own implementation [4] ignores maxima below a tenth of the range; so do
    we by default (``threshold=0`` is the literal reading). Because the result
    scales as M³, the choice of M does not change relative weights.
    """
    x = minmax_normalise(values, upper)
    if not x.any():
        return x
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold must be in [0, 1), got {threshold}")
    peaks = local_maxima(x, adjacency, threshold * upper if threshold > 0 else None)
    peaks[int(np.argmax(x))] = False
    m_bar = float(x[peaks].mean()) if peaks.any() else 0.0
    return x * (upper - m_bar) ** 2
