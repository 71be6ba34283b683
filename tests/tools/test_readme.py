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
    assert used == {"scenarios", "run", "learn", "field", "sweep", "bench", "teleop", "assist-eval", "transform"}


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


def test_the_declared_hands_experiment_applies_to_the_shipped_scenarios(tmp_path):
    """The README's "Declared by the user" experiment is reproducible: its patch applies to the
    scenarios as shipped and declares each preference's hand, and nothing else."""
    import shutil
    import subprocess

    from hfnav.sim.scenario import load_scenario

    shutil.copytree(ROOT / "scenarios", tmp_path / "scenarios")
    patch = ROOT / "docs" / "experiments" / "declared_hands.patch"
    numstat = subprocess.run(["git", "apply", "--numstat", str(patch)], cwd=tmp_path, capture_output=True, text=True)
    assert numstat.returncode == 0 and all(ln.split()[1] == "0" for ln in numstat.stdout.splitlines())  # adds only
    proc = subprocess.run(["git", "apply", str(patch)], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    patched = {p.stem: p.read_text() for p in (tmp_path / "scenarios").rglob("*.toml")}
    for stem, text in patched.items():  # what it adds is the [learn] table's declaration and its comment
        shipped = next((ROOT / "scenarios").rglob(f"{stem}.toml")).read_text()
        added = [ln for ln in text.splitlines() if ln not in shipped.splitlines()]
        assert all(ln.startswith(("[learn]", "# What the user says", "handed = ")) or not ln for ln in added), stem
    said = {}
    for path in sorted((tmp_path / "scenarios").rglob("*.toml")):
        if path.parent.name == "transfer":
            continue
        said[path.stem] = load_scenario(path).learn.handed
    declared = {k: v for k, v in said.items() if v is not None}
    assert len(declared) == 24
    assert all(v is k.startswith(("office", "ward_keep")) for k, v in declared.items())
    assert all(k.startswith(("office", "lounge", "gallery", "ward_")) for k in declared)
