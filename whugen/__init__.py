"""whugen: WHU-style synthetic aerial MVS and stereo datasets from textured 3D city models."""
__version__ = "0.1.0"


class WhugenError(Exception):
    """A user-facing error: bad input, an unwritable output, a scene the flight cannot see.

    The message is one line and names the file or parameter at fault; the CLI prints it and exits 2.
    """
