"""Colour maps: monotonic lightness, equal perceptual steps, sRGB/linear conversions."""

from __future__ import annotations

import numpy as np
import pytest

from workers import colormaps as cm


def test_names_default_first_and_at_least_three():
    names = cm.names()
    assert names[0] == cm.DEFAULT == "heat"
    assert {"heat", "ember", "gray"} <= set(names)


@pytest.mark.parametrize("name", cm.names())
def test_lightness_rises_strictly(name):
    lab = cm.lut_oklab(name)
    assert np.all(np.diff(lab[:, 0]) > 0)
    assert np.all(np.diff(cm.toe(lab[:, 0])) > 0)
    # Rounding to bytes moves lightness by up to ~1e-3 (a fraction of one code);
    # where hue, not lightness, carries a step that can undo a tiny rise, but
    # it never undoes more than rounding can.
    srgb8 = cm.apply(name, np.linspace(0, 1, cm.LUT_SIZE))
    lightness8 = cm.linear_to_oklab(cm.srgb_to_linear(srgb8))[:, 0]
    assert np.all(np.diff(lightness8) > -1e-3)
    assert np.all(np.diff(lightness8[::8]) > 0)


@pytest.mark.parametrize("name", cm.names())
def test_perceptual_steps_are_equal(name):
    steps = np.linalg.norm(np.diff(cm.oklab_to_oklrab(cm.lut_oklab(name)), axis=0), axis=1)
    assert steps.max() / steps.min() < 1.01
    # The bytes keep the steps roughly equal (8-bit rounding adds noise).
    srgb8 = cm.apply(name, np.linspace(0, 1, cm.LUT_SIZE))
    lab8 = cm.oklab_to_oklrab(cm.linear_to_oklab(cm.srgb_to_linear(srgb8)))
    steps8 = np.linalg.norm(np.diff(lab8, axis=0), axis=1)
    assert abs(steps8.mean() / steps.mean() - 1) < 0.1
    assert np.percentile(steps8, 90) < 2 * steps.mean()


@pytest.mark.parametrize("name", cm.names())
def test_tables_are_inside_srgb(name):
    linear = cm.oklab_to_linear(cm.lut_oklab(name))
    assert linear.min() > -1e-4 and linear.max() < 1 + 1e-4


def test_heat_runs_dark_blue_to_yellow():
    dark, bright = cm.lut("heat")[[0, -1]]
    assert dark[2] > dark[0] and dark[2] > dark[1] and dark.max() < 0.4
    assert bright[0] > 0.9 and bright[1] > 0.9 and bright[2] < 0.6


def test_ember_runs_dark_to_bright_warm():
    dark, mid, bright = cm.lut("ember")[[0, 160, -1]]
    assert dark.max() < 0.15
    assert mid[0] > mid[2] and bright.min() > 0.7


def test_gray_is_neutral_black_to_white():
    srgb = cm.apply("gray", np.linspace(0, 1, 11))
    assert np.all(srgb[:, 0] == srgb[:, 1]) and np.all(srgb[:, 1] == srgb[:, 2])
    assert srgb[0].tolist() == [0, 0, 0] and srgb[-1].tolist() == [255, 255, 255]


def test_apply_shapes_clipping_and_nan():
    out = cm.apply("heat", np.array([[-1.0, 0.0], [np.nan, 2.0]]))
    assert out.shape == (2, 2, 3) and out.dtype == np.uint8
    assert (out[0, 0] == out[0, 1]).all() and (out[1, 0] == out[0, 0]).all()
    assert (out[1, 1] == cm.apply("heat", [1.0])[0]).all()


def test_apply_linear_matches_decoded_table():
    values = np.linspace(0, 1, 7)
    linear = cm.apply_linear("ember", values)
    assert linear.dtype == np.float32 and linear.shape == (7, 3)
    expected = cm.srgb_to_linear(cm.lut("ember")[np.round(values * 255).astype(int)])
    np.testing.assert_allclose(linear, expected, atol=1e-6)


def test_srgb_to_linear_known_values():
    np.testing.assert_allclose(cm.srgb_to_linear(np.array([0, 255], np.uint8)), [0.0, 1.0])
    np.testing.assert_allclose(cm.srgb_to_linear(0.5), 0.21404, atol=1e-5)
    np.testing.assert_allclose(cm.srgb_to_linear(np.uint8(128)), 0.21586, atol=1e-5)
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(cm.linear_to_srgb(cm.srgb_to_linear(x)), x, atol=1e-12)


def test_oklab_reference_points_and_round_trip():
    white = cm.linear_to_oklab(np.ones(3))
    np.testing.assert_allclose(white, [1.0, 0.0, 0.0], atol=1e-4)
    rgb = np.random.default_rng(0).random((50, 3))
    np.testing.assert_allclose(cm.oklab_to_linear(cm.linear_to_oklab(rgb)), rgb, atol=1e-9)
    np.testing.assert_allclose(cm.toe_inv(cm.toe(np.linspace(0, 1, 11))), np.linspace(0, 1, 11))


def test_unknown_map_is_a_clear_error():
    with pytest.raises(ValueError, match="known maps: heat"):
        cm.apply("jet", [0.5])


@pytest.mark.parametrize("name", cm.names())
def test_shipped_tables_are_the_derivation(name):
    # The package ships the OKLab tables (colormap_tables.npz) so that a job does not
    # derive them; they must be what the control points give. After changing a map,
    # `python -m workers.colormaps` rewrites the file.
    assert cm.TABLES_FILE.is_file()
    shipped = cm._shipped()[name]
    np.testing.assert_allclose(shipped, cm.derive_oklab(name), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(cm.lut_oklab(name), shipped)


def test_a_map_missing_from_the_file_is_derived(tmp_path, monkeypatch):
    path = tmp_path / "tables.npz"
    cm.write_tables(path)
    partial = dict(np.load(path))
    del partial["ember"]
    np.savez(path, **partial)
    monkeypatch.setattr(cm, "TABLES_FILE", path)
    cm._shipped.cache_clear()
    cm._tables.cache_clear()
    try:
        assert set(cm._shipped()) == {"heat", "gray"}
        np.testing.assert_array_equal(cm.lut_oklab("ember"), cm.derive_oklab("ember"))
    finally:
        cm._shipped.cache_clear()
        cm._tables.cache_clear()
