"""The whugen command line: one module per command (as rasterio's `rio`), each a few lines over a library call.

Messages go through :mod:`logging` (``-v`` for more, ``-q`` or a command's ``--quiet`` for errors only);
progress bars are tqdm bars on stderr fed by the library's progress callbacks. Errors are one line on
stderr (``whugen: error: ...``) with exit code 2 for bad input; the library itself never prints or exits.
Third-party commands register through the ``whugen.commands`` entry-point group.
"""
from __future__ import annotations

import logging
import signal
import sys

import click

from .. import WhugenError, __version__


class _Stderr(logging.Handler):
    """Messages to whatever sys.stderr is when they are emitted; warnings as 'whugen: warning: ...'."""

    def emit(self, record):
        try:
            msg = record.getMessage()
            if record.levelno >= logging.WARNING:
                msg = f"whugen: {record.levelname.lower()}: {msg}"
            sys.stderr.write(msg + "\n")
            sys.stderr.flush()
        except Exception:  # noqa: BLE001 - logging must never raise
            self.handleError(record)


def setup_logging(level=logging.INFO) -> None:
    log = logging.getLogger("whugen")
    if not any(isinstance(h, _Stderr) for h in log.handlers):
        log.addHandler(_Stderr())
        log.propagate = False
    log.setLevel(level)


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="whugen")
@click.option("-v", "--verbose", count=True, help="More messages (-vv: debugging).")
@click.option("-q", "--quiet", "quiet", is_flag=True, help="Errors only, no progress bars.")
def cli(verbose, quiet):
    """whugen: WHU-style synthetic aerial MVS and stereo datasets from textured 3D city models.

    Steps: scene -> plan -> render -> (crop, stereo, check). `whugen demo` runs them on the built-in town.
    """
    setup_logging(logging.WARNING if quiet else logging.DEBUG if verbose > 1 else logging.INFO)


def _register():
    from .dataset import check, crop, export, fuse, preview, stereo
    from .plan import plan
    from .rednet import rednet, validate
    from .render import render, sample
    from .run import demo, run
    from .scene import dsm, scene
    from .view import view

    for cmd in (scene, dsm, view, plan, render, sample, crop, stereo, fuse, check, export, preview, run, rednet, validate, demo):
        cli.add_command(cmd)
    try:
        from importlib.metadata import entry_points
        for ep in entry_points(group="whugen.commands"):
            try:
                cli.add_command(ep.load(), ep.name)
            except Exception as e:  # noqa: BLE001 - a broken plugin must not break whugen
                logging.getLogger("whugen").warning(f"plugin command {ep.name!r} could not be loaded: {e}")
    except Exception:  # noqa: BLE001  pragma: no cover
        pass


_register()


class Terminated(KeyboardInterrupt):
    """SIGTERM: ends the run like Ctrl-C (steps stop their workers and release their folders on the way out)."""


def _on_terminate(signum, frame):
    raise Terminated


def main(argv=None):
    setup_logging()
    signal.signal(signal.SIGTERM, _on_terminate)
    from .options import close_bars
    try:
        try:
            rv = cli.main(args=argv, prog_name="whugen", standalone_mode=False)
        finally:
            close_bars()
    except (click.exceptions.Abort, KeyboardInterrupt) as e:
        term = isinstance(e, Terminated) or isinstance(e.__cause__, Terminated)     # click wraps it in Abort
        click.echo(f"whugen: {'terminated' if term else 'interrupted'}; the finished work is kept and a re-run "
                   "resumes", err=True)
        sys.exit(143 if term else 130)
    except click.UsageError as e:
        hint = f" (see 'whugen {e.ctx.command_path.split(' ', 1)[1]} --help')" if e.ctx and " " in e.ctx.command_path else ""
        click.echo(f"whugen: error: {e.format_message()}{hint}", err=True)
        sys.exit(2)
    except click.ClickException as e:
        click.echo(f"whugen: error: {e.format_message()}", err=True)
        sys.exit(e.exit_code)
    except WhugenError as e:
        click.echo(f"whugen: error: {e}", err=True)
        sys.exit(2)
    except OSError as e:
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        click.echo(f"whugen: error: {where}{e.strerror or e}", err=True)
        sys.exit(2)
    sys.exit(rv if isinstance(rv, int) else 0)
