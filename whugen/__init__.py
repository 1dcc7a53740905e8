"""whugen: WHU-style synthetic aerial MVS and stereo datasets from textured 3D city models.

The package is a stack of floors (docs/architecture.md): a module imports its own package and the floors
below, never one above, and no two modules import each other. From the ground up: this module (the error);
camera, depthgeom, buffers, settings; lens, rig, rectify; formats/; scene/, flight, manifest, parallel,
report; render/; dataset/; rednet/, camsource, view, preview; steps/; recipe; demo; cli/.
tests/test_house.py holds the code to it.
"""
__version__ = "0.1.0"


class WhugenError(Exception):
    """A user-facing error: bad input, an unwritable output, a scene the flight cannot see.

    The message is one line and names the file or parameter at fault; the CLI prints it and exits 2.
    """


def require_extra(module: str, purpose: str, extra: str, also: str = ""):
    """Import the optional ``module`` (e.g. "open3d"), or a one-line error that ``purpose`` needs it and
    names the extra that brings it (``pip install 'whugen[EXTRA]'``, and ``also``): called before any work,
    so a missing library is said before minutes are spent."""
    import importlib
    try:
        return importlib.import_module(module)
    except ImportError:
        raise WhugenError(f"{purpose} needs {module}: pip install 'whugen[{extra}]'" + (f" ({also})" if also else "")) \
            from None
