"""`whugen check` reads every file of a set whole, not only the frames and tiles its measures sample: one
damaged byte anywhere (a frame no pair measures, a tile past the sampled ones, a float depth, a PNG whose
chunk CRC was made after the damage) fails the check and names the file."""
import shutil
import struct
import zlib

import pytest

from whugen.dataset.check import check
from whugen.formats.images import verify_png

from conftest import SMALL_FLIGHT

VERIFY = "every file reads whole"


def flip(path, at=None):
    raw = bytearray(path.read_bytes())
    i = len(raw) * 2 // 3 if at is None else at
    raw[i] ^= 0x5A
    path.write_bytes(bytes(raw))


def flip_in_idat_keeping_crc(path):
    """Damage the image stream and write the chunk's CRC anew: only inflating the stream can tell."""
    raw = bytearray(path.read_bytes())
    pos = 8
    while True:
        n = struct.unpack(">I", raw[pos:pos + 4])[0]
        if raw[pos + 4:pos + 8] == b"IDAT":
            break
        pos += 12 + n
    raw[pos + 8 + n // 2] ^= 0x5A
    raw[pos + 8 + n:pos + 12 + n] = struct.pack(">I", zlib.crc32(bytes(raw[pos + 4:pos + 8 + n])))
    path.write_bytes(bytes(raw))


def verdict(path):
    rep = check(path)
    line = next(c for c in rep.checks if c["check"].startswith(VERIFY))
    return rep.ok, line


def test_an_intact_set_passes_with_every_file_counted(small_fullsize):
    ok, line = verdict(small_fullsize)
    assert ok and line["ok"]
    n = sum(1 for sub in ("Images", "Depths") for _ in (small_fullsize / sub).glob("*.png"))
    assert line["detail"] == f"{n} files"


@pytest.mark.parametrize("victim", ["Depths/003_4.png", "Images/003_4.png", "Images/002_3.png"])
def test_a_damaged_frame_no_pair_measures_fails_the_full_size_check(tmp_path, small_fullsize, victim):
    fs = tmp_path / "fs"
    shutil.copytree(small_fullsize, fs)
    flip(fs / victim)
    ok, line = verdict(fs)
    assert not ok and not line["ok"] and str(fs / victim) in line["detail"]


def test_a_damaged_stream_under_a_good_crc_is_found(tmp_path, small_fullsize):
    fs = tmp_path / "fs"
    shutil.copytree(small_fullsize, fs)
    victim = fs / "Depths" / "003_5.png"
    flip_in_idat_keeping_crc(victim)
    assert verify_png(victim) is None                   # every chunk's CRC holds
    bad = verify_png(victim, inflate=True)
    assert bad and str(victim) in bad
    ok, line = verdict(fs)
    assert not ok and str(victim) in line["detail"]


def test_a_damaged_tile_past_the_sampled_ones_fails_the_multi_view_check(tmp_path, small_mvs):
    mvs = tmp_path / "mvs"
    shutil.copytree(small_mvs[0], mvs)
    split = next(p for p in (mvs / "train", mvs / "test") if (p / "index.txt").is_file())
    unit = sorted(p for p in (split / "Images").iterdir())[-1]
    victim = sorted((unit / "3").glob("*.png"))[-1]       # not one the photometry decodes
    flip_in_idat_keeping_crc(victim)
    ok, line = verdict(mvs)
    assert not ok and str(victim) in line["detail"]


@pytest.mark.parametrize("sub", ["Disparity", "Left"])
def test_a_damaged_stereo_tile_past_the_sampled_ones_fails(tmp_path, small_fullsize, sub):
    from whugen.steps.stereo import StereoConfig, stereo
    st = tmp_path / "st"
    stereo(small_fullsize, st, StereoConfig(tile_w=128, tile_h=64))
    pairs = [p for p in (st / "train").iterdir() if (p / sub).is_dir()]
    victim = max((sorted((p / sub).glob("*.png")) for p in pairs), key=len)[-1]
    assert len(list(victim.parent.glob("*.png"))) > 12         # past the 12 tiles a pair's measures read
    flip(victim)
    ok, line = verdict(st)
    assert not ok and str(victim) in line["detail"]


def test_a_damaged_float_depth_of_any_frame_fails(tmp_path, small_town):
    from whugen.flight import FlightConfig, plan_flight
    from whugen.steps.render import RenderSettings, render_flight
    cfg = FlightConfig(**{**SMALL_FLIGHT, "strips": 1, "images_per_strip": 6, "width_px": 384, "height_px": 256})
    plan = plan_flight(cfg, small_town.bounds_xy, small_town.ground_z_m)
    fs = tmp_path / "fs"
    render_flight(small_town, plan, fs, RenderSettings(float_depth=True))
    assert verdict(fs)[0]
    victim = fs / "DepthsFloat" / "001_6.exr"             # past the four frames compared with the PNGs
    flip(victim)
    ok, line = verdict(fs)
    assert not ok and str(victim) in line["detail"]
