"""Hostile input through the real command line: every case is refused with exit 2, exactly one line on
stderr naming the problem, no traceback, nothing written (and no temporary file left), or handled.

The cases run the command's own ``main()`` in this process (fast); signals, concurrency and worker
lifetimes, which need real processes, are at the end.
"""

from __future__ import annotations

import io
import json
import os
import signal
import struct
import subprocess
import sys
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from hfnav.tools.cli import main
from tests.conftest import ROOT, SCENARIOS, TINY_GRID_SCENARIO

GRID = TINY_GRID_SCENARIO
SCENE = """name = "room"
[[scene.walls]]
from_xy_m = [0.0, 0.0]
to_xy_m = [4.0, 0.0]
[[scene.walls]]
from_xy_m = [4.0, 0.0]
to_xy_m = [4.0, 3.0]
[task]
start_xy_m = [1.0, 1.5]
goal_xy_m = [3.0, 1.5]
"""
CHILD = 'name = "child"\n[scene]\nfrom = "room.toml"\n[task]\nstart_xy_m = [1.0, 1.5]\ngoal_xy_m = [3.0, 1.5]\n'
ON_MAP = 'name = "onmap"\n[scene]\nmap = "m.yaml"\n[task]\nstart_xy_m = [0.5, 0.5]\ngoal_xy_m = [2.0, 1.0]\n'
DEMO = "# hfnav demonstration\nt_s,x_m,y_m,yaw_rad\n0,2.5,1.5,0\n1,4.5,1.5,0\n2,6.5,1.5,0\n3,7.5,2.5,0\n"


