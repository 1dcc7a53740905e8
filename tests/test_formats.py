"""Camera files, depth PNGs and PFMs: exact encodings, bit-exact round trips, clear refusals."""
import cv2
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.formats.camfile import (CamFile, depth_range_m, format_camfile, read_camfile, stored_depth_range_m,
                                    write_camfile)
from whugen.formats.images import (read_depth_png, read_pfm, read_rgb_png, write_depth_png,
                                   write_pfm, write_rgb_png)


def test_camfile_layout_and_bit_exact_round_trip(tmp_path):
    cam = Camera.from_angles(0.011, -0.023, 0.7, [123.456789012345, -98.7654321, 561.25], 5500.0,
                             2687.5, 2687.5, 5376, 5376, "006_8")
    cf = CamFile(cam, 520.3, 575.9, 0.1, 17, 0, 0, 0, 0)
    text = format_camfile(cf)
    lines = text.split("\n")
    assert lines[-1] == "" and len(lines) == 11
    lines = lines[:-1]
    assert lines[0] == "extrinsic" and lines[4] == "0 0 0 1" and lines[5] == "" and lines[7] == ""
    assert lines[6] == "5500.0 2687.5 2687.5"
    assert lines[8] == "520.3 575.9 0.1"
    assert lines[9] == "17 0 0 0 0 5376 5376"
    for ln in lines:
        assert "  " not in ln
    p = tmp_path / "006_8.txt"
    write_camfile(p, cf)
    back = read_camfile(p)
    assert back.camera == cam  # bit-exact: every float compares equal
    assert (back.depth_min_m, back.depth_max_m, back.depth_interval_m) == (520.3, 575.9, 0.1)
    assert format_camfile(back) == text


def test_tile_camfile_location_line(tmp_path):
    cam = Camera.nadir([0.0, 0.0, 550.0], 5500.0, 5376, 5376).crop(1000 + 2 * 768, 500 + 3 * 384, 768, 384)
    cf = CamFile(cam, 500.0, 560.0, 0.1, 3, 1000, 500, 3, 2)
    line = format_camfile(cf).splitlines()[9]
    assert line == "3 1000 500 3 2 768 384"
    back = read_camfile(write_camfile(tmp_path / "003002.txt", cf))
    assert back.camera.x0_px == 2687.5 - 1000 - 2 * 768
    assert (back.xoff_px, back.yoff_px, back.row, back.col) == (1000, 500, 3, 2)


