"""Property-based fuzzing of the scenario loader and the demonstration CSV reader.

Any input must give either a valid object or the one-line input error the CLI prints, never
another exception. Inputs are shipped files after random edits: byte edits, and edits of the
parsed document (a value replaced, removed, added or repeated) written back as TOML.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from hfnav.sim.demo_csv import REQUIRED, read_demo_csv
from hfnav.sim.learning import load_demos
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import NAME_PATTERN, load_scenario
from hfnav.sim.transform import dump_toml
from tests.conftest import SCENARIOS, mutated_bytes, one_line_error_naming_a_file

# About 8 s each: in `make test` (and CI), not in the quick developer loop of `make test-fast`.
pytestmark = pytest.mark.slow

# A grid-only scenario with cell demonstrations, a scene of walls with CSV demonstrations, one with
# pybullet_data models, one on a ROS map, and one that takes its scene from another file.
BASES = ("paper_wall", "office", "lounge", "sandbox", "office_return")
BASE_DOCS = {name: tomllib.loads((SCENARIOS / f"{name}.toml").read_text()) for name in BASES}


def _keys(doc, out: set) -> set:
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.add(k)
            _keys(v, out)
    elif isinstance(doc, list):
        for v in doc:
            _keys(v, out)
    return out


KNOWN_KEYS = sorted(set().union(*(_keys(tomllib.loads(p.read_text()), set()) for p in SCENARIOS.glob("*.toml"))))
SCALARS = st.one_of(
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(
        [10**400, "", ".", "..", "../x", "/tmp", "a\x00b", "n" * 300, "demos/office_keep_right.csv", "train"]
    ),
)


def _containers(inner):
    return st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(KNOWN_KEYS), inner, max_size=3)


VALUES = st.recursive(SCALARS, _containers, max_leaves=8)


def _slots(doc, path=()):
    """Every (container, key) in a parsed document, depth first."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc)
    for k, v in items:
        yield doc, k
        if isinstance(v, (dict, list)):
            yield from _slots(v, (*path, k))


@st.composite
def edited_document(draw) -> tuple[str, dict]:
    import copy

    name = draw(st.sampled_from(BASES))
    doc = copy.deepcopy(BASE_DOCS[name])
    for _ in range(draw(st.integers(1, 3))):
        slots = list(_slots(doc))
        container, key = draw(st.sampled_from(slots))
        op = draw(st.sampled_from(("replace", "remove", "add", "repeat", "scale")))
        if op == "replace":
            container[key] = draw(VALUES)
        elif op == "remove":
            del container[key]
        elif op == "add":
            target = container[key] if isinstance(container[key], dict) else doc
            target[draw(st.sampled_from(KNOWN_KEYS))] = draw(VALUES)
        elif op == "repeat" and isinstance(container, list):
            container.insert(key, copy.deepcopy(container[key]))
        elif op == "scale" and isinstance(container[key], (int, float)) and not isinstance(container[key], bool):
            container[key] = container[key] * draw(st.sampled_from((-1, 0, 1e-9, 1e6, 1e300, math.nan)))
    return name, doc


def _folder(tmp_path: Path) -> Path:
    """A folder beside which a fuzzed scenario finds the shipped demonstrations, maps and scenes."""
    folder = tmp_path / "scenarios"
    if not folder.exists():
        folder.mkdir()
        for entry in SCENARIOS.iterdir():
            (folder / entry.name).symlink_to(entry)
    return folder


def _check_scenario(path: Path) -> None:
    try:
        scenario = load_scenario(path)
        assert NAME_PATTERN.fullmatch(scenario.name)
        event("loaded")
        if scenario.grid_only:
            problem = build_problem(scenario)
            assert problem.cspace.shape == problem.grid.shape == problem.goal.shape
            assert problem.goal.any() and not (problem.goal & problem.cspace.occupied).any()
            for role in ("train", "heldout"):
                for demo in load_demos(problem, role):
                    assert np.isfinite(demo.xy_m).all() and demo.xy_m.shape[1] == 2
            event("posed as a problem")
    except Exception as exc:  # the property is which exceptions escape
        if not one_line_error_naming_a_file(exc):
            raise
        event(f"refused: {type(exc).__name__}")


