"""Perceptually uniform colour maps, derived here in OKLab (no published LUTs).

Each map is a path through OKLab given by a few (lightness, chroma, hue)
control points with strictly increasing lightness. The path is sampled densely
(chroma and hue interpolated with a monotone cubic in lightness), pulled into
the sRGB gamut by lowering chroma at constant lightness and hue, and then
resampled so that consecutive entries of the 256-entry table are equally far
apart (equal ΔE_OK steps). Lightness therefore rises monotonically and every
step of the map is an equally visible change.

The derived OKLab tables ship with the package (:data:`TABLES_FILE`), so a
job's process reads them instead of deriving them; a test keeps the two equal.

Lightness here is Ottosson's toe-corrected OKLab lightness ``Lr`` (his
"okhsv/okhsl" post), both for the control points and for measuring ΔE. Plain
OKLab ``L`` has no linear toe and stretches the near-black range: equal ``L``
steps from black collapse into the same 8-bit sRGB code (a ``gray`` map built
on ``L`` repeats black for its first entries). ``Lr`` tracks CIELAB ``L*``
there, and ΔE below means Euclidean distance in (Lr, a, b).

Maps:

``heat``
    The default for saliency: dark blue through teal and green to yellow.
``ember``
    Dark violet through red and orange to pale yellow (a magma-like map).
``gray``
    Black to white (OKLab lightness 0 to 1, zero chroma).

References
----------
B. Ottosson, "A perceptual color space for image processing" (OKLab), 2020,
https://bottosson.github.io/posts/oklab/ (the matrices below).
B. Ottosson, "Two new color spaces for color picking - Okhsv and Okhsl", 2021,
https://bottosson.github.io/posts/colorpicker/ (the lightness toe ``Lr``).
IEC 61966-2-1:1999, sRGB transfer function.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np

#: Entries in every colour table.
LUT_SIZE = 256

#: Name of the map used when none is asked for.
DEFAULT = "heat"

# (toe-corrected lightness Lr, chroma, hue in degrees) control points; Lr must
# rise. Hues are unwrapped (may exceed 360) so interpolation takes the intended
# way round the hue circle. Chroma is kept a little inside the sRGB gamut:
# the gamut clip below is a safety net, and where it bites hard it makes a
# corner in the path, which shortens the chord between table entries there.
_CONTROL: dict[str, list[tuple[float, float, float]]] = {
    "heat": [
        (0.16, 0.09, 285.0),
        (0.34, 0.10, 255.0),
        (0.52, 0.09, 205.0),
        (0.70, 0.14, 150.0),
        (0.84, 0.16, 125.0),
        (0.95, 0.15, 106.0),
    ],
    "ember": [
        (0.06, 0.04, 295.0),
        (0.24, 0.13, 315.0),
        (0.44, 0.19, 355.0),
        (0.62, 0.18, 395.0),
        (0.78, 0.13, 420.0),
        (0.96, 0.07, 460.0),
    ],
    "gray": [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)],
}

# Ottosson's lightness toe (colorpicker post, section "Intermission - a new
# lightness estimate for Oklab").
_K1 = 0.206
_K2 = 0.03
_K3 = (1.0 + _K1) / (1.0 + _K2)

# linear sRGB -> LMS and LMS' (cube roots) -> OKLab, from Ottosson (2020).
_M1 = np.array(
    [
        [0.4122214708, 0.5363325363, 0.0514459929],
        [0.2119034982, 0.6806995451, 0.1073969566],
        [0.0883024619, 0.2817188376, 0.6299787005],
    ]
)
_M2 = np.array(
    [
        [0.2104542553, 0.7936177850, -0.0040720468],
        [1.9779984951, -2.4285922050, 0.4505937099],
        [0.0259040371, 0.7827717662, -0.8086757660],
    ]
)
# Inverting the forward matrices (instead of using the rounded published
# inverses) keeps the round trip exact to float precision.
_M1_INV = np.linalg.inv(_M1)
_M2_INV = np.linalg.inv(_M2)


def names() -> list[str]:
    """The colour map names, default first."""
    return [DEFAULT, *sorted(n for n in _CONTROL if n != DEFAULT)]


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """Decode sRGB to linear RGB (IEC 61966-2-1).

    Parameters
    ----------
    rgb : array_like
        sRGB values: uint8 (0-255) or float in [0, 1].

    Returns
    -------
    numpy.ndarray of float64
        Linear RGB in [0, 1], same shape.
    """
    c = np.asarray(rgb)
    c = c / 255.0 if c.dtype == np.uint8 else c.astype(np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """Encode linear RGB in [0, 1] as float sRGB in [0, 1] (IEC 61966-2-1)."""
    c = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def linear_to_oklab(linear: np.ndarray) -> np.ndarray:
    """Convert linear sRGB ``(..., 3)`` to OKLab ``(..., 3)`` (L, a, b)."""
    lms = np.asarray(linear, dtype=np.float64) @ _M1.T
    return np.cbrt(lms) @ _M2.T


def oklab_to_linear(lab: np.ndarray) -> np.ndarray:
    """Convert OKLab ``(..., 3)`` to linear sRGB ``(..., 3)`` (not clipped)."""
    lms_ = np.asarray(lab, dtype=np.float64) @ _M2_INV.T
    return (lms_**3) @ _M1_INV.T


def toe(lightness: np.ndarray) -> np.ndarray:
    """OKLab lightness ``L`` to toe-corrected lightness ``Lr`` (0 -> 0, 1 -> 1)."""
    x = np.asarray(lightness, dtype=np.float64)
    y = _K3 * x - _K1
    return 0.5 * (y + np.sqrt(y * y + 4.0 * _K2 * _K3 * x))


def toe_inv(lightness_r: np.ndarray) -> np.ndarray:
    """Toe-corrected lightness ``Lr`` back to OKLab lightness ``L``."""
    x = np.asarray(lightness_r, dtype=np.float64)
    return (x * x + _K1 * x) / (_K3 * (x + _K2))


def oklab_to_oklrab(lab: np.ndarray) -> np.ndarray:
    """Replace OKLab ``L`` by ``Lr``: the space in which ΔE steps are measured."""
    out = np.array(lab, dtype=np.float64)
    out[..., 0] = toe(out[..., 0])
    return out


def lut_oklab(name: str) -> np.ndarray:
    """The map's ``(LUT_SIZE, 3)`` table in OKLab, before conversion to sRGB."""
    return _tables(_check(name))[0].copy()


