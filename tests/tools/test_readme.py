"""The README's commands parse and name files that exist (the full paste-through is CI's smoke run)."""

import re
import shlex

import pytest

from hfnav.tools.cli import build_parser
from tests.conftest import ROOT


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    lines = [ln.split("  #")[0].strip() for b in blocks for ln in b.splitlines()]
    return [ln for ln in lines if ln.startswith(".venv/bin/hfnav ")]


def test_the_readme_shows_every_command():
    used = {shlex.split(c)[1] for c in readme_commands()}
    assert used == {"scenarios", "run", "learn", "field", "sweep", "bench", "teleop", "assist-eval"}


@pytest.mark.parametrize("line", readme_commands())
def test_readme_command_parses_and_its_inputs_exist(line):
    argv = shlex.split(line)[1:]
    build_parser().parse_args(argv)  # exits (failing the test) on a usage error
    for arg in argv:
        path = arg.removeprefix("script:")
        if path.startswith(("scenarios/", "docs/")):
            assert (ROOT / path).exists(), path


def test_readme_outputs_do_not_collide():
    outs = []
    for line in readme_commands():
        argv = shlex.split(line)
        if "--out" in argv:
            out = argv[argv.index("--out") + 1]
            outs.append(out if argv[1] != "run" else None)  # run writes NAME.* into a folder
    outs = [o for o in outs if o]
    assert len(outs) == len(set(outs)), outs


def test_ci_runs_every_command_after_the_ones_whose_files_it_reads():
    """CI's smoke run (.ci/readme_commands.py) runs independent chains side by side: every file a
    README command reads from runs/ must be an earlier command's output in its own chain."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("readme_commands", ROOT / ".ci" / "readme_commands.py")
    ci = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ci)
    commands = ci.readme_commands(ROOT / "README.md")
    assert [c for chain in ci.chains(commands) for c in chain] != [] and len(ci.chains(commands)) > 1
    for chain in ci.chains(commands):
        written: set[str] = set()
        for cmd in chain:
            argv = shlex.split(cmd)
            for name in ci.inputs(argv):
                if name.startswith("runs/"):
                    assert name in written, f"{cmd!r} reads {name}, which no earlier command of its chain writes"
            written |= set(ci.outputs(argv))
    # Each command in exactly one chain, in README order within it.
    flat = [c for chain in ci.chains(commands) for c in chain]
    assert sorted(flat) == sorted(commands)
    for chain in ci.chains(commands):
        assert [commands.index(c) for c in chain] == sorted(commands.index(c) for c in chain)
