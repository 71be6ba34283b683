"""The simulated wheelchair: PyBullet scenes, occupancy, chair, controller, teleop, episodes."""

from __future__ import annotations

import ctypes
import os
import sys


def import_pybullet():
    """Import pybullet without the build banner it prints from C at import time."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            import pybullet

            # The banner may sit in C's stdio buffer: flush it into /dev/null before restoring.
            ctypes.CDLL(None).fflush(None)
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
    return pybullet
