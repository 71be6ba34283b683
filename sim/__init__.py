"""The simulated wheelchair: PyBullet scenes, occupancy, chair, controller, teleop, episodes."""

from __future__ import annotations

import os
import sys


def import_pybullet():
    """Import pybullet without its build banner, which it prints to the C-level stdout."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            import pybullet
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return pybullet
