"""`whugen run` and `whugen demo`."""
from __future__ import annotations

import sys
from pathlib import Path

import click

from .. import WhugenError
from .options import bars, executor, executor_options, force_opt, overwrite_opt, quiet_opt, say


@click.command("run")
@click.argument("recipe", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True)
@executor_options
@overwrite_opt
@force_opt
@click.option("--dry-run", is_flag=True, help="Print what each step would write (and the free space); write nothing.")
@click.option("--keep", default=None, metavar="LIST",
              help="What stays, comma-separated: fullsize, mvs, stereo, layers (default: the recipe's keep:, else "
                   "all). Without fullsize the run renders and cuts the set block by block and removes each "
                   "frame once its units and pairs are cut: the disk holds the kept sets and two blocks.")
@quiet_opt
def run(recipe, output, jobs, scheduler, dask_local, overwrite, force, dry_run, keep, quiet):
    """Run every step of a YAML recipe (scene, plan, render, crop, stereo, check), resuming.

    Recipes shipped with whugen (demo.yaml, whu.yaml) can be named without a path. Before any work the bytes
    each step will write are estimated and a run that cannot fit the free space is refused (--force starts
    it anyway); --dry-run prints the estimate and stops. --keep mvs,stereo keeps no full-size set: the disk
    then needs the kept sets and a few blocks of frames."""
    from ..recipe import estimate_recipe, load_recipe, parse_recipe, run_recipe

    rc = load_recipe(recipe)
    if keep is not None:        # the command line's keep, over the recipe's
        rc = parse_recipe({**rc.data, "keep": keep}, rc.source)
    if dry_run:
        est = estimate_recipe(rc, output, overwrite=overwrite)
        click.echo(f"{output}: {est.summary(output)}")
        for ln in est.lines():
            click.echo(ln)
        from ..disk import folder_bytes
        reclaim = folder_bytes(output) if overwrite and Path(output).is_dir() else 0
        try:            # what the run itself would say before any work
            est.check_fits(output, force, "this recipe", reclaim)
        except WhugenError as e:
            click.echo(f"the run would be refused: {e}")
            sys.exit(1)
        click.echo("the run fits" + (" (with --force it starts whatever the estimate)" if force else ""))
        return
    res = run_recipe(rc, output, executor=executor(jobs, scheduler, dask_local, rc.jobs), progress=bars(quiet),
                     overwrite=overwrite, force=force)
    say(f"{output}: done in {res['seconds']:.0f} s; checks " +
        ", ".join(f"{k} {'pass' if v else 'FAIL'}" for k, v in res["checks"].items()))
    if not res["ok"]:
        sys.exit(1)


@click.command()
@click.option("-o", "--output", type=click.Path(file_okay=False), default="whugen-demo", show_default=True)
@click.option("--seed", type=int, default=None, help="Town seed (default: the recipe's, 0).")
@executor_options
@click.option("--look", type=click.Choice(["aerial", "flat"]), default="aerial", show_default=True,
              help="aerial: the town sunlit (135, 45) with varied materials and crowns; flat: unlit, repeating "
                   "materials (the town before the aerial look).")
@click.option("--no-validate", is_flag=True, help="Skip the closing `whugen validate` (RED-Net).")
@quiet_opt
def demo(output, seed, jobs, scheduler, dask_local, look, no_validate, quiet):
    """Run recipes/demo.yaml: the default town, 3 strips of 5 full-size images, crop, stereo and check."""
    from ..demo import run_demo

    res = run_demo(output, seed=seed, executor=executor(jobs, scheduler, dask_local), progress=bars(quiet),
                   validate=not no_validate, look=look)
    say(f"demo done in {res['seconds']:.0f} s: {output}/mvs, {output}/stereo, {res['contact_sheet']}")
    if not res["ok"]:
        sys.exit(1)
