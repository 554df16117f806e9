"""Viewpoints on a sphere and orthographic cameras.

A viewpoint is an (azimuth, elevation) pair in degrees on a sphere around the
mesh's bounding sphere. With the world's up axis ``u`` and two horizontal axes
``e1, e2`` (a right-handed frame ``(e1, e2, u)``), the camera sits in the
direction

    p(az, el) = cos(el) cos(az) e1 + cos(el) sin(az) e2 + sin(el) u

and looks at the centre. Its up vector is the elevation tangent
``(-sin(el) cos(az)) e1 + (-sin(el) sin(az)) e2 + cos(el) u`` — the projection of the
world's up axis onto the image plane, as in Matlab's camera (000, Section 3.7:
"its upvector points towards the positive z direction"), and still defined at the
poles, where it is the limit from the azimuth's side. ``up="y"`` (the default;
glTF's convention, and that of most scanned models) uses ``(e1, e2, u) = (z, x,
y)``: azimuth 0, elevation 0 looks from +z towards −z with +x to the right.
``up="z"`` (Matlab's) uses ``(x, y, z)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

#: (e1, e2, u) per up axis; each is a right-handed frame.
_AXES = {
    "y": (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])),
    "z": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
}

#: Ray origins sit this many (normalised) radii from the centre, behind the image plane.
ORIGIN_DISTANCE = 4.0


def up_axes(up: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frame ``(e1, e2, u)`` of an up axis name (``"y"`` or ``"z"``)."""
    try:
        return _AXES[up]
    except KeyError:
        raise ValueError(f"unknown up axis {up!r}; use 'y' or 'z'") from None