@given(edited=edited_document())
@settings(max_examples=400)
def test_an_edited_scenario_loads_or_is_refused_in_one_line(tmp_path, edited):
    name, doc = edited
    path = _folder(tmp_path) / "fuzzed.toml"
    path.write_text(dump_toml(doc))
    _check_scenario(path)


@given(data=st.data())
@settings(max_examples=400)
def test_a_scenario_with_byte_edits_loads_or_is_refused_in_one_line(tmp_path, data):
    base = (SCENARIOS / f"{data.draw(st.sampled_from(BASES))}.toml").read_bytes()
    path = _folder(tmp_path) / "fuzzed.toml"
    path.write_bytes(data.draw(mutated_bytes(base)))
    _check_scenario(path)


DEMO_CSV = b"".join((SCENARIOS / "demos" / "office_keep_right.csv").read_bytes().splitlines(keepends=True)[:40])
CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(2**70), 2**70).map(str),
    st.text(alphabet="0123456789.eE+-naif ,\"'\x00", max_size=8),
)


@st.composite
def generated_csv(draw) -> bytes:
    names = draw(st.lists(st.sampled_from((*REQUIRED, "v_mps", "", "t_s", "x")), min_size=1, max_size=7))
    rows = draw(st.lists(st.lists(CELLS, min_size=len(names) - 1, max_size=len(names) + 1), max_size=6))
    comments = draw(st.lists(st.text(max_size=20), max_size=3))
    lines = [f"# {c}" for c in comments] + [",".join(names)] + [",".join(r) for r in rows]
    return "\n".join(lines).encode("utf-8", "surrogatepass")


@pytest.mark.parametrize("source", ["edited", "generated"])
@given(data=st.data())
@settings(max_examples=400)
def test_any_demonstration_csv_reads_or_is_refused_in_one_line(tmp_path, source, data):
    path = tmp_path / "demo.csv"
    path.write_bytes(data.draw(mutated_bytes(DEMO_CSV) if source == "edited" else generated_csv()))
    try:
        rec = read_demo_csv(path)
    except Exception as exc:
        if not one_line_error_naming_a_file(exc):
            raise
        event(f"refused: {type(exc).__name__}")
        return
    event("read")
    assert all(name in rec.columns for name in REQUIRED)
    assert rec.xy_m.ndim == 2 and rec.xy_m.shape[1] == 2 and len(rec.xy_m) >= 2
    assert np.isfinite(rec.xy_m).all() and (np.diff(rec.t_s) > 0).all()


def test_a_csv_s_byte_order_mark_is_read_past_and_doubled_or_underscored_columns_are_refused(tmp_path):
    from hfnav.sim.demo_csv import DemoCsvError

    body = "t_s,x_m,y_m,yaw_rad\n0,1,2,0\n1,2,2,0\n"
    (tmp_path / "bom.csv").write_text("\ufeff" + body, encoding="utf-8")
    rec = read_demo_csv(tmp_path / "bom.csv")
    np.testing.assert_array_equal(rec.columns["t_s"], [0.0, 1.0])
    (tmp_path / "twice.csv").write_text("t_s,x_m,y_m,yaw_rad,x_m\n0,1,2,0,99\n1,2,2,0,99\n")
    with pytest.raises(DemoCsvError, match="twice.csv: column x_m is given twice"):
        read_demo_csv(tmp_path / "twice.csv")
    (tmp_path / "under.csv").write_text("t_s,x_m,y_m,yaw_rad\n0,2_5,2,0\n1,2,2,0\n")
    with pytest.raises(DemoCsvError, match="under.csv: data row 1 has a non-numeric value"):
        read_demo_csv(tmp_path / "under.csv")