@pytest.mark.parametrize("mutate,msg", [
    (lambda ls: ls[:9], "expected 10 lines"),
    (lambda ls: ["EXTRINSIC"] + ls[1:], "extrinsic"),
    (lambda ls: ls[:6] + ["5500 2687.5"] + ls[7:], "f x0 y0"),
    (lambda ls: ls[:9] + ["0 0 0 zero 0 10 10"], "could not convert"),
    (lambda ls: ls[:9] + ["0.5 0 0 0 0 10 10"], "integer"),
])
def test_camfile_reader_refuses_bad_files(tmp_path, mutate, msg):
    cam = Camera.nadir([0.0, 0.0, 550.0], 5500.0, 10, 10)
    lines = format_camfile(CamFile(cam, 1.0, 2.0)).splitlines()
    p = tmp_path / "bad.txt"
    p.write_text("\n".join(mutate(lines)) + "\n")
    with pytest.raises(WhugenError, match=msg) as e:
        read_camfile(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_depth_png_encoding_both_ways(tmp_path):
    depth = np.array([[0.0, 550.0, 1023.98], [1 / 64, 12.3456, np.nan]])
    p = tmp_path / "d.png"
    write_depth_png(p, depth)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.ndim == 2
    assert raw.tolist() == [[0, 35200, 65535], [1, round(12.3456 * 64), 0]]
    back = read_depth_png(p)
    assert back.dtype == np.float32
    assert np.array_equal(back, raw / 64.0)
    valid = raw > 0
    assert np.all(np.abs(back[valid] - np.nan_to_num(depth)[valid]) <= 1 / 128 + 1e-9)


def test_depth_png_refuses_out_of_range(tmp_path):
    p = tmp_path / "d.png"
    with pytest.raises(WhugenError, match="exceeds the 16-bit") as e:
        write_depth_png(p, np.array([[500.0, 1024.0]]))
    assert str(p) in str(e.value)
    assert not p.exists() and list(tmp_path.iterdir()) == []


def test_rgb_png_round_trip_and_refusals(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    p = tmp_path / "i.png"
    write_rgb_png(p, rgb)
    assert np.array_equal(read_rgb_png(p), rgb)
    import cv2
    cv2.imwrite(str(tmp_path / "rgba.png"), np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(WhugenError, match="4-channel"):
        read_rgb_png(tmp_path / "rgba.png")
    (tmp_path / "trunc.png").write_bytes(p.read_bytes()[:40])
    with pytest.raises(WhugenError, match="truncated or corrupt"):
        read_rgb_png(tmp_path / "trunc.png")


def test_pfm_round_trip(tmp_path):
    a = np.arange(12, dtype=np.float32).reshape(3, 4) * 1.5
    p = write_pfm(tmp_path / "a.pfm", a)
    assert p.read_bytes().startswith(b"Pf\n4 3\n-1.0\n")
    assert np.array_equal(read_pfm(p), a)


def test_depth_range_brackets_with_margin():
    d = np.array([[0.0, 530.04, 541.77]])
    lo, hi = depth_range_m(d, 0.1)
    assert lo == pytest.approx(529.8) and hi == pytest.approx(542.1)
    assert lo + 0.1 < 530.04 - 0.1 + 1e-9
    D = round((hi - lo) / 0.1)
    assert 541.77 <= lo + (D - 2) * 0.1


def test_the_stored_depth_range_is_the_range_of_the_encoded_png():
    """Both ways: the range made from metres as the PNG will store them equals the range of the PNG's values,
    on random maps and on a depth just past an interval whose stored value falls below it."""
    from whugen.formats.images import depth_m_to_u16
    rng = np.random.default_rng(4)
    for _ in range(200):
        d = rng.uniform(1.0, 1000.0, (7, 9)).astype(np.float32)
        d[rng.random(d.shape) < 0.2] = 0.0
        assert stored_depth_range_m(d, 0.1) == depth_range_m(depth_m_to_u16(d), 0.1)
    d = np.full((4, 4), 445.8001, np.float32)       # stored as 28531 / 64 = 445.796875 m
    lo, hi = stored_depth_range_m(d, 0.1)
    assert depth_range_m(d, 0.1)[0] == pytest.approx(445.6)         # the float depth's range: 3 mm short
    assert lo == pytest.approx(445.5) and lo + 2 * 0.1 <= 28531 / 64
    assert stored_depth_range_m(np.zeros((3, 3)), 0.1) == (0.0, 0.0)


def test_a_rendered_frames_depth_line_brackets_its_stored_depths_by_two_intervals(tmp_path):
    from conftest import plane_scene
    from whugen.flight import FlightConfig, plan_flight
    from whugen.steps.render import render_flight
    sc = plane_scene(0.0, half_m=200.0)
    cfg = FlightConfig(strips=1, images_per_strip=1, width_px=64, height_px=64, gsd_m=0.1, height_agl_m=445.8001,
                       ground_z_m=0.0)
    render_flight(sc, plan_flight(cfg, sc.bounds_xy, 0.0), tmp_path / "fs")
    cf = read_camfile(tmp_path / "fs" / "Cams" / "001_1.txt")
    d = read_depth_png(tmp_path / "fs" / "Depths" / "001_1.png")
    assert d.min() == pytest.approx(445.796875)
    assert cf.depth_min_m + 2 * cf.depth_interval_m <= d.min() + 1e-9
    assert d.max() <= cf.depth_max_m - 2 * cf.depth_interval_m + 1e-9


def test_depth_rounding_is_half_to_even_like_numpy():
    from whugen.formats.images import depth_m_to_u16
    d = np.array([[0.5 / 64, 1.5 / 64, 2.5 / 64, 2.6 / 64]], np.float32)
    assert depth_m_to_u16(d).tolist() == [[0, 2, 2, 3]] == np.round(d * 64).astype(int).tolist()


def test_large_pngs_are_read_mapped_and_windows_into_kept_arrays(tmp_path):
    """Files from MAP_FROM_BYTES on are mapped, not copied: a window reads the same as OpenCV's whole
    image, into a given array too, and a file replaced by rename while mapped keeps its old bytes for
    the reader that holds them and gives the new ones to the next read."""
    from whugen.formats import images
    from whugen.formats.images import _bytes, read_png_window, write_rgb_png
    rng = np.random.default_rng(5)
    a = rng.integers(0, 256, (1400, 1300, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (1400, 1300, 3), dtype=np.uint8)
    p = tmp_path / "big.png"
    write_rgb_png(p, a)
    assert p.stat().st_size >= images.MAP_FROM_BYTES
    held = _bytes(p)
    assert not held.flags.writeable
    out = np.empty((900, 1000, 3), np.uint8)
    got = read_png_window(p, (300, 1200), (200, 1200), "rgb", out=out)
    assert np.shares_memory(got, out)
    assert np.array_equal(out, cv2.imread(str(p), cv2.IMREAD_COLOR)[300:1200, 200:1200, ::-1])
    before = held[:4096].copy(), held[-4096:].copy()
    write_rgb_png(p, b)                          # renamed over the mapped file
    assert np.array_equal(held[:4096], before[0]) and np.array_equal(held[-4096:], before[1])
    assert np.array_equal(read_png_window(p, (0, 10), None, "rgb"), b[:10])
    with pytest.raises(WhugenError, match="big.png: out"):
        read_png_window(p, (0, 10), None, "rgb", out=np.empty((10, 1300, 3), np.uint16))
    with pytest.raises(WhugenError, match="big.png: out"):          # a file of another size than expected
        read_png_window(p, None, None, "rgb", out=np.empty((1400, 1299, 3), np.uint8))
