"""The one way ``hfnav`` writes files: an :class:`OutputSet`, committed all together or not at all.

Every command lists its outputs up front with :meth:`OutputSet.add`, which checks the overwrite
rules before any work is done, creates an output's missing folders (as ``mkdir -p``), and
returns a unique temporary path beside each output (``.NAME.<random>.tmp``, so concurrent runs
never share one). The command writes there. When the ``with`` block ends normally, the files
are renamed into place with interrupts held off; when it ends by an exception (an interrupt or
SIGTERM included), every temporary file is removed, nothing is replaced, and the folders it
created are removed again while they are empty.
"""

from __future__ import annotations

import json
import math
import os
import signal
import stat
import tempfile
from pathlib import Path

from hfnav.tools.common import InputError, missing_dirs, remove_empty_dirs

__all__ = ["OutputSet", "write_json"]

_HELD_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.resolve() == b.resolve():
            return True
        return os.path.samefile(a, b)
    except (OSError, RuntimeError):  # missing, or a link that loops
        return False


class OutputSet:
    """The files one command writes.

    Parameters
    ----------
    force : bool
        Replace existing files (otherwise an existing output is refused).
    inputs : iterable of path
        Files the command reads; none of them may be an output.
    inside : path, optional
        A folder every output must lie in (for outputs named after a scenario).
    """

    def __init__(self, *, force: bool = False, inputs=(), inside=None):
        self.force = force
        self.inputs = [Path(p) for p in inputs if p is not None]
        self.inside = Path(inside).resolve() if inside is not None else None
        self._pending: list[tuple[Path, Path]] = []
        self._created: list[list[Path]] = []  # the folders each add() made, deepest first
        self.committed: list[Path] = []

    def add(self, path, *, what: str = "output") -> Path:
        """Register ``path`` as an output; returns the temporary path to write it to."""
        final = Path(path)
        parent = final.parent if str(final.parent) else Path(".")
        if not final.name or final.name in (".", ".."):
            raise InputError(f"{final}: not a file name")
        if self.inside is not None and parent.resolve() != self.inside:
            raise InputError(f"{final}: would be written outside the output folder {self.inside}")
        if not parent.is_dir():
            self._make_dirs(final, parent)
        if not os.access(parent, os.W_OK | os.X_OK):
            raise InputError(f"{final}: the directory {parent} is not writable")
        for other, _ in self._pending:
            if _same_file(other, final):
                raise InputError(f"{final}: given as two different outputs of one command")
        for source in self.inputs:
            if source.exists() and _same_file(source, final):
                raise InputError(f"{final}: is an input of this command; it would be overwritten")
        if final.is_symlink() or final.exists():
            mode = os.lstat(final).st_mode
            if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)) or (final.exists() and not final.is_file()):
                raise InputError(f"{final}: exists and is not a regular file")
            if not self.force:
                raise InputError(f"{final}: exists; pass --force to overwrite")
        for attempt in (1, 2):
            try:
                fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=parent)
                break
            except FileNotFoundError:  # a failing command removed the folder it had made, and we found
                if attempt == 2:
                    raise InputError(f"{final}: the directory {parent} was removed while this command ran") from None
                self._make_dirs(final, parent)
            except OSError as exc:
                raise InputError(f"{final}: cannot write ({exc.strerror})") from None
        os.close(fd)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        self._pending.append((final, Path(tmp)))
        return Path(tmp)

    def _make_dirs(self, final: Path, parent: Path) -> None:
        """``mkdir -p parent``, remembering only the levels this command made (another command
        making the same folder at once is no error, and its folders are not ours to remove)."""
        made = []
        try:
            for level in reversed(missing_dirs(parent)):
                try:
                    level.mkdir()
                except FileExistsError:
                    if not level.is_dir():
                        raise
                else:
                    made.insert(0, level)
        except OSError as exc:
            remove_empty_dirs(made)
            raise InputError(f"{final}: cannot create the directory {parent} ({exc.strerror})") from None
        self._created.append(made)
        if not parent.is_dir():
            raise InputError(f"{final}: cannot create the directory {parent} (a file of that name exists)")

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()

    def commit(self) -> list[Path]:
        """Rename every output into place, with interrupts held until all are there."""
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD_SIGNALS)
        try:
            for final, tmp in self._pending:
                if self.force:
                    os.replace(tmp, final)
                else:
                    _place_new(tmp, final)
                self.committed.append(final)
        except BaseException:
            self.discard()
            raise
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        self._pending = []
        return self.committed

    def discard(self) -> None:
        """Remove every temporary file (outputs already committed stay), and the folders
        :meth:`add` created if they are empty."""
        for _, tmp in self._pending:
            tmp.unlink(missing_ok=True)
        self._pending = []
        for created in reversed(self._created):
            remove_empty_dirs(created)
        self._created = []


def _place_new(tmp: Path, final: Path) -> None:
    """Move ``tmp`` to ``final`` unless ``final`` exists (made by another run meanwhile)."""
    try:
        os.link(tmp, final)  # atomic: fails if final exists
    except FileExistsError:
        raise InputError(f"{final}: appeared while this command ran; pass --force to overwrite") from None
    except OSError:  # a file system without hard links
        if final.exists():
            raise InputError(f"{final}: appeared while this command ran; pass --force to overwrite") from None
        os.replace(tmp, final)
        return
    os.unlink(tmp)


def _clean(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def write_json(path, data) -> None:
    """Write ``data`` as indented JSON (non-finite floats become null)."""
    with open(path, "w") as fh:
        json.dump(_clean(data), fh, indent=2)
        fh.write("\n")