def _png_header_only(path: Path, width: int, height: int) -> None:
    """A PNG whose header claims ``width`` x ``height`` pixels, with almost no pixel data."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")
    )


def _ros_map(tmp: Path, yaml_text: str | None = None, name: str = "m") -> Path:
    Image.fromarray(np.full((20, 30), 254, np.uint8), mode="L").save(tmp / f"{name}.pgm")
    yaml = tmp / f"{name}.yaml"
    yaml.write_text(yaml_text or f"image: {name}.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\n")
    return yaml


def _profile_npz(tmp: Path, name: str, **arrays) -> Path:
    header = {
        "format": np.array("hfnav-profile"), "version": np.array(2), "kind": np.array("cells-axis"),
        "grid_shape": np.array([6, 10]), "grid_resolution_m": np.array(1.0), "grid_origin_xy_m": np.array([0.0, 0.0]),
        "grid_occupancy_sha256": np.array(""), "provenance": np.array("{}"), "data_params": np.zeros((3, 6, 10)),
    }  # fmt: skip
    buf = io.BytesIO()
    np.savez(buf, **{**header, **arrays})
    path = tmp / name
    path.write_bytes(buf.getvalue())
    return path


def _profile_with_member_header(tmp: Path, name: str, member: str, descr: str) -> Path:
    """A profile whose member ``member`` declares type ``descr`` in its header, with little data
    behind it: what the header asks for would be gigabytes."""
    good = _profile_npz(tmp, f"good_{name}")
    buf = io.BytesIO()
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(buf, "w") as dst:
        for info in src.infolist():
            if info.filename != f"{member}.npy":
                dst.writestr(info, src.read(info))
        npy = io.BytesIO()
        np.lib.format.write_array_header_1_0(npy, {"descr": descr, "fortran_order": False, "shape": ()})
        dst.writestr(f"{member}.npy", npy.getvalue() + b"\0" * 4096)
    path = tmp / name
    path.write_bytes(buf.getvalue())
    return path


def _features_profile(tmp: Path, name: str, **spec) -> Path:
    """A direction-aware features profile with default weights and the spec values ``spec``."""
    from hfnav.planner.travel import TravelModel, TravelSpec

    d = TravelSpec()
    arrays = TravelModel(np.zeros(d.n_even), np.zeros(d.n_odd), np.zeros(d.n_even)).to_arrays()
    arrays.update({k: np.asarray(v) for k, v in spec.items()})
    return _profile_npz(tmp, name, kind=np.array("features"), **{f"data_{k}": v for k, v in arrays.items()})


def _long_field_demo(tmp: Path) -> str:
    (tmp / "wide.csv").write_text('t_s,x_m,y_m,yaw_rad\n0,2.5,2.5,0\n1,3.5,2.5,"' + "1" * 200_000 + '"\n')
    return scenario(tmp, GRID + '[[demos]]\nfile = "wide.csv"\n')


def _place_vector_profile(tmp: Path, place_xy: np.ndarray) -> Path:
    """A per-cell profile of the tiny grid whose place vector is ``place_xy``."""
    residual = np.zeros((2, 6, 10))
    return _profile_npz(tmp, "pv.npz", kind=np.array("cells"), data_residual=residual, data_place_xy=place_xy)


def _far_demo(tmp: Path, x: str, y: str = "1.5", *, first: bool = False, grid: str = GRID) -> str:
    """A demonstration with one pose (its second, or its ``first``) at (x, y) m: far off the tiny
    grid, which is 10 m across. Until 2026-12-25 the cells to it were listed, for hours or terabytes."""
    poses = ["2.5,1.5", f"{x},{y}", "7.5,2.5"]
    if first:
        poses[:2] = poses[1::-1]
    rows = "".join(f"{k},{xy},0\n" for k, xy in enumerate(poses))
    (tmp / "far.csv").write_text(f"# hfnav demonstration\nt_s,x_m,y_m,yaw_rad\n{rows}")
    return scenario(tmp, grid + '[[demos]]\nfile = "far.csv"\n')


def _scene_with_urdf(tmp: Path) -> str:
    """The room with a URDF model beside it whose visual is the mesh file ``table.obj``."""
    mesh = '<geometry><mesh filename="table.obj"/></geometry>'
    (tmp / "table.urdf").write_text(f'<robot name="t"><link name="l"><visual>{mesh}</visual></link></robot>\n')
    (tmp / "table.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    return scenario(
        tmp, SCENE + '[[scene.models]]\nurdf = "table.urdf"\nposition_m = [2.0, 1.5, 0.0]\n', "furnished.toml"
    )


def _still_demo(tmp: Path) -> str:
    (tmp / "still.csv").write_text("# hfnav demonstration\nt_s,x_m,y_m,yaw_rad\n0,2.5,1.5,0\n1,2.5,1.5,0\n")
    return scenario(tmp, GRID + '[[demos]]\nfile = "still.csv"\n')


def _setup(tmp: Path) -> dict:
    """The files the cases refer to; returns named paths."""
    (tmp / "tiny.toml").write_text(GRID)
    (tmp / "room.toml").write_text(SCENE)
    (tmp / "demo.csv").write_text(DEMO)
    (tmp / "s.script").write_text("0.0 set 0.2 0.0\n0.5 quit\n")
    (tmp / "out").mkdir()
    os.mkfifo(tmp / "fifo")
    os.symlink(tmp / "loop_b", tmp / "loop_a.toml")
    os.symlink(tmp / "loop_a.toml", tmp / "loop_b")
    (tmp / "binary.yaml").write_bytes(bytes(range(256)) * 4)
    _ros_map(tmp)
    _png_header_only(tmp / "huge.png", 20000, 20000)
    big = np.full((2000, 2000), 150, np.uint8)
    big[1000, 1000] = 255
    Image.fromarray(big).save(tmp / "big.png")
    return {k: str(tmp / v) for k, v in {"tiny": "tiny.toml", "room": "room.toml", "out": "out"}.items()}


def scenario(tmp: Path, text: str, name: str = "s.toml") -> str:
    (tmp / name).write_text(text)
    return str(tmp / name)


def tiny(**replace) -> str:
    text = GRID
    for old, new in replace.items():
        text = text.replace(old, new)
    return text


def existing(name: str, make):
    """A case whose output ``name`` (relative to the case folder) exists before it runs."""

    def argv(t: Path):
        (t / name).write_text("kept\n")
        return make(t)

    return argv


def with_profile(make):
    """A case running the tiny scenario with the profile ``make(tmp)`` writes."""
    return lambda t: ["run", t / "tiny.toml", "--out", t / "out", "--profile", make(t)]


def run_with(text: str, name: str = "s.toml"):
    """A case that runs the scenario ``text``, saved as ``name``, into ``<tmp>/out``."""
    return lambda t: ["run", scenario(t, text, name), "--out", t / "out"]


def learn_with(text: str, name: str = "s.toml"):
    """A case that learns from the scenario ``text``, saved as ``name``, into ``<tmp>/out/p.npz``."""
    return lambda t: ["learn", scenario(t, text, name), "--out", t / "out" / "p.npz"]


def teleop_tiny(*extra: str):
    """A case that records teleop on the shared tiny scenario into ``<tmp>/out/d.csv``."""
    return lambda t: ["teleop", t / "tiny.toml", "--out", t / "out" / "d.csv", *extra]


def assist_eval(t: Path, *extra: str):
    """``hfnav assist-eval`` on the shared tiny scenario into ``<tmp>/out/e.json``."""
    argv = ["assist-eval", t / "tiny.toml", "--out", t / "out" / "e.json", *extra]
    return argv if "--user" in extra else [*argv, "--user", "tremor"]


# Each case: (id, a function of the temporary folder returning argv, words the one line must hold).
CASES = [
    # -- output names and overwrites --------------------------------------------------------
    ("name with ..", run_with(tiny(tiny="../../escape")), ["'name'"]),
    (
        "absolute name",
        run_with(GRID.replace('"tiny"', '"/tmp/abs"')),
        ["'name'"],
    ),
    (
        "name with NUL",
        run_with(GRID.replace('"tiny"', '"a\\u0000b"')),
        ["'name'"],
    ),
    (
        "300-character name",
        run_with(GRID.replace('"tiny"', '"' + "n" * 300 + '"')),
        ["'name'"],
    ),
    ("name '.'", run_with(GRID.replace('"tiny"', '"."')), ["'name'"]),
    (
        "demo pose 1e9 m away",
        lambda t: ["learn", _far_demo(t, "1e9"), "--out", t / "out" / "p.npz"],
        ["far.csv", "the demonstration passes through an obstacle"],
    ),
    (
        "demo pose 1e300 m away",
        lambda t: ["learn", _far_demo(t, "1e300"), "--out", t / "out" / "p.npz"],
        ["far.csv", "the demonstration"],
    ),
    (
        "demo starting 1e300 m away",
        lambda t: ["learn", _far_demo(t, "1e300", first=True), "--out", t / "out" / "p.npz"],
        ["far.csv", "leaves the map"],
    ),
    (
        "demo pose past float range in cells",  # 1.7e308 m on the room's 0.1 m cells
        lambda t: [
            "learn",
            _far_demo(t, "1.7e308", grid=SCENE),
            "--out",
            t / "out" / "p.npz",
        ],  # fmt: skip
        ["far.csv", "the demonstration"],
    ),
    (
        "demo pose at -1e15, -1e15",
        lambda t: ["run", _far_demo(t, "-1e15", "-1e15"), "--out", t / "out"],
        ["far.csv", "the demonstration"],
    ),
    ("demo cells 1e300 away", run_with(GRID + "[[demos]]\ncells_rc = [[1, 1], [1e300, 1]]\n"), ["demos[0]"]),
    ("empty demo file name", run_with(GRID + '[[demos]]\nfile = ""\n'), ["s.toml", "demos[0].file", "is empty"]),
    (
        "teleop .rrd as the csv",
        lambda t: ["teleop", t / "tiny.toml", "--out", t / "out" / "d.rrd", "--input", f"script:{t / 's.script'}"],
        ["two different outputs"],
    ),
    (
        "learn --out equals --rrd",
        lambda t: ["learn", t / "tiny.toml", "--out", t / "out" / "p.npz", "--rrd", t / "out" / "p.npz"],
        ["two different outputs"],
    ),
    ("output over an input", lambda t: ["learn", t / "tiny.toml", "--out", t / "tiny.toml"], ["input"]),
    (
        "--force over the [scene] from base",
        lambda t: ["learn", scenario(t, CHILD, "child.toml"), "--out", t / "room.toml", "--force"],
        ["room.toml", "is an input"],
    ),
    (
        "--force over the map's image",
        lambda t: ["learn", scenario(t, ON_MAP, "onmap.toml"), "--out", t / "m.pgm", "--force"],
        ["m.pgm", "is an input"],
    ),
    (
        "transform --force over the map's YAML",
        lambda t: [
            "transform",
            scenario(t, ON_MAP, "onmap.toml"),
            "--rotate-deg",
            "90",
            "--out",
            t / "m.yaml",
            "--force",
        ],  # fmt: skip
        ["m.yaml", "is an input"],
    ),
    (
        "bench --force over a shipped scenario",
        lambda t: ["bench", "--quick", "--out", SCENARIOS / "office.toml", "--force"],
        ["office.toml", "is an input"],
    ),
    (
        "an underscored number",
        lambda t: ["learn", t / "tiny.toml", "--out", t / "out" / "p.npz", "--max-evaluations", "1_0"],
        ["--max-evaluations", "1_0"],
    ),
    (
        "--force over a URDF model's mesh",
        lambda t: ["learn", _scene_with_urdf(t), "--out", t / "table.obj", "--force"],
        ["table.obj", "is an input"],
    ),
    (
        "transform about a far pivot",
        lambda t: [
            "transform",
            t / "room.toml",
            "--rotate-deg",
            "180",
            "--about",
            "1e308",
            "1e308",
            "--out",
            t / "out" / "big.toml",
        ],  # fmt: skip
        ["--about", "pivot"],
    ),
    (
        "transform to a file name that is not a name",
        lambda t: ["transform", t / "room.toml", "--rotate-deg", "90", "--out", t / "out" / "a b.toml"],
        ["the file name of --out", "give --name"],
    ),
    ("output is a directory", lambda t: ["learn", t / "tiny.toml", "--out", t / "out"], ["not a regular file"]),
    ("output is a device", lambda t: ["learn", t / "tiny.toml", "--out", "/dev/null"], ["not a regular file"]),
    ("output is a FIFO", lambda t: ["learn", t / "tiny.toml", "--out", t / "fifo"], ["not a regular file"]),
    (
        "output folder under a file",
        lambda t: ["learn", t / "tiny.toml", "--out", t / "tiny.toml" / "deeper" / "p.npz"],
        ["cannot create the directory"],
    ),
    ("run --out is a file", lambda t: ["run", t / "tiny.toml", "--out", t / "tiny.toml"], ["not a directory"]),
    # -- special and oversized input files ------------------------------------------------------
    ("scenario is a FIFO", lambda t: ["learn", t / "fifo", "--out", t / "out" / "p.npz"], ["FIFO"]),
    ("scenario is a directory", lambda t: ["learn", t / "out", "--out", t / "out" / "p.npz"], ["directory"]),
    ("scenario is a symlink loop", lambda t: ["learn", t / "loop_a.toml", "--out", t / "out" / "p.npz"], ["loop"]),
    (
        "scenario is a device",
        lambda t: ["learn", "/dev/zero", "--out", t / "out" / "p.npz"],
        ["FIFO, socket or device"],
    ),
    ("scenario is binary", lambda t: ["learn", t / "binary.yaml", "--out", t / "out" / "p.npz"], ["not a text file"]),
    (
        "demo is a FIFO",
        learn_with(GRID + '[[demos]]\nfile = "fifo"\n'),
        ["FIFO"],
    ),
    ("map YAML is binary", lambda t: ["field", t / "binary.yaml", "--goal-xy-m", "1", "1"], ["not a text file"]),
    ("PNG header of 400 Mpx", lambda t: ["field", t / "huge.png"], ["huge.png", "more pixels than"]),
    (
        "map too large for memory",
        lambda t: ["field", t / "big.png", "--max-memory-gb", "0.5"],
        ["GB", "--max-memory-gb"],
    ),
    (
        "scene too large for memory",
        run_with(SCENE + "[grid]\nresolution_m = 0.01\nbounds_xy_m = [[0, 0], [500, 500]]\n"),
        ["cells", "more than"],
    ),
    # -- scenario values --------------------------------------------------------------------
    ("unknown occupancy method", run_with(SCENE + '[grid]\noccupancy = "exact"\n'), ["'grid.occupancy'", "centre"]),
    (
        "negative final approach",
        run_with(GRID + "[controller]\nfinal_approach_m = -1.0\n"),
        ["final_approach_m", "[0, 20]"],
    ),
    (
        "final approach not finite",
        run_with(GRID + "[controller]\nfinal_approach_m = nan\n"),
        ["final_approach_m", "finite"],
    ),
    ("model ray spacing of 0", run_with(SCENE + "[grid]\nmodel_sample_m = 0\n"), ["'grid.model_sample_m'", "> 0"]),
    ("model ray spacing as text", run_with(SCENE + '[grid]\nmodel_sample_m = "2 cm"\n'), ["'grid.model_sample_m'"]),
    (
        "unknown cells neither obstacle nor free",
        run_with('name = "m"\n[scene]\nmap = "m.yaml"\nunknown = "maybe"\n'),
        ["'scene.unknown'", "obstacle"],
    ),
    (
        "existing occupancy map without --force",
        existing("out/room_occupancy.yaml", run_with(SCENE)),
        ["room_occupancy.yaml", "--force"],
    ),
    (
        "infinite bounds",
        run_with(SCENE + "[grid]\nbounds_xy_m = [[0, 0], [inf, 5]]\n"),
        ["bounds_xy_m"],
    ),
    (
        "string in bounds",
        run_with(SCENE + '[grid]\nbounds_xy_m = [[0, 0], ["5", 5]]\n'),
        ["bounds_xy_m"],
    ),
    (
        "bool in bounds",
        run_with(SCENE + "[grid]\nbounds_xy_m = [[0, 0], [true, 5]]\n"),
        ["bounds_xy_m"],
    ),
    (
        "three bounds corners",
        run_with(SCENE + "[grid]\nbounds_xy_m = [[0, 0], [4, 4], [5, 5]]\n"),
        ["bounds_xy_m"],
    ),
    (
        "string in cells_rc",
        learn_with(GRID + '[[demos]]\ncells_rc = [[2, 2], ["3", 3]]\n'),
        ["cells_rc"],
    ),
    (
        "bool in cells_rc",
        learn_with(GRID + "[[demos]]\ncells_rc = [[2, 2], [true, 3]]\n"),
        ["cells_rc"],
    ),
    (
        "negative resolution",
        learn_with(tiny(**{"resolution_m = 1.0": "resolution_m = -1.0"})),
        ["resolution_m", "> 0"],
    ),
    (
        "bool resolution",
        learn_with(tiny(**{"resolution_m = 1.0": "resolution_m = true"})),
        ["resolution_m", "number"],
    ),
    (
        "float max_evaluations",
        learn_with(GRID + "[learn.optimizer]\nmax_evaluations = 2.5\n"),
        ["whole number"],
    ),
    (
        "unknown key",
        learn_with(GRID + "[task.extra]\nx = 1\n"),
        ["unknown key"],
    ),
    (
        "urdf is '.'",
        run_with(SCENE + '[[scene.models]]\nurdf = "."\n'),
        ["urdf"],
    ),
    (
        "urdf missing",
        run_with(SCENE + '[[scene.models]]\nurdf = "no/such.urdf"\n'),
        ["urdf"],
    ),
    (
        "floor above every obstacle",
        run_with(SCENE + "[grid]\nfloor_threshold_m = 100.0\n"),
        ["floor_threshold_m"],
    ),
    (
        "missing map",
        run_with(SCENE.replace("[[scene.walls]]", '[scene]\nmap = "gone.yaml"\n[[scene.walls]]', 1)),
        ["gone.yaml"],
    ),
    (
        "scene from a loop",
        run_with('name = "a"\n[scene]\nfrom = "a.toml"\n', "a.toml"),
        ["loop"],
    ),
    ("TOML syntax", run_with('name = "x"\n[task\n'), ["TOML syntax"]),
    (
        "start inside a wall",
        run_with(tiny(**{"start_xy_m = [2.5, 2.5]": "start_xy_m = [4.5, 2.5]"})),
        ["inside an obstacle"],
    ),
    (
        "demo never reaches the goal",
        learn_with(GRID + '[[demos]]\nfile = "short.csv"\n'),
        ["ends", "--accept-incomplete"],
    ),
    # -- map files --------------------------------------------------------------------------
    (
        "YAML negate 0.5",
        lambda t: [
            "field",
            _ros_map(t, "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0.5\n", "n"),
            "--goal-xy-m",
            "1",
            "1",
        ],
        ["negate"],
    ),
    (
        "YAML quoted resolution",
        lambda t: [
            "field",
            _ros_map(t, 'image: m.pgm\nresolution: "0.1"\norigin: [0, 0, 0]\n', "q"),
            "--goal-xy-m",
            "1",
            "1",
        ],
        ["resolution"],
    ),
    (
        "YAML image missing",
        lambda t: [
            "field",
            _ros_map(t, "image: gone.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", "g"),
            "--goal-xy-m",
            "1",
            "1",
        ],
        ["gone.pgm"],
    ),
    ("YAML not a mapping", lambda t: ["field", _ros_map(t, "- a\n- b\n", "l"), "--goal-xy-m", "1", "1"], ["mapping"]),
    (
        "YAML rotated origin",
        lambda t: [
            "field",
            _ros_map(t, "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n", "r"),
            "--goal-xy-m",
            "1",
            "1",
        ],
        ["rotated"],
    ),
    ("field goal off the map", lambda t: ["field", t / "m.yaml", "--goal-xy-m", "1e308", "1e308"], ["off the map"]),
    ("field no goal", lambda t: ["field", t / "m.yaml"], ["no goal"]),
    ("field not a map", lambda t: ["field", t / "tiny.toml"], ["expected a ROS map"]),
    # -- profiles ---------------------------------------------------------------------------
    (
        "empty npz",
        with_profile(lambda t: _npz_empty(t)),
        ["not an hfnav profile"],
    ),
    (
        "0-d grid shape",
        with_profile(lambda t: _profile_npz(t, "s.npz", grid_shape=np.array(5))),
        ["grid_shape"],
    ),
    (
        "params of 1e300",
        with_profile(lambda t: _profile_npz(t, "h.npz", data_params=np.full((3, 6, 10), 1e300))),
        ["1e6"],
    ),
    (
        "grid shape of fractions",
        with_profile(lambda t: _profile_npz(t, "f.npz", grid_shape=np.array([6.7, 10.2]))),
        ["grid_shape", "whole numbers"],
    ),
    (
        "version 1e300",
        with_profile(lambda t: _profile_npz(t, "v.npz", version=np.array(1e300))),
        ["version", "whole numbers"],
    ),
    (
        "provenance a JSON list",
        with_profile(lambda t: _profile_npz(t, "p.npz", provenance=np.array("[1, 2, 3]"))),
        ["provenance must be a JSON object"],
    ),
    (
        "provenance text of 2 GB",
        with_profile(lambda t: _profile_with_member_header(t, "u.npz", "provenance", "<U500000000")),
        ["provenance", "larger than any profile"],
    ),
    (
        "a member of raw bytes",
        with_profile(lambda t: _profile_with_member_header(t, "v.npz", "data_pad", "|V40000000")),
        ["data_pad", "numbers and text"],
    ),
    (
        "huge params header",
        with_profile(lambda t: _profile_npz(t, "g.npz", grid_shape=np.array([9000, 9000]))),
        ["shape"],
    ),
    (
        "features with NaN width",
        with_profile(lambda t: _features_nan(t)),
        ["NaN"],
    ),
    (
        "profile of another map",
        with_profile(lambda t: _other_map_profile(t)),
        ["another occupancy"],
    ),
    ("profile is a FIFO", with_profile(lambda t: t / "fifo"), ["FIFO"]),
    (
        "place vector of another shape",
        with_profile(lambda t: _place_vector_profile(t, np.zeros((2, 6, 11)))),
        ["data_place_xy", "(2, 6, 11)"],
    ),
    (
        "place vector of 1e300",
        with_profile(lambda t: _place_vector_profile(t, np.full((2, 6, 10), 1e300))),
        ["data_place_xy", "1e6"],
    ),
    # -- the declared hand -------------------------------------------------------------------
    ("handed not a bool", learn_with(GRID + '[learn]\nhanded = "no"\n'), ["learn.handed", "true or false"]),
    (
        "--handed with an axis kind",
        lambda t: [
            "learn",
            t / "tiny.toml",
            "--model",
            "features-axis",
            "--handed",
            "no",
            "--out",
            t / "out" / "p.npz",
        ],
        ["--handed applies"],
    ),
    (
        "--handed maybe",
        lambda t: ["learn", t / "tiny.toml", "--handed", "maybe", "--out", t / "out" / "p.npz"],
        ["--handed"],
    ),
    (
        "hands that disagree",
        lambda t: [
            "learn",
            scenario(t, GRID + '[[demos]]\nfile = "demo.csv"\n[learn]\nhanded = false\n', "a.toml"),
            scenario(t, GRID + '[[demos]]\nfile = "demo.csv"\n[learn]\nhanded = true\n', "b.toml"),
            "--model",
            "features",
            "--out",
            t / "out" / "p.npz",
        ],  # fmt: skip
        ["a.toml", "b.toml", "handed"],
    ),
    # -- command-line numbers and choices ----------------------------------------------------
    (
        "SOR relaxation 5",
        lambda t: ["field", t / "m.yaml", "--goal-xy-m", "1", "1", "--solver", "sor", "--sor-relaxation", "5"],
        ["(0, 2)"],
    ),
    ("inflate nan", lambda t: ["field", t / "m.yaml", "--goal-xy-m", "1", "1", "--inflate-m", "nan"], ["finite"]),
    ("goal nan", lambda t: ["field", t / "m.yaml", "--goal-xy-m", "nan", "nan"], ["finite"]),
    (
        "max evaluations -3",
        lambda t: ["learn", t / "tiny.toml", "--out", t / "out" / "p.npz", "--max-evaluations", "-3"],
        [">= 1"],
    ),
    ("start jitter inf", lambda t: ["run", t / "tiny.toml", "--out", t / "out", "--start-jitter-m", "inf"], ["finite"]),
    (
        "max duration nan",
        teleop_tiny("--max-duration-s", "nan"),
        ["finite"],
    ),
    (
        "max duration -5",
        teleop_tiny("--max-duration-s", "-5"),
        ["> 0"],
    ),
    ("seed -1", lambda t: ["run", t / "tiny.toml", "--out", t / "out", "--seed", "-1"], ["seed"]),
    ("seed 2**64", lambda t: ["run", t / "tiny.toml", "--out", t / "out", "--seed", str(2**64)], ["seed"]),
    (
        "workers 1000",
        lambda t: ["sweep", t / "room.toml", "--workers", "1000", "--out", t / "out" / "s.json"],
        ["cores"],
    ),
    (
        "unknown input",
        teleop_tiny("--input", "joystick9"),
        ["--input"],
    ),
    (
        "gui without a display",
        teleop_tiny("--input", "gui"),
        ["display"],
    ),
    ("terminal without a terminal", teleop_tiny(), ["terminal"]),
    ("assist mode unknown", teleop_tiny("--input", "script:x", "--assist", "auto"), ["--assist", "blend"]),
    (
        "profile without blend",
        teleop_tiny("--input", "script:x", "--assist", "safety", "--profile", "p.npz"),
        ["--assist blend"],
    ),
    (
        "assist profile missing",
        teleop_tiny("--input", "script:x", "--assist", "blend", "--profile", "no.npz"),
        ["no.npz"],
    ),
    (
        "assist profile is a FIFO",
        lambda t: teleop_tiny("--input", "script:x", "--assist", "blend", "--profile", t / "fifo")(t),
        ["FIFO"],
    ),
    (
        "assist lag negative",
        teleop_tiny("--input", "script:x", "--assist", "blend", "--assist-max-lag-s", "-1"),
        ["--assist-max-lag-s", "between 0 and 1.2"],
    ),
    ("assist lag nan", lambda t: assist_eval(t, "--assist-max-lag-s", "nan"), ["--assist-max-lag-s", "finite"]),
    ("assist lag 2 s", lambda t: assist_eval(t, "--assist-max-lag-s", "2"), ["--assist-max-lag-s", "1.2"]),
    (
        "assist turn range 0",
        lambda t: assist_eval(t, "--assist-turn-range-radps", "0"),
        ["--assist-turn-range-radps", "> 0"],
    ),
    (
        "assist turn range inf",
        lambda t: assist_eval(t, "--assist-turn-range-radps", "inf"),
        ["--assist-turn-range-radps", "finite"],
    ),
    ("assist-eval severity 2", lambda t: assist_eval(t, "--severity", "2"), ["--severity", "between 0 and 1"]),
    ("assist-eval severity nan", lambda t: assist_eval(t, "--severity", "nan"), ["--severity", "finite"]),
    ("assist-eval 0 starts", lambda t: assist_eval(t, "--starts", "0"), ["--starts"]),
    ("assist-eval a million starts", lambda t: assist_eval(t, "--starts", "1000000"), ["--starts", "at most"]),
    ("assist-eval unknown driver", lambda t: assist_eval(t, "--user", "sleepy"), ["--user"]),
    ("assist-eval ideal driver", lambda t: assist_eval(t, "--user", "ideal"), ["--user"]),
    ("assist-eval output exists", existing("out/e.json", lambda t: assist_eval(t)), ["exists", "--force"]),
    ("assist-eval corrupt profile", lambda t: assist_eval(t, "--profile", t / "binary.yaml"), ["binary.yaml"]),
    (
        "bad --live address",
        teleop_tiny("--input", "script:x", "--live", "nonsense"),
        ["--live"],
    ),
    (
        "bad --ray address",
        lambda t: ["sweep", t / "room.toml", "--ray", "no-port", "--out", t / "out" / "s.json"],
        ["--ray"],
    ),
    (
        "--ray nobody home",
        lambda t: ["sweep", t / "room.toml", "--ray", "127.0.0.1:9", "--out", t / "out" / "s.json"],
        ["nothing answers"],
    ),
    (
        "transform a grid scenario",
        lambda t: ["transform", t / "tiny.toml", "--rotate-deg", "30", "--out", t / "out" / "r.toml"],
        ["grid-only"],
    ),
    (
        "transform bad name",
        lambda t: ["transform", t / "room.toml", "--rotate-deg", "30", "--out", t / "out" / "r.toml", "--name", "../x"],
        ["--name"],
    ),
    (
        "transform angle nan",
        lambda t: ["transform", t / "room.toml", "--rotate-deg", "nan", "--out", t / "out" / "r.toml"],
        ["finite"],
    ),
    (
        "learn two maps into cells",
        lambda t: ["learn", t / "tiny.toml", t / "room.toml", "--out", t / "out" / "p.npz"],
        ["no [[demos]]"],
    ),
    (
        "method paper for features",
        lambda t: ["learn", t / "tiny.toml", "--model", "features", "--method", "paper", "--out", t / "out" / "p.npz"],
        ["cells-axis only"],
    ),
    ("scenarios of a missing folder", lambda t: ["scenarios", t / "nope"], ["not a folder"]),
    # -- found by the fuzzers: parser limits, quoted line breaks, feature specs that never end ----
    ("5000-digit number", run_with(tiny(**{"resolution_m = 1.0": "resolution_m = " + "1" * 5000})), ["digits"]),
    ("TOML nested 100,000 deep", run_with('name = "deep"\na = ' + "[" * 100_000), ["nested too deeply"]),
    (
        "YAML 5000-digit number",
        lambda t: ["field", _ros_map(t, "image: m.pgm\nresolution: " + "1" * 5000 + "\norigin: [0, 0, 0]\n", "d")],
        ["digits"],
    ),
    ("YAML nested 100,000 deep", lambda t: ["field", _ros_map(t, "a: " + "[" * 100_000, "e")], ["nested too deeply"]),
    (
        "image name with a line break",
        lambda t: ["field", _ros_map(t, 'image: "a\\nb.pgm"\nresolution: 0.1\norigin: [0, 0, 0]\n', "nl")],
        ["not found", "\\n"],
    ),
    (
        "a demonstration that never moves",
        lambda t: ["learn", _still_demo(t), "--out", t / "out" / "p.npz"],
        ["still.csv", "does not move"],
    ),
    (
        "CSV field of 200 KB",
        lambda t: ["learn", _long_field_demo(t), "--out", t / "out" / "p.npz"],
        ["malformed CSV"],
    ),
    (
        "features looking 1e12 m ahead",
        with_profile(lambda t: _features_profile(t, "f.npz", turn_horizon_m=1e12)),
        ["look-ahead"],
    ),
    (
        "features of width 0",
        with_profile(lambda t: _features_profile(t, "w.npz", width_m=0.0)),
        ["width_m"],
    ),
    (
        "features centres as text",
        with_profile(lambda t: _features_profile(t, "c.npz", centres_m="0.2")),
        ["centres_m"],
    ),
]


def _npz_empty(t: Path) -> Path:
    buf = io.BytesIO()
    np.savez(buf)
    (t / "empty.npz").write_bytes(buf.getvalue())
    return t / "empty.npz"


def _features_nan(t: Path) -> Path:
    from hfnav.planner.travel import TravelModel, TravelSpec

    spec = TravelSpec()
    arrays = TravelModel(np.zeros(spec.n_even), np.zeros(spec.n_odd), np.zeros(spec.n_even), spec).to_arrays()
    arrays["width_m"] = np.array(np.nan)
    return _profile_npz(t, "f.npz", kind=np.array("features"), **{f"data_{k}": v for k, v in arrays.items()})


def _other_map_profile(t: Path) -> Path:
    from hfnav.planner.grid import OccupancyGrid
    from hfnav.planner.profile import GridFingerprint, Profile, save_profile

    occ = np.zeros((6, 10), bool)  # the tiny grid's shape, cell size and origin: another occupancy
    save_profile(
        t / "o.npz",
        Profile("cells-axis", GridFingerprint.of(OccupancyGrid(occ, 1.0)), {"params": np.zeros((3, 6, 10))}),
    )
    return t / "o.npz"


@pytest.mark.parametrize(("name", "argv", "needles"), CASES, ids=[c[0] for c in CASES])
def test_hostile_input_is_refused_in_one_line(tmp_path, capfd, monkeypatch, name, argv, needles):
    _setup(tmp_path)
    (tmp_path / "short.csv").write_text("# hfnav demonstration\nt_s,x_m,y_m,yaw_rad\n0,2.5,1.5,0\n1,3.5,1.5,0\n")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)
    args = [str(a) for a in argv(tmp_path)]
    before = sorted(p.name for p in (tmp_path / "out").iterdir())
    try:
        code = main(args)
    except SystemExit as exc:  # a usage error: argparse exits after its one line
        code = exc.code
    out, err = capfd.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, (out, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == before  # nothing written, no temporary file
    assert not list(tmp_path.glob(".*.tmp")) and not list(tmp_path.glob("../escape*"))


def test_the_matrix_covers_sixty_cases():
    assert len(CASES) >= 60


# -- wrong results that used to be accepted ------------------------------------------------------


def test_a_16_bit_png_reads_as_the_same_map(tmp_path):
    from hfnav.planner.grid import load_epic_png

    img = np.full((20, 30), 150, np.uint8)
    img[5:8, :] = 0
    img[15, 20] = 255
    Image.fromarray(img).save(tmp_path / "m8.png")
    Image.fromarray(img.astype(np.uint16) * 257).save(tmp_path / "m16.png")
    with Image.open(tmp_path / "m16.png") as im:
        assert im.mode.startswith("I")
    g8, goal8 = load_epic_png(tmp_path / "m8.png")
    g16, goal16 = load_epic_png(tmp_path / "m16.png")
    np.testing.assert_array_equal(g8.occupied, g16.occupied)
    np.testing.assert_array_equal(goal8, goal16)
    assert goal16.sum() == 1


# -- processes -------------------------------------------------------------------------------------


def _interruptible() -> None:
    # A shell starts background jobs with SIGINT ignored, and Python keeps an ignored SIGINT;
    # these tests are about a command that can be interrupted, wherever the suite runs.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _hfnav(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "hfnav.tools.cli", *map(str, args)], cwd=ROOT, stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_interruptible, **kw,
    )  # fmt: skip


@pytest.mark.slow
def test_two_runs_into_one_folder_both_complete(tmp_path):
    runs = [
        _hfnav("run", SCENARIOS / "paper_five_goals.toml", "--out", tmp_path, "--no-learn", "--force") for _ in range(2)
    ]
    for p in runs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    report = json.loads((tmp_path / "paper_five_goals.json").read_text())
    assert report["episodes"][0]["reached_goal"]
    assert not list(tmp_path.glob(".*"))  # no temporary file of either run is left


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_run_leaves_no_output_at_all(tmp_path, signum):
    p = _hfnav("run", SCENARIOS / "office.toml", "--out", tmp_path)
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob(".*.tmp")):
        time.sleep(0.05)  # the output set exists: the run is under way
    time.sleep(1.0)
    p.send_signal(signum)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 128 + signum, err
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1 and "interrupted" in err
    assert list(tmp_path.iterdir()) == []


def _children(pid: int) -> set[int]:
    out = set()
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                stat = (proc / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(proc.name))
    return out


@pytest.mark.slow
def test_sweep_workers_end_with_the_sweep(tmp_path):
    p = _hfnav("sweep", SCENARIOS / "gallery.toml", "--starts", "6", "--workers", "2", "--out", tmp_path / "s.json")
    deadline, workers = time.time() + 60, set()
    while time.time() < deadline and len(workers) < 2:
        workers = _children(p.pid)
        time.sleep(0.1)
    assert len(workers) >= 2  # the pool is running
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    time.sleep(1.0)
    alive = {
        w
        for w in workers
        if Path(f"/proc/{w}").exists() and "Z" not in (Path(f"/proc/{w}") / "stat").read_text().split()[2]
    }
    assert not alive
    assert not (tmp_path / "s.json").exists()
