"""The sRGB transfer function (whugen/radiometry.py) against IEC 61966-2-1's own figures, both ways."""
import numpy as np

from whugen.radiometry import linear_from_srgb, scale_srgb8, srgb8_from_linear, srgb_from_linear


def test_the_standard_s_points_and_both_ways():
    # the standard's knee (0.0031308 -> 0.04045), mid grey (0.2140 -> 0.5) and the ends
    assert np.isclose(srgb_from_linear(0.0031308), 0.04045, atol=1e-5)
    assert np.isclose(linear_from_srgb(0.5), 0.21404, atol=1e-5)
    assert srgb_from_linear(0.0) == 0.0 and np.isclose(srgb_from_linear(1.0), 1.0)
    x = np.linspace(0.0, 1.0, 10001)
    assert np.abs(linear_from_srgb(srgb_from_linear(x)) - x).max() < 1e-12
    assert np.abs(srgb_from_linear(linear_from_srgb(x)) - x).max() < 1e-12
    b = np.arange(256)
    assert np.array_equal(srgb8_from_linear(linear_from_srgb(b / 255.0)), b)
    assert np.all(np.diff(srgb_from_linear(x)) > 0)


def test_the_issue_s_factor_and_a_texture_scaled_in_light():
    # glTF's baseColorFactor [0.195, 0.42, 0.343] is about sRGB (122, 173, 158), not (50, 108, 88)
    assert np.abs(srgb8_from_linear([0.195, 0.42, 0.343]).astype(int) - [122, 173, 158]).max() <= 1
    img = np.array([[[255, 128, 0]]], np.uint8)
    half = scale_srgb8(img, [0.5, 0.5, 0.5])
    assert np.array_equal(half[0, 0], srgb8_from_linear(linear_from_srgb(img[0, 0] / 255.0) * 0.5))
    assert half[0, 0, 0] == 188           # half the light of white is 188, not 128
    assert np.array_equal(scale_srgb8(img, [1, 1, 1]), img)