def view_basis(
    azimuth: float, elevation: float, up: str = "y"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors ``(position, right, up)`` of a viewpoint.

    ``position`` points from the centre to the camera (the view direction is its
    negative), ``right`` and ``up`` span the image plane; ``(right, up, position)``
    is right-handed.
    """
    e1, e2, u = up_axes(up)
    az, el = np.radians(azimuth), np.radians(elevation)
    pos = np.cos(el) * np.cos(az) * e1 + np.cos(el) * np.sin(az) * e2 + np.sin(el) * u
    upv = -np.sin(el) * np.cos(az) * e1 - np.sin(el) * np.sin(az) * e2 + np.cos(el) * u
    right = np.cross(upv, pos)
    return pos, right / np.linalg.norm(right), upv / np.linalg.norm(upv)


@dataclass(frozen=True)
class Frame:
    """The sphere the cameras frame: centre and radius in mesh units.

    Renders of two meshes (an original and its LOD) are comparable pixel for pixel
    only when they share one frame: pass the original's frame to the LOD's renderer.
    """

    centre: tuple[float, float, float]
    radius: float

    @classmethod
    def of(cls, vertices: np.ndarray, faces: np.ndarray | None = None) -> Frame:
        """Bounding-box centre and the largest distance from it to a used vertex."""
        v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        used = np.ones(0, dtype=bool)
        if faces is not None and len(faces):
            used = np.zeros(len(v), dtype=bool)  # (a mask: np.unique sorts, ~10x slower)
            used[np.asarray(faces).ravel()] = True
        lo, hi, count = used_bounds(v, used)
        if not count:
            raise ValueError("cannot frame a mesh without vertices")
        c = 0.5 * (lo + hi)
        r = float(np.sqrt(largest_square_distance(v, used, c)))
        return cls(tuple(float(x) for x in c), r if r > 0 else 1.0)


@nb.njit(cache=True, nogil=True)
def used_bounds(v, used):
    """Per-axis min and max of the rows of ``v`` (n, 3) where ``used`` is True (every
    row when ``used`` is empty), and how many rows that is; one pass, the values of
    ``v[used].min(axis=0)`` / ``.max(axis=0)`` in float64."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    count = 0
    every = used.shape[0] == 0
    for i in range(v.shape[0]):
        if not every and not used[i]:
            continue
        count += 1
        for k in range(3):
            x = np.float64(v[i, k])
            if x < lo[k]:
                lo[k] = x
            if x > hi[k]:
                hi[k] = x
    return lo, hi, count


@nb.njit(cache=True, nogil=True)
def largest_square_distance(v, used, c):
    """``max(((v[used] - c) ** 2).sum(axis=1))`` in float64 (every row when ``used``
    is empty; 0 for none), in one pass with the same arithmetic."""
    best = 0.0
    every = used.shape[0] == 0
    for i in range(v.shape[0]):
        if not every and not used[i]:
            continue
        dx = np.float64(v[i, 0]) - c[0]
        dy = np.float64(v[i, 1]) - c[1]
        dz = np.float64(v[i, 2]) - c[2]
        d = dx * dx + dy * dy + dz * dz
        if d > best:
            best = d
    return best


@dataclass(frozen=True)
class Camera:
    """An orthographic camera on a viewpoint of a :class:`Frame`.

    The image's shorter side spans the bounding sphere's diameter times
    ``1 + margin``; pixels are square, ``pixel_size`` mesh units wide. Pixel
    ``(row, col)`` has its centre at image-plane coordinates
    ``x = (col + 0.5 - width / 2) * pixel_size`` (along ``right``) and
    ``y = (height / 2 - row - 0.5) * pixel_size`` (along ``up``): row 0 is the top.
    """

    azimuth: float
    elevation: float
    width: int
    height: int
    frame: Frame
    up_axis: str = "y"
    margin: float = 0.05

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @property
    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(position, right, up)`` unit vectors (see :func:`view_basis`)."""
        return view_basis(self.azimuth, self.elevation, self.up_axis)

    @property
    def direction(self) -> np.ndarray:
        """The view direction (unit; from the camera towards the centre)."""
        return -self.basis[0]

    @property
    def pixel_size_normalised(self) -> float:
        return 2.0 * (1.0 + self.margin) / min(self.width, self.height)

    @property
    def pixel_size(self) -> float:
        """Width of one pixel in mesh units."""
        return self.pixel_size_normalised * self.frame.radius

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points to the image.

        Returns
        -------
        pixels : (k, 2) float ndarray
            ``(col, row)`` continuous pixel coordinates; integers are pixel centres,
            so ``np.rint(pixels).astype(int)`` is the pixel a point falls in.
        depth : (k,) float ndarray
            Distance in mesh units from the plane tangent to the bounding sphere on
            the camera's side (the convention of :attr:`Hits.depth`): compare with the
            depth image to test visibility.
        """
        pos, right, upv = self.basis
        q = np.asarray(points, dtype=np.float64) - np.asarray(self.frame.centre)
        q = q / self.frame.radius
        s = self.pixel_size_normalised
        col = (q @ right) / s + self.width / 2.0 - 0.5
        row = self.height / 2.0 - 0.5 - (q @ upv) / s
        depth = (1.0 - q @ pos) * self.frame.radius
        return np.stack([col, row], axis=1), depth

    def unproject(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """World points at continuous pixel coordinates ``(col, row)`` and depth."""
        pos, right, upv = self.basis
        px = np.asarray(pixels, dtype=np.float64)
        s = self.pixel_size_normalised
        x = (px[:, 0] + 0.5 - self.width / 2.0) * s
        y = (self.height / 2.0 - 0.5 - px[:, 1]) * s
        z = 1.0 - np.asarray(depth, dtype=np.float64) / self.frame.radius
        q = x[:, None] * right + y[:, None] * upv + z[:, None] * pos
        return q * self.frame.radius + np.asarray(self.frame.centre)

    def rays(self, rows: slice | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and directions (float32, normalised frame coordinates:
        ``(p - centre) / radius``) for the pixels of ``rows``, row-major."""
        pos, right, upv = self.basis
        rows = rows or slice(0, self.height)
        s = self.pixel_size_normalised
        r = np.arange(self.height, dtype=np.float64)[rows]
        ys = (self.height / 2.0 - r - 0.5) * s
        xs = (np.arange(self.width, dtype=np.float64) + 0.5 - self.width / 2.0) * s
        base = (ORIGIN_DISTANCE * pos).astype(np.float32)
        origins = (
            base[None, None, :]
            + (ys[:, None, None] * upv).astype(np.float32)
            + (xs[None, :, None] * right).astype(np.float32)
        ).reshape(-1, 3)
        directions = np.broadcast_to((-pos).astype(np.float32), origins.shape)
        return np.ascontiguousarray(origins), np.ascontiguousarray(directions)


# ------------------------------------------------------------------ viewpoint sets
#: Elevations of the rings of the visual-attention layout, in set order.
_RING_ELEVATIONS = (0.0, 30.0, -30.0, 60.0, -60.0)


@dataclass(frozen=True)
class ViewSets:
    """Viewpoints and the sets they form.

    ``viewpoints`` is a ``(k, 2)`` array of (azimuth, elevation) in degrees;
    ``sets`` a ``(m, 4)`` integer array of indices into it.
    """

    viewpoints: np.ndarray
    sets: np.ndarray


def attention_views() -> ViewSets:
    """The visual-attention paper's 62 viewpoints in 18 sets of 4 (000, Section 3.5).

    Returns
    -------
    ViewSets
        ``viewpoints`` (62, 2): indices 0–59 are a 30° grid, elevation-major over
        elevations −60°, −30°, 0°, 30°, 60° and azimuths 0°, 30°, …, 330°
        (index ``12 * ring + az / 30`` with ring 0 at −60°); 60 is the top
        (azimuth 0, elevation 90), 61 the bottom (azimuth 0, elevation −90).
        ``sets`` (18, 4), each set in the order the camera turns:

        - sets 0–14, the *ring* sets: for each elevation in the order 0°, 30°,
          −30°, 60°, −60° and each phase φ ∈ {0°, 30°, 60°}, the four azimuths
          φ, φ + 90°, φ + 180°, φ + 270° — the camera turned by 90° steps around the
          vertical axis (set 0 is front, right, back, left at the horizon);
        - sets 15–17, the *meridian* sets: for μ ∈ {0°, 60°, 120°} the great circle
          through the poles, (μ, 0°), top, (μ + 180°, 0°), bottom.

    Notes
    -----
    The paper gives only counts: 62 viewpoints, 18 sets "each containing 4
    perpendicular viewpoints", "10 viewpoints are shared between multiple sets
    leading to 62 distinct viewpoints", four views "cover the entire surface of the
    object", extra views lie at 45° "between the initial view point and the next",
    and a Matlab camera moved by azimuth and elevation only (Fig. 6a, which shows
    the layout, is not in the text). This layout is our reconstruction and meets
    every count exactly: the 30° grid on five elevation rings (60 viewpoints, 15
    ring sets) plus the two poles; the 3 meridian sets repeat 6 horizon viewpoints
    and use the top and bottom 3 times each, so 18 × 4 = 72 set members name
    62 distinct viewpoints, 10 members being repeats. "Perpendicular" is read as
    the camera turned by 90° between views (azimuth steps on a ring; 90° steps
    along a great circle on a meridian), which for the horizon ring and the
    meridians makes the view directions pairwise perpendicular or opposite. The
    pole views of the meridian sets all use azimuth 0, so their in-plane rotation
    is the same whichever meridian they belong to.
    """
    grid = np.array(
        [(az, el) for el in (-60.0, -30.0, 0.0, 30.0, 60.0) for az in range(0, 360, 30)],
        dtype=np.float64,
    )
    viewpoints = np.vstack([grid, [[0.0, 90.0], [0.0, -90.0]]])
    top, bottom = 60, 61

    def index(az: float, el: float) -> int:
        ring = (-60.0, -30.0, 0.0, 30.0, 60.0).index(el)
        return 12 * ring + int(round(az % 360.0)) // 30

    sets = [
        [index(phase + 90.0 * k, el) for k in range(4)]
        for el in _RING_ELEVATIONS
        for phase in (0.0, 30.0, 60.0)
    ]
    sets += [[index(mu, 0.0), top, index(mu + 180.0, 0.0), bottom] for mu in (0.0, 60.0, 120.0)]
    return ViewSets(viewpoints=viewpoints, sets=np.asarray(sets, dtype=np.int64))


def sphere_views(n: int = 100) -> np.ndarray:
    """``n`` viewpoints spread uniformly over the sphere (a Fibonacci lattice).

    Returns a ``(n, 2)`` array of (azimuth in [0, 360), elevation in (−90, 90))
    degrees: elevations ``asin(1 − (2i + 1) / n)`` (equal-area bands) and azimuths
    stepping by the golden angle.

    References
    ----------
    .. [1] Á. González, "Measurement of areas on a sphere using Fibonacci and
       latitude–longitude lattices", Mathematical Geosciences 42, 2010.
    """
    if n < 1:
        raise ValueError("need at least one viewpoint")
    i = np.arange(n, dtype=np.float64)
    el = np.degrees(np.arcsin(1.0 - (2.0 * i + 1.0) / n))
    az = np.mod(i * (180.0 * (3.0 - np.sqrt(5.0))), 360.0)
    return np.stack([az, el], axis=1)
