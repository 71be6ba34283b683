"""Run every ``.venv/bin/hfnav`` command of the README's bash blocks, as pasted (CI's smoke run).

Commands that need a terminal or a display (teleop without ``--input``, or with ``--input gui``)
are skipped. A command that reads a file an earlier command writes (``--out``) runs after it, in
README order, in that command's chain; independent chains run side by side, one per core (the
benchmark's smoke run, the longest, first). Each
command's output goes to ``runs/ci-logs/``; a failing one prints its command and the tail of its
error output, and the run exits 1 once every chain has stopped.
"""

import os
import re
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path


def readme_commands(readme: Path) -> list[str]:
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", readme.read_text(), flags=re.S):
        for line in block.splitlines():
            cmd = line.split("  #")[0].strip()
            if not cmd.startswith(".venv/bin/hfnav "):
                continue
            argv = shlex.split(cmd)
            interactive = argv[1] == "teleop" and ("--input" not in argv or argv[argv.index("--input") + 1] == "gui")
            if not interactive:
                commands.append(cmd)
    return commands


def chains(commands: list[str]) -> list[list[str]]:
    """Group the commands so that each one follows, in its chain, every command whose ``--out`` it
    names as an argument; chains keep README order."""
    chain_of: list[int] = []
    producer: dict[str, int] = {}
    for i, cmd in enumerate(commands):
        argv = shlex.split(cmd)
        out = argv[argv.index("--out") + 1] if "--out" in argv else None
        reads = {chain_of[producer[a]] for a in argv[2:] if a in producer and a != out}
        own = min(reads, default=i)
        chain_of = [own if c in reads else c for c in chain_of]  # reading two chains' files joins them
        chain_of.append(own)
        if out is not None:
            producer[out] = i
    groups: dict[int, list[str]] = {}
    for cmd, c in zip(commands, chain_of, strict=True):
        groups.setdefault(c, []).append(cmd)
    return list(groups.values())


def run_chain(k: int, chain: list[str], logs: Path) -> list[str]:
    failures = []
    for n, cmd in enumerate(chain):
        log = logs / f"chain{k:02d}-{n}.log"
        start = time.perf_counter()
        with open(log, "w") as out:
            rc = subprocess.run(
                ["bash", "-c", cmd], stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
            ).returncode
        print(f"+ {cmd}  ({time.perf_counter() - start:.1f} s, exit {rc})", flush=True)
        if rc != 0:
            tail = log.read_text(errors="replace").splitlines()[-20:]
            failures.append(f"FAILED (exit {rc}): {cmd}\n" + "\n".join(f"    {t}" for t in tail))
            break  # the rest of the chain reads what this one did not write
    return failures


def main() -> int:
    root = Path(__file__).resolve().parent.parent
    os.chdir(root)
    logs = root / "runs" / "ci-logs"
    logs.mkdir(parents=True, exist_ok=True)
    groups = chains(readme_commands(root / "README.md"))
    groups.sort(key=lambda g: not any(shlex.split(c)[1] == "bench" for c in g))  # the longest first
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        failures = [f for fs in pool.map(run_chain, range(len(groups)), groups, [logs] * len(groups)) for f in fs]
    print(f"README commands: {sum(map(len, groups))} in {len(groups)} chains, {time.perf_counter() - start:.0f} s")
    for f in failures:
        print(f, file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
