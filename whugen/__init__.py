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
