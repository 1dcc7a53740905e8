"""Benchmark: whugen's images against an independent renderer, Blender Cycles, on textured test scenes.

    python -m pip install --target /opt/bpy bpy==5.0.1          # once, beside whugen's environment
    python bench/against_cycles.py --bpy /opt/bpy [--size 128] [--samples 4096] [--json bench/out/against_cycles.json]

Cycles is a production path tracer. Here it integrates each pixel's box (box filter, one pixel wide) over the
same mesh and textures, seen by a camera built from whugen's own camera file (docs/format.md: the 4 x 4
camera-to-world matrix, f x0 y0). Every surface emits its texture's colour, so the radiance a camera sees
is the texture's linear value and nothing else (no lights, no bounces). Two ways:
- **linear**: textures decoded from sRGB, light integrated in linear radiometry, the mean encoded to sRGB at
  the end: what a camera records.
- **encoded**: textures read as raw numbers and their encoded values averaged, which is what whugen's
  filter has done so far. A check that the filter's kernel is right whatever the colour space.
Cycles' own noise is measured by rendering the linear images twice with other seeds. Its PSNR against
itself is printed; the mean of the pair is used, about 3 dB less noisy than one image.

The scenes: five planes with 3 cm texels seen at 0.1 m GSD, nadir and at 45 degrees. Their textures are
random noise, a one-texel black and white checker, one-texel stripes, a two-texel checker, and an atlas of
four charts with a magenta gutter that no pixel should show. The sixth scene is a textured box on textured
ground. whugen renders each with its default (`--filter area`) and with `--antialias 8`. Printed: PSNR and mean
difference (whugen - Cycles, DN) against each Cycles way, and the mean magenta excess on the atlas.

bpy is large (about 1 GB): it is a bench, not a test, and it runs in a child process with its own numpy.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEXEL_M = 0.03


# ------------------------------------------------------------------------------------------ Blender side
def blender_child(job_path: str) -> None:
    """Render every job of ``job_path`` with Cycles (run with bpy on the path; imports no whugen)."""
    import bpy
    import numpy as np
    from mathutils import Matrix

    job = json.loads(Path(job_path).read_text())
    for r in job["renders"]:
        # a clean scene (a factory reset would unload Cycles): every object and data block of the last removed
        for coll in (bpy.data.objects, bpy.data.meshes, bpy.data.materials, bpy.data.images, bpy.data.cameras,
                     bpy.data.lights, bpy.data.worlds):
            for x in list(coll):
                coll.remove(x)
        sc = bpy.context.scene
        m = np.load(r["mesh"])
        V, F, UV, FM = m["vertices"], m["faces"], m["uvs"], m["face_material"]
        me = bpy.data.meshes.new("m")
        me.from_pydata(V.tolist(), [], F.tolist())
        me.update()
        uvl = me.uv_layers.new(name="uv")
        loops_v = np.empty(len(me.loops), np.int64)
        me.loops.foreach_get("vertex_index", loops_v)
        uv = UV[loops_v].astype(np.float64)
        uv[:, 1] = 1.0 - uv[:, 1]          # whugen: v down from the top row; Blender: up from the bottom
        uvl.data.foreach_set("uv", uv.astype(np.float32).ravel())
        for k, t in enumerate(r["textures"]):
            mat = bpy.data.materials.new(f"t{k}")
            mat.use_nodes = True
            nt = mat.node_tree
            for n in list(nt.nodes):
                nt.nodes.remove(n)
            # a float image: Cycles keeps an 8-bit sRGB texture as bytes and decodes after interpolating, so the
            # texels themselves go in as linear floats (decoded here with the IEC 61966-2-1 curve), or as the
            # encoded numbers for the "encoded" way
            src = bpy.data.images.load(t["png"])
            w, h = src.size
            enc = np.array(src.pixels[:], np.float32).reshape(h, w, 4)
            bpy.data.images.remove(src)
            if r["mode"] == "linear":
                c = enc[..., :3]
                enc[..., :3] = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
            img = bpy.data.images.new(f"i{k}", w, h, alpha=True, float_buffer=True)
            img.colorspace_settings.name = "Non-Color"
            img.pixels.foreach_set(enc.ravel())
            tex = nt.nodes.new("ShaderNodeTexImage")
            tex.image = img
            tex.interpolation = "Linear"
            tex.extension = "REPEAT" if t["wrap"] else "EXTEND"
            em = nt.nodes.new("ShaderNodeEmission")
            em.inputs["Strength"].default_value = 1.0
            out = nt.nodes.new("ShaderNodeOutputMaterial")
            nt.links.new(tex.outputs["Color"], em.inputs["Color"])
            nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
            me.materials.append(mat)
        me.polygons.foreach_set("material_index", FM.astype(np.int32))
        ob = bpy.data.objects.new("m", me)
        sc.collection.objects.link(ob)
        world = bpy.data.worlds.new("w")
        world.use_nodes = True
        world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
        sc.world = world
        # the camera, from whugen's camera file: [Rwc | C] as it is (XrightYup, looking along -z, as Blender's)
        lines = Path(r["camfile"]).read_text().splitlines()
        T = [[float(x) for x in lines[i].split()] for i in range(1, 5)]
        f, x0, y0 = (float(x) for x in lines[6].split())
        W, H = r["width"], r["height"]
        cd = bpy.data.cameras.new("c")
        cd.sensor_fit = "HORIZONTAL"
        cd.sensor_width = 36.0
        cd.lens = f * 36.0 / W
        cd.shift_x = (W / 2.0 - (x0 + 0.5)) / max(W, H)    # whugen's pixel centres sit at integer coordinates
        cd.shift_y = ((y0 + 0.5) - H / 2.0) / max(W, H)
        cd.clip_start = 0.1
        cd.clip_end = 1.0e5
        co = bpy.data.objects.new("c", cd)
        co.matrix_world = Matrix(T)
        sc.collection.objects.link(co)
        sc.camera = co
        sc.render.engine = "CYCLES"
        sc.cycles.device = "CPU"
        sc.cycles.samples = r["samples"]
        sc.cycles.use_adaptive_sampling = False
        sc.cycles.use_denoising = False
        sc.cycles.seed = r["seed"]
        sc.cycles.pixel_filter_type = "BOX"
        sc.cycles.filter_width = 1.0
        sc.cycles.max_bounces = 0
        sc.cycles.use_light_tree = False
        sc.render.resolution_x, sc.render.resolution_y = W, H
        sc.render.resolution_percentage = 100
        sc.render.dither_intensity = 0.0
        sc.render.film_transparent = False
        sc.view_settings.view_transform = "Standard"
        sc.render.image_settings.file_format = "OPEN_EXR"
        sc.render.image_settings.color_depth = "32"
        sc.render.filepath = r["out"] + ".exr"
        bpy.ops.render.render(write_still=True)
        im = bpy.data.images.load(r["out"] + ".exr")
        px = np.array(im.pixels[:], np.float32).reshape(H, W, -1)[::-1, :, :3]   # rows from the top
        np.save(r["out"] + ".npy", px)
        print("rendered", r["out"], flush=True)


# ------------------------------------------------------------------------------------------ whugen side
def _textures(n=256):
    import numpy as np
    y, x = np.mgrid[0:n, 0:n]
    rng = np.random.default_rng(1)
    grey = lambda a: np.repeat(a.astype(np.uint8)[..., None], 3, axis=2)  # noqa: E731
    return {
        "random noise": rng.integers(0, 256, (n, n, 3), np.uint8),
        "one-texel checker": grey(((x + y) % 2) * 255),
        "one-texel stripes": grey((x % 2) * 255),
        "two-texel checker": grey(((x // 2 + y // 2) % 2) * 255),
    }


def _scenes():
    """(name, whugen Scene, (wrap per material)) of every test scene."""
    import numpy as np
    from whugen.scene.core import Scene, single_texture_scene
    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import plane_scene
    out = []
    half = 20.0
    t = _textures()
    for name, tex in t.items():
        sc = plane_scene(0.0, half, tex, uv_repeat=2 * half / (tex.shape[1] * TEXEL_M))
        sc.materials[0, 5] = 1                       # a repeating texture
        out.append((f"plane, {name}", sc))
    # an atlas of 2 x 2 charts of noise, each 334 texels (10 m) a side, in a magenta gutter of 4 texels
    c, g = 334, 4
    rng = np.random.default_rng(2)
    atlas = np.zeros((2 * c + 3 * g, 2 * c + 3 * g, 3), np.uint8)
    atlas[:] = (255, 0, 255)
    V, F, UV = [], [], []
    for i in range(2):
        for j in range(2):
            x0, y0 = g + j * (c + g), g + i * (c + g)
            atlas[y0:y0 + c, x0:x0 + c] = rng.integers(0, 256, (c, c, 1), np.uint8)     # grey: magenta is the gutter
            n = len(V)
            X0, Y1 = -10.0 + 10.0 * j, 10.0 - 10.0 * i        # chart row i from the top: north first
            V += [[X0, Y1 - 10, 0], [X0 + 10, Y1 - 10, 0], [X0 + 10, Y1, 0], [X0, Y1, 0]]
            A = atlas.shape[1]
            # inset by half a texel: a bilinear read inside the chart never touches the gutter
            a0, a1, b0, b1 = (x0 + 0.5) / A, (x0 + c - 0.5) / A, (y0 + 0.5) / A, (y0 + c - 0.5) / A
            UV += [[a0, b1], [a1, b1], [a1, b0], [a0, b0]]
            F += [[n, n + 1, n + 2], [n, n + 2, n + 3]]
    out.append(("plane, atlas of charts in a magenta gutter",
                single_texture_scene(np.array(V, float), np.array(F), np.array(UV, float), atlas)))
    # a textured box (8 x 8 x 6 m: noise walls, a two-texel checker roof) on noise ground
    tiles = [t["random noise"], rng.integers(0, 256, (256, 256, 3), np.uint8), t["two-texel checker"]]
    atlas = np.concatenate(tiles, axis=0)
    mats = np.array([[0, 256 * k, 256, 256, 0, 1] for k in range(3)], np.int32)
    rep = 256 * TEXEL_M
    V, F, UV, M = [], [], [], []

    def quad(pts, uvs, m):
        n = len(V)
        V.extend(pts)
        UV.extend(uvs)
        F.extend([[n, n + 1, n + 2], [n, n + 2, n + 3]])
        M.extend([m, m])
    g = 20.0
    quad([[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]],
         [[0, 2 * g / rep], [2 * g / rep, 2 * g / rep], [2 * g / rep, 0], [0, 0]], 0)
    b, h = 4.0, 6.0
    cs = [(-b, -b), (b, -b), (b, b), (-b, b)]
    for k in range(4):
        (ax, ay), (bx, by) = cs[k], cs[(k + 1) % 4]
        quad([[ax, ay, 0], [bx, by, 0], [bx, by, h], [ax, ay, h]],
             [[0, h / rep], [2 * b / rep, h / rep], [2 * b / rep, 0], [0, 0]], 1)
    quad([[-b, -b, h], [b, -b, h], [b, b, h], [-b, b, h]],
         [[0, 2 * b / rep], [2 * b / rep, 2 * b / rep], [2 * b / rep, 0], [0, 0]], 2)
    tint = np.full((len(F), 3), 128, np.uint8)
    out.append(("textured box on textured ground",
                Scene(np.array(V, float), np.array(F), np.array(UV, float), np.array(M, np.int32), tint, atlas, mats,
                      {})))
    return out


def _views(size):
    from whugen.camera import Camera
    f = 1000.0                                   # 0.1 m a pixel at 100 m
    return {"nadir": Camera.nadir([0.3, -0.2, 100.0], f, size, size),
            "45 degrees": Camera.look_at([0.3, -70.71, 70.71 + 3.0], [0.3, 0.0, 3.0], f, size, size, up=(0, 1, 0))}


def _export(scene, folder: Path):
    """The scene's mesh (npz) and each material's texture (PNG, as the atlas holds it) for the child."""
    import cv2
    import numpy as np
    folder.mkdir(parents=True, exist_ok=True)
    assert (scene.face_tint == 128).all() and (scene.materials[:, 4] == 0).all(), "a tint or gain Cycles lacks"
    np.savez(folder / "mesh.npz", vertices=scene.vertices.astype(np.float64), faces=scene.faces.astype(np.int64),
             uvs=scene.uvs.astype(np.float64), face_material=np.asarray(scene.face_material, np.int64))
    texs = []
    for k, (x, y, w, h, _, wrap) in enumerate(scene.materials):
        p = folder / f"tex{k}.png"
        cv2.imwrite(str(p), cv2.cvtColor(np.ascontiguousarray(scene.atlas[y:y + h, x:x + w]), cv2.COLOR_RGB2BGR))
        texs.append({"png": str(p), "wrap": bool(wrap == 1)})
    return str(folder / "mesh.npz"), texs


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bpy", default=os.environ.get("WHUGEN_BPY"),
                    help="a folder holding bpy (pip install --target FOLDER bpy==5.0.1); default $WHUGEN_BPY")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--samples", type=int, default=4096)
    ap.add_argument("--only", default=None, help="render only scenes whose name holds this text")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "against_cycles.json"))
    ap.add_argument("--blender-child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.blender_child:
        return blender_child(a.blender_child)
    if not a.bpy or not (Path(a.bpy) / "bpy").is_dir():
        raise SystemExit(f"bench/against_cycles.py: no bpy in {a.bpy!r}: pip install --target DIR bpy==5.0.1 and "
                         "pass --bpy DIR (or set WHUGEN_BPY)")
    sys.path.insert(0, str(ROOT))
    tmp = Path(tempfile.mkdtemp(prefix="whugen-cycles-"))
    try:
        _run(a, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _run(a, tmp: Path) -> None:
    import numpy as np
    from whugen.formats.camfile import CamFile, write_camfile
    from whugen.radiometry import srgb8_from_linear
    from whugen.render import render_frame
    from filtering import psnr      # bench/filtering.py's, the same measure as its PSNR figures
    renders, cases = [], []
    for sname, scene in _scenes():
        if a.only and a.only not in sname:
            continue
        mesh, texs = _export(scene, tmp / f"s{len(cases)}")
        for vname, cam in _views(a.size).items():
            d = tmp / f"c{len(cases)}"
            d.mkdir()
            fr = render_frame(scene, cam)
            ref8 = render_frame(scene, cam, antialias=8)
            dv = fr.depth_m[fr.depth_m > 0]
            write_camfile(d / "cam.txt", CamFile(cam, float(dv.min()) - 1.0 if dv.size else 1.0,
                                                 float(dv.max()) + 1.0 if dv.size else 2.0))
            np.save(d / "whugen.npy", fr.rgb)
            np.save(d / "aa8.npy", ref8.rgb)
            for mode, seed in (("linear", 1), ("linear", 2), ("encoded", 1)):
                renders.append({"mesh": mesh,
                                "textures": texs, "camfile": str(d / "cam.txt"), "width": cam.width,
                                "height": cam.height, "samples": a.samples, "seed": seed, "mode": mode,
                                "out": str(d / f"cycles_{mode}_{seed}")})
            cases.append((sname, vname, d))
    job = tmp / "job.json"
    job.write_text(json.dumps({"renders": renders}))
    env = dict(os.environ, PYTHONPATH=a.bpy)
    print(f"Cycles: {len(renders)} renders of {a.size} x {a.size} at {a.samples} samples a pixel ...", flush=True)
    r = subprocess.run([sys.executable, __file__, "--blender-child", str(job)], env=env, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"the Cycles child failed:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}")

    res = {}
    print(f"{'scene':46s} {'view':10s} {'cycles noise':>12s} | {'whugen (area) vs linear':>24s} | "
          f"{'--antialias 8 vs linear':>24s} | {'area vs encoded':>16s} | {'aa 8 vs encoded':>15s}")
    for sname, vname, d in cases:
        l1, l2 = np.load(d / "cycles_linear_1.npy"), np.load(d / "cycles_linear_2.npy")
        lin8 = srgb8_from_linear((l1 + l2) / 2.0)
        enc = np.clip(np.load(d / "cycles_encoded_1.npy") * 255.0, 0, 255)
        noise = psnr(srgb8_from_linear(l1), srgb8_from_linear(l2))
        wh, aa = np.load(d / "whugen.npy"), np.load(d / "aa8.npy")
        row = {"cycles_self_psnr_db": round(noise, 2),
               "area_vs_linear_psnr_db": round(psnr(wh, lin8), 2),
               "area_vs_linear_mean_dn": round(float(wh.astype(float).mean() - lin8.astype(float).mean()), 2),
               "aa8_vs_linear_psnr_db": round(psnr(aa, lin8), 2),
               "aa8_vs_linear_mean_dn": round(float(aa.astype(float).mean() - lin8.astype(float).mean()), 2),
               "area_vs_encoded_psnr_db": round(psnr(wh, enc), 2),
               "aa8_vs_encoded_psnr_db": round(psnr(aa, enc), 2),
               "area_vs_encoded_mean_dn": round(float(wh.astype(float).mean() - enc.mean()), 2)}
        if "magenta" in sname:      # the charts are grey: any red and blue above green is the gutter's
            def mag(x):
                m = np.minimum(x[..., 0], x[..., 2]).astype(float) - x[..., 1]
                return round(float(m.max()), 1), round(float((m > 2).mean() * 100), 3)
            row["magenta_max_dn_share_pct"] = {"area": mag(wh), "aa8": mag(aa), "cycles": mag(lin8)}
        res[f"{sname} / {vname}"] = row
        print(f"{sname:46s} {vname:10s} {noise:9.2f} dB | {row['area_vs_linear_psnr_db']:8.2f} dB "
              f"{row['area_vs_linear_mean_dn']:+7.2f} DN | {row['aa8_vs_linear_psnr_db']:8.2f} dB "
              f"{row['aa8_vs_linear_mean_dn']:+7.2f} DN | {row['area_vs_encoded_psnr_db']:6.2f} dB "
              f"{row['area_vs_encoded_mean_dn']:+6.2f} | {row['aa8_vs_encoded_psnr_db']:6.2f} dB" + (f" | gutter colour (max DN, % of pixels > 2 DN): {row['magenta_max_dn_share_pct']}"
                                                          if "magenta_max_dn_share_pct" in row else ""), flush=True)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps({"size": a.size, "samples": a.samples, "results": res}, indent=1) + "\n")


if __name__ == "__main__":
    main()