def lut(name: str) -> np.ndarray:
    """The map's ``(LUT_SIZE, 3)`` table as float sRGB in [0, 1]."""
    return _tables(_check(name))[1].copy()


def apply(name: str, values01: np.ndarray) -> np.ndarray:
    """Colour values in [0, 1] with a map, as sRGB bytes.

    Parameters
    ----------
    name : str
        One of :func:`names`.
    values01 : array_like
        Values, clipped to [0, 1]; NaN is coloured as 0.

    Returns
    -------
    numpy.ndarray of uint8, shape ``values01.shape + (3,)``
        sRGB colours.
    """
    srgb = _tables(_check(name))[1]
    return np.round(srgb[_indices(values01)] * 255.0).astype(np.uint8)


def apply_linear(name: str, values01: np.ndarray) -> np.ndarray:
    """Like :func:`apply` but linear RGB float32 in [0, 1] (for glTF COLOR_0).

    Decoded from the float table, not from the rounded bytes, so dark colours
    keep their precision.
    """
    linear = _tables(_check(name))[2]
    return linear[_indices(values01)].astype(np.float32)


def _check(name: str) -> str:
    if name not in _CONTROL:
        raise ValueError(f"unknown colour map {name!r}; known maps: {', '.join(names())}")
    return name


def _indices(values01: np.ndarray) -> np.ndarray:
    v = np.nan_to_num(np.asarray(values01, dtype=np.float64), nan=0.0)
    return np.round(np.clip(v, 0.0, 1.0) * (LUT_SIZE - 1)).astype(np.intp)


