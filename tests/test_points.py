"""The paper's point grid: crossings counted by hand on a plane and a box, points on the surface at the
asked spacing, and the point renderer against the exact renderer on the built-in town."""
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.render import render_frame
from whugen.formats.points import PointCloud
from whugen.steps.sample import estimate_points, sample_faces, sample_scene
from whugen.scene.core import single_texture_scene

S = 0.06


def n_lattice(lo, hi, s=S):
    """Lattice values k*s strictly inside (lo, hi) (the bounds are chosen off the lattice)."""
    return int(np.floor(hi / s) - np.ceil(lo / s) + 1)


def box_scene(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    V = np.array([[x, y, z] for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)], float)
    # 8 corners: index = 4 * iz + 2 * iy + ix; 12 triangles, consistently wound
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    F = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return single_texture_scene(V, np.array(F), np.zeros((8, 2)), np.full((2, 2, 3), 90, np.uint8))


def test_plane_points_count_spacing_and_surface():
    lo, hi, z = (0.013, 0.021), (6.013, 3.021), 0.0137
    V = np.array([[lo[0], lo[1], z], [hi[0], lo[1], z], [hi[0], hi[1], z], [lo[0], hi[1], z]])
    sc = single_texture_scene(V, np.array([[0, 1, 2], [0, 2, 3]]), np.zeros((4, 2)), np.full((2, 2, 3), 50, np.uint8))
    xyz, rgb, nrm = sample_faces(sc, np.arange(2), S)
    assert len(xyz) == n_lattice(lo[0], hi[0]) * n_lattice(lo[1], hi[1])       # 100 x 50, none twice
    assert np.abs(xyz[:, 2] - z).max() <= 1e-4
    assert len(np.unique(np.round(xyz[:, :2] / S).astype(int), axis=0)) == len(xyz)
    assert np.allclose(xyz[:, :2] / S, np.round(xyz[:, :2] / S), atol=1e-9)
    xs = np.unique(np.round(xyz[:, 0], 9))
    assert np.allclose(np.diff(xs), S)
    assert (rgb == 50).all() and (np.abs(nrm[:, 2]) == 127).all()


def test_box_points_count_and_surface():
    lo, hi = np.array([0.013, 0.027, 0.031]), np.array([2.413, 1.227, 0.931])
    sc = box_scene(lo, hi)
    xyz, _, _ = sample_faces(sc, np.arange(12), S)
    nx, ny, nz = (n_lattice(lo[k], hi[k]) for k in range(3))
    assert len(xyz) == 2 * (nx * ny + nx * nz + ny * nz)
    # every point on the box surface: one coordinate on a face, the others inside
    d_face = np.minimum(np.abs(xyz - lo), np.abs(xyz - hi)).min(axis=1)
    assert d_face.max() <= 1e-4
    inside = ((xyz >= lo - 1e-4) & (xyz <= hi + 1e-4)).all(axis=1)
    assert inside.all()
    # the façades are sampled as densely as the roof: the face x = lo has ny * nz points on a 0.06 m grid
    west = xyz[np.abs(xyz[:, 0] - lo[0]) < 1e-4]
    assert len(west) == ny * nz
    assert np.allclose(np.diff(np.unique(np.round(west[:, 2], 9))), S)
    est, total = estimate_points(sc, S, 100.0)
    assert total == pytest.approx(len(xyz), rel=0.05)


def test_sampling_is_deterministic_and_resumes(tmp_path):
    from whugen.scene.synth import SynthConfig, synth_town
    sc = synth_town(SynthConfig(size_x_m=130, size_y_m=130, seed=2, detail=0.3))
    a = sample_scene(sc, tmp_path / "a", 0.25, 50.0)
    b = sample_scene(sc, tmp_path / "b", 0.25, 50.0)
    assert a["points"] == b["points"] > 0
    for f in sorted((tmp_path / "a" / "tiles").iterdir()):
        assert f.read_bytes() == (tmp_path / "b" / "tiles" / f.name).read_bytes()
    assert abs(a["points"] - a["estimated_points"]) / a["points"] < 0.02
    first = sorted((tmp_path / "a" / "tiles").glob("*.xyz.npy"))[0]
    mtime = first.stat().st_mtime_ns
    (tmp_path / "a" / "tiles" / first.name.replace(".xyz.npy", ".json")).unlink()
    again = sample_scene(sc, tmp_path / "a", 0.25, 50.0)
    assert again["points"] == a["points"] and first.stat().st_mtime_ns != mtime


def test_point_render_agrees_with_exact_renderer_on_the_town(tmp_path):
    from whugen.scene.synth import SynthConfig, synth_town
    sc = synth_town(SynthConfig(size_x_m=150, size_y_m=150, seed=21))
    sample_scene(sc, tmp_path / "p", S, 75.0)
    pc = PointCloud(tmp_path / "p")
    z = sc.ground_z_m + 550.0
    for cam in (Camera.nadir([10.0, -5.0, z], 5500.0, 640, 640),
                Camera.nadir([230.0, -230.0, z], 5500.0, 5376, 5376).crop(0, 0, 640, 640)):   # image corner: oblique façades
        pts = render_frame(pc, cam, "points")
        ref = render_frame(sc, cam, "raster")
        valid = ref.valid
        holes = (valid & ~pts.valid).mean()
        assert holes <= 0.001
        err = np.full(ref.depth_m.shape, np.inf)
        E = np.pad(ref.depth_m, 1, constant_values=np.nan)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                err = np.fmin(err, np.abs(pts.depth_m - E[1 + dy:1 + dy + 640, 1 + dx:1 + dx + 640]))
        assert (err[valid] <= S).mean() >= 0.99
        assert (np.abs(pts.depth_m - ref.depth_m)[valid] <= S).mean() >= 0.97     # at the pixel itself


def test_bad_spacing_is_refused_before_work(tmp_path):
    sc = box_scene((0.0, 0.0, 0.0), (1000.0, 1000.0, 10.0))
    with pytest.raises(WhugenError, match="spacing must be > 0"):
        sample_scene(sc, tmp_path / "p", 0.0)
    with pytest.raises(WhugenError, match=r"about .* points"):
        sample_scene(sc, tmp_path / "q", 0.001)
    assert not (tmp_path / "q").exists()


def test_las_tiles_round_trip(tmp_path):
    pytest.importorskip("laspy")
    sc = box_scene((0.013, 0.027, 0.031), (2.413, 1.227, 0.931))
    info = sample_scene(sc, tmp_path / "p", S, 10.0, fmt="las")
    xyz, rgb, nrm = next(PointCloud(tmp_path / "p").tiles())
    assert len(xyz) == info["points"] and nrm is None
    assert np.abs(np.sort(xyz[:, 0]) - np.sort(sample_faces(sc, np.arange(12), S)[0][:, 0])).max() <= 1e-3
