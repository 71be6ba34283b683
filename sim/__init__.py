"""The simulated wheelchair: PyBullet scenes, occupancy, chair, controller, teleop, episodes."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys

__all__ = ["import_pybullet", "pybullet_data_path", "quiet_c_output"]


@contextlib.contextmanager
def quiet_c_output():
    """Send what C code prints to stdout and stderr (PyBullet's banner, its URDF parser's
    complaints) to /dev/null for the duration, so a command's output stays its own."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            try:
                yield
            finally:
                ctypes.CDLL(None).fflush(None)  # what C buffered goes to /dev/null too
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)


def import_pybullet():
    """Import pybullet without the build banner it prints from C at import time."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    with quiet_c_output():
        import pybullet
    return pybullet


def pybullet_data_path() -> str:
    """The folder of pybullet_data's models (importing it does not import pybullet)."""
    import pybullet_data

    return pybullet_data.getDataPath()
