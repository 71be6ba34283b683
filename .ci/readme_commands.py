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
import threading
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
    """Group the commands so that each one follows, in its chain, every command whose output
    (:func:`outputs`) it names as an argument; chains keep README order."""
    chain_of: list[int] = []
    producer: dict[str, int] = {}
    for i, cmd in enumerate(commands):
        argv = shlex.split(cmd)
        reads = {chain_of[producer[a]] for a in inputs(argv) if a in producer}
        own = min(reads, default=i)
        chain_of = [own if c in reads else c for c in chain_of]  # reading two chains' files joins them
        chain_of.append(own)
        producer |= dict.fromkeys(outputs(argv), i)
    groups: dict[int, list[str]] = {}
    for cmd, c in zip(commands, chain_of, strict=True):
        groups.setdefault(c, []).append(cmd)
    return list(groups.values())


OUTPUT_OPTIONS = ("--out", "--png", "--rrd")  # the hfnav options that name a file to write


def outputs(argv: list[str]) -> list[str]:
    """The files and folders a command names to write."""
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a in OUTPUT_OPTIONS]


def inputs(argv: list[str]) -> list[str]:
    """The other arguments, any of which may name a file to read (``script:`` and ``--opt=``
    stripped)."""
    written = {i + 1 for i, a in enumerate(argv[:-1]) if a in OUTPUT_OPTIONS}
    names = [a.split("=", 1)[-1] if a.startswith("--") else a for i, a in enumerate(argv[2:], 2) if i not in written]
    return [a.removeprefix("script:") for a in names]


PRINT = threading.Lock()


def say(text: str, *, err: bool = False) -> None:
    with PRINT:
        print(text, file=sys.stderr if err else sys.stdout, flush=True)


def run_chain(k: int, chain: list[str], logs: Path) -> tuple[int, list[str]]:
    """Run one chain in order, stopping at its first failure; (commands run, failure reports)."""
    for n, cmd in enumerate(chain):
        log = logs / f"chain{k:02d}-{n}.log"
        say(f"+ {cmd}")
        start = time.perf_counter()
        with open(log, "w") as out:
            rc = subprocess.run(
                ["bash", "-c", cmd], stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
            ).returncode
        say(f"  done in {time.perf_counter() - start:.1f} s, exit {rc}: {cmd}")
        if rc != 0:
            tail = log.read_text(errors="replace").splitlines()[-20:]
            report = f"FAILED (exit {rc}; whole output in {log}): {cmd}\n" + "\n".join(f"    {t}" for t in tail)
            return n + 1, [report]  # the rest of the chain reads what this one did not write
    return len(chain), []


def main() -> int:
    root = Path(__file__).resolve().parent.parent
    os.chdir(root)
    logs = root / "runs" / "ci-logs"
    logs.mkdir(parents=True, exist_ok=True)
    groups = chains(readme_commands(root / "README.md"))
    groups.sort(key=lambda g: not any(shlex.split(c)[1] == "bench" for c in g))  # the longest first
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 2)
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, min(cores, 4))) as pool:
        results = list(pool.map(run_chain, range(len(groups)), groups, [logs] * len(groups)))
    ran = sum(n for n, _ in results)
    total = sum(map(len, groups))
    say(f"README commands: {ran} of {total} run, in {len(groups)} chains, {time.perf_counter() - start:.0f} s")
    failures = [f for _, fs in results for f in fs]
    for f in failures:
        say(f, err=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
