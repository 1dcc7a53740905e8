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


def test_the_response_encodes_16_bit_light_as_it_encodes_float_light():
    """A frame's light is held in 16 bits (LIGHT16_SCALE a unit of full scale): its bytes are those of the
    same light as float32, for every one of the 65,536 values, and every byte's own light comes back to it."""
    from whugen.radiometry import LIGHT16_SCALE, SRGB8_TO_LINEAR, Response, light16
    q = np.arange(65536, dtype=np.uint16)
    for r in (Response(), Response("gamma:1.8", exposure_stops=-0.5)):
        assert np.array_equal(r.encode8(q), r.encode8(q.astype(np.float64) / LIGHT16_SCALE))
    assert np.array_equal(Response().encode8(light16(SRGB8_TO_LINEAR)), np.arange(256))
    assert light16([np.nan, -1.0, 0.5, 10.0]).tolist() == [0, 0, 8192, 65535]
