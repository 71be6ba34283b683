"""Shared fixtures: seeded random problems and paths to shipped data."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
EPIC = SCENARIOS / "maps" / "epic"

# A 10x6-cell scenario at 1 m per cell with an interior pillar, its goal marked in the drawing.
TINY_GRID_SCENARIO = """name = "tiny"
[grid]
resolution_m = 1.0
cells = \"\"\"
##########
#........#
#...##...#
#...##.G.#
#........#
##########
\"\"\"
[task]
start_xy_m = [2.5, 2.5]
"""


def random_problem(rng: np.random.Generator, *, rows=None, cols=None, density=None, n_goals=None, t_max=6.0):
    """A random occupancy grid with goals and parameters |t| <= t_max."""
    rows = rows or int(rng.integers(6, 40))
    cols = cols or int(rng.integers(6, 40))
    density = rng.uniform(0.0, 0.4) if density is None else density
    occ = rng.random((rows, cols)) < density
    free = np.argwhere(~occ)
    if len(free) == 0:
        occ[0, 0] = False
        free = np.argwhere(~occ)
    n_goals = n_goals or int(rng.integers(1, 4))
    goal = np.zeros_like(occ)
    for k in rng.choice(len(free), size=min(n_goals, len(free)), replace=False):
        goal[tuple(free[k])] = True
    params = rng.uniform(-t_max, t_max, (3, rows, cols))
    return occ, goal, params


def split_grid() -> tuple[np.ndarray, np.ndarray]:
    """A 5x9 grid cut in two by a wall in column 4, with its goal at (2, 1) on the left."""
    occ = np.zeros((5, 9), bool)
    occ[:, 4] = True
    goal = np.zeros_like(occ)
    goal[2, 1] = True
    return occ, goal


def central_differences(f, theta: np.ndarray, indices, step: float) -> np.ndarray:
    """Central-difference estimates of d f / d theta[k] for each k in ``indices``; f returns a float."""
    out = []
    for k in indices:
        e = np.zeros_like(theta)
        e[k] = step
        out.append((f(theta + e) - f(theta - e)) / (2.0 * step))
    return np.array(out)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


# Property-based tests: seeded (derandomised), no example database left in the clone, and no
# per-example deadline on a shared machine; each test sets its own example budget.
settings.register_profile(
    "hfnav",
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
)
# HFNAV_HYPOTHESIS=explore draws new random cases on each run (pass --hypothesis-seed to repeat one).
settings.register_profile("explore", parent=settings.get_profile("hfnav"), derandomize=False)
settings.load_profile(os.environ.get("HFNAV_HYPOTHESIS", "hfnav"))

# Tokens that break parsers: numbers at the edges of float, path tricks, quotes and separators.
HOSTILE_TOKENS = (
    b"nan", b"inf", b"-inf", b"-1", b"0", b"1e400", b"-1e-400", b"99999999999999999999999", b"true",
    b"\x00", b"\xff\xfe", b'"', b"'", b"[", b"]", b"{", b"=", b",", b":", b"\n", b"\r\n", b"#",
    b"..", b"/", b"../../x", b"\xe2\x80\xae", b"\t", b" " * 40, b"7" * 5000,
)  # fmt: skip


@st.composite
def mutated_bytes(draw, base: bytes, *, max_edits: int = 4) -> bytes:
    """``base`` after 1..max_edits random byte edits: overwrite, delete, insert, truncate, repeat."""
    data = bytearray(base)
    for _ in range(draw(st.integers(1, max_edits))):
        n = len(data)
        i = draw(st.integers(0, n))
        op = draw(st.sampled_from(("overwrite", "delete", "insert", "token", "truncate", "repeat")))
        if op == "overwrite" and n:
            data[min(i, n - 1)] = draw(st.integers(0, 255))
        elif op == "delete":
            del data[i : i + draw(st.integers(1, 64))]
        elif op == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif op == "token":
            data[i:i] = draw(st.sampled_from(HOSTILE_TOKENS))
        elif op == "truncate":
            del data[i:]
        elif op == "repeat":
            data[i:i] = data[i : i + draw(st.integers(1, 256))]
    return bytes(data)


def one_line_error_naming_a_file(exc: BaseException) -> bool:
    """What the CLI prints for an input error: one non-empty line that names the file at fault (by
    its path or its name)."""
    from hfnav.tools.cli import input_errors

    text = str(exc)
    return (
        isinstance(exc, input_errors())
        and bool(text.strip())
        and "\n" not in text
        and "\r" not in text
        and re.search(r"/|\.(toml|csv|yaml|yml|pgm|png|npz|urdf|script)\b", text) is not None
    )