#: The maps' OKLab tables as :func:`derive_oklab` makes them, shipped with the package
#: (``python -m workers.colormaps`` rewrites the file): deriving them imports
#: scipy.interpolate and bisects 8,193 chromas 40 times, which every job's process
#: paid on its first coloured export (the ``export`` stage of
#: ``benchmarks/results/job.md``). A test checks the file against the derivation.
TABLES_FILE = Path(__file__).with_name("colormap_tables.npz")


@cache
def _shipped() -> dict[str, np.ndarray]:
    try:
        with np.load(TABLES_FILE) as stored:
            return {name: stored[name] for name in stored.files}
    except OSError:  # not shipped (a source tree before the file was written)
        return {}


@cache
def _tables(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(OKLab, sRGB, linear) tables of a map, once per process: the shipped OKLab
    table (or :func:`derive_oklab` where the file lacks the map), converted."""
    lab = _shipped().get(name)
    lab = derive_oklab(name) if lab is None or lab.shape != (LUT_SIZE, 3) else lab.copy()
    # Chords between in-gamut dense samples can poke out by ~1e-6; clip.
    linear = np.clip(oklab_to_linear(lab), 0.0, 1.0)
    srgb = linear_to_srgb(linear)
    for table in (lab, srgb, linear):
        table.setflags(write=False)
    return lab, srgb, linear


def derive_oklab(name: str) -> np.ndarray:
    """The map's ``(LUT_SIZE, 3)`` OKLab table from its control points (module
    docstring): dense path, gamut clip, equal-ΔE resampling."""
    control = np.array(_CONTROL[_check(name)], dtype=np.float64)
    lightness_r = np.linspace(control[0, 0], control[-1, 0], 8193)
    if len(control) > 2:
        # Imported here: scipy.interpolate costs ~1 s of every process's start-up.
        from scipy.interpolate import PchipInterpolator

        chroma = PchipInterpolator(control[:, 0], control[:, 1])(lightness_r)
        hue = PchipInterpolator(control[:, 0], control[:, 2])(lightness_r)
    else:
        chroma = np.interp(lightness_r, control[:, 0], control[:, 1])
        hue = np.interp(lightness_r, control[:, 0], control[:, 2])
    h = np.radians(hue)
    chroma = _gamut_chroma(toe_inv(lightness_r), np.maximum(chroma, 0.0), h)
    dense = np.stack([lightness_r, chroma * np.cos(h), chroma * np.sin(h)], axis=1)

    # Resample to equal arc length in (Lr, a, b), i.e. equal ΔE between entries.
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    targets = np.linspace(0.0, arc[-1], LUT_SIZE)
    lab = np.stack([np.interp(targets, arc, dense[:, k]) for k in range(3)], axis=1)
    lab[:, 0] = toe_inv(lab[:, 0])
    return lab


def write_tables(path: Path = TABLES_FILE) -> None:
    """Write every map's derived OKLab table to ``path`` (:data:`TABLES_FILE`)."""
    np.savez(path, **{name: derive_oklab(name) for name in names()})


def _gamut_chroma(lightness: np.ndarray, chroma: np.ndarray, hue: np.ndarray) -> np.ndarray:
    """Largest chroma <= ``chroma`` at each (lightness, hue) that stays in sRGB.

    Bisection on a scale of the chroma; lowering chroma at fixed lightness
    and hue keeps the map's lightness curve and hue path, trading saturation.
    """

    def inside(scale: np.ndarray) -> np.ndarray:
        c = chroma * scale
        lab = np.stack([lightness, c * np.cos(hue), c * np.sin(hue)], axis=1)
        rgb = oklab_to_linear(lab)
        return np.all((rgb >= -1e-9) & (rgb <= 1 + 1e-9), axis=1)

    lo = np.zeros_like(chroma)
    hi = np.ones_like(chroma)
    ok = inside(hi)
    lo[ok] = 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        good = inside(mid) & ~ok
        lo = np.where(good, mid, lo)
        hi = np.where(good | ok, hi, mid)
    return chroma * lo


if __name__ == "__main__":
    write_tables()
    print(f"wrote {TABLES_FILE}")
