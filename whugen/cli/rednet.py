"""`whugen rednet train|predict|eval` and `whugen validate` (PyTorch, an optional extra)."""
from __future__ import annotations

import json
import sys

import click

from .options import WholeRange, bars, quiet_opt, say


@click.group()
def rednet():
    """RED-Net (PyTorch, optional extra): train on a multi-view set, predict, evaluate."""


def inference_options(fn):
    """Options shared by `rednet predict`, `rednet eval` and `validate`."""
    opts = [
        click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
                     help="Checkpoint (default: the bundled one, trained on whugen's town); the authors' own "
                          "(REDNet-pytorch's model_000005.ckpt) is recognised and run their way."),
        click.option("--split", type=click.Choice(["train", "test"]), default=None, help="Only this split."),
        click.option("--views", "n_views", type=WholeRange(2, 5), default=None,
                     help="Views a sample (default: the checkpoint's, 3)."),
        click.option("--interval-scale", type=click.FloatRange(0.01, 100.0), default=None,
                     help="Plane spacing as a multiple of the camera file's interval (default: the checkpoint's, 2)."),
        click.option("--max-d", type=WholeRange(8, 100000), default=None,
                     help="Most depth planes; the interval is stretched past it (default: the checkpoint's: 256 "
                          "for whugen's, 128 for the authors')."),
        click.option("--max-tiles", type=WholeRange(1, None), default=None,
                     help="Only this many tiles, spread evenly over the set."),
        click.option("--device", default=None, help="torch device (default: cuda when there is one)."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


@rednet.command("train")
@click.argument("data", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True, help="Run folder (last.pt, history.json).")
@click.option("--steps", type=WholeRange(1, None), default=150_000, show_default=True)
@click.option("--lr", type=click.FloatRange(1e-8, 1.0), default=1e-3, show_default=True)
@click.option("--decay-steps", type=WholeRange(1, None), default=5000, show_default=True,
              help="The learning rate decays by 0.9 every this many steps (smoothly).")
@click.option("--planes", "n_planes", type=WholeRange(8, None), default=128, show_default=True,
              help="Depth planes per training sample.")
@click.option("--interval-scale", type=click.FloatRange(0.01, 100.0), default=2.0, show_default=True)
@click.option("--placement", type=click.Choice(["camfile", "window"]), default="camfile", show_default=True,
              help="camfile: planes from DEPTH_MIN (the paper); window: around the ground truth.")
@click.option("--crop", type=(int, int), default=None, metavar="H W", help="Train on random windows of this size.")
@click.option("--views", "n_views", type=WholeRange(2, 5), default=3, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--no-jitter", is_flag=True, help="No colour jitter.")
@click.option("--save-every", type=WholeRange(1, None), default=200, show_default=True)
@click.option("--export", "export_path", type=click.Path(dir_okay=False), default=None,
              help="Also write the weights alone here when done (a checkpoint to bundle).")
@click.option("--device", default=None)
@quiet_opt
def rednet_train(data, output, steps, lr, decay_steps, n_planes, interval_scale, placement, crop, n_views, seed,
                 no_jitter, save_every, export_path, device, quiet):
    """Train RED-Net on the train split of a multi-view set; resumes from OUTPUT/last.pt."""
    from ..rednet.train import TrainConfig, export_weights, train

    cfg = TrainConfig(data=str(data), n_views=n_views, steps=steps, lr=lr, decay_steps=decay_steps,
                      n_planes=n_planes, interval_scale=interval_scale, crop=tuple(crop) if crop else None,
                      planes=placement, jitter=not no_jitter, seed=seed, save_every=save_every)
    res = train(cfg, output, device=device, progress=bars(quiet))
    if export_path:
        export_weights(res["checkpoint"], export_path)
    last = res["history"][-1]["loss"] if res["history"] else float("nan")
    say(f"{output}: {res['steps']} steps on {res['device']}, last loss {last:.4f}")


@rednet.command("predict")
@click.argument("data", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True)
@inference_options
@quiet_opt
def rednet_predict(data, output, checkpoint, split, n_views, interval_scale, max_d, max_tiles, device, quiet):
    """Depth and probability maps (PFM, and a colour PNG) for every tile's reference view."""
    from ..rednet.infer import run

    n = 0
    for _ in run(data, checkpoint=checkpoint, split=split, n_views=n_views, interval_scale=interval_scale,
                 max_d=max_d, max_tiles=max_tiles, output=output, device=device, progress=bars(quiet),
                 need_depth=False):
        n += 1
    say(f"{output}: {n} depth and probability maps")


@rednet.command("eval")
@click.argument("data", type=click.Path(exists=True, file_okay=False))
@inference_options
@click.option("--report", type=click.Path(dir_okay=False), default=None, help="Write the metrics as JSON here.")
@click.option("--dsm", "dsm_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Also fuse the predictions into a DSM and compare it with this one (from `whugen dsm`).")
@quiet_opt
def rednet_eval(data, checkpoint, split, n_views, interval_scale, max_d, max_tiles, device, report, dsm_file, quiet):
    """MAE (100-interval cut), < 0.6 m, < 3 intervals and completeness, per unit and overall; with --dsm,
    the predictions fused (winning-plane probability >= 0.05) against the scene's DSM over the flight's area
    (the ground footprint of the flight the set was cut from; the predicted area when that is unknown)."""
    import tempfile

    from ..formats.atomic import atomic_write_text
    from ..rednet.infer import evaluate
    from ..rednet.metrics import format_table

    with tempfile.TemporaryDirectory(prefix="whugen-eval-") as tmp:
        res = evaluate(data, checkpoint=checkpoint, split=split, n_views=n_views, interval_scale=interval_scale,
                       max_d=max_d, max_tiles=max_tiles, device=device, progress=bars(quiet),
                       output=tmp if dsm_file else None)
        click.echo(format_table(res["rows"], f"RED-Net on {data}"))
        out = {"rows": res["rows"], "tiles": res["tiles"]}
        if dsm_file:
            from pathlib import Path

            from ..steps.fuse import _scene_geo, compare_dsm, flight_area, fuse_points
            P, _, summ = fuse_points(data, depths=tmp, min_views=2, stride=1)
            _, origin = _scene_geo(Path(data))
            cmp = compare_dsm(P, dsm_file, area_xy_local=flight_area(Path(data)), origin=origin)
            out["dsm"] = {**cmp, "fused_points": summ["points"]}
            click.echo(f"fused DSM against {dsm_file}: MAE {cmp['mae_m']:.3f} m, RMSE {cmp['rmse_m']:.3f} m, "
                       f"< 0.6 m {cmp['within_0.6m']:.1%}, completeness {cmp['completeness']:.1%} of "
                       f"{cmp['cells']:,} cells of the flight's area")
    if report:
        atomic_write_text(report, json.dumps(out, indent=1))


@click.command("validate")
@click.argument("data", type=click.Path(exists=True, file_okay=False))
@inference_options
@click.option("--quiet", is_flag=True, help="Print the verdict only.")
def validate(data, checkpoint, split, n_views, interval_scale, max_d, max_tiles, device, quiet):
    """Run the bundled RED-Net on a multi-view set; exits 1 when its numbers say the set is broken.

    Writes DATA/validate_report.json and DATA/validate_errors.png (the worst tiles' error maps)."""
    from ..rednet.infer import validate as run_validate

    res = run_validate(data, checkpoint=checkpoint, split=split, n_views=n_views, interval_scale=interval_scale,
                       max_d=max_d, max_tiles=max_tiles or 6, device=device, progress=bars(quiet))
    if not quiet:
        click.echo(res["table"])
        click.echo(f"error maps: {res['error_map_png']}")
    a = res["rows"]["all"]
    if res.get("judged") is False:
        click.echo(f"validate: not judged: {res['why']} ({100 * a['acc_0.6m']:.1f} % below 0.6 m, MAE "
                   f"{a['mae_m']:.3f} m); `whugen check` judges the set's geometry")
    elif res["ok"]:
        click.echo(f"validate: pass ({100 * a['acc_0.6m']:.1f} % below 0.6 m, MAE {a['mae_m']:.3f} m)")
    else:
        click.echo(f"validate: FAIL: the dataset looks broken ({100 * a['acc_0.6m']:.1f} % below 0.6 m, "
                   f"MAE {a['mae_m']:.3f} m; a sound set gives > {100 * res['thresholds']['acc_0.6m_min']:.0f} %)")
        sys.exit(1)
