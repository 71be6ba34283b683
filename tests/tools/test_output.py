"""The one output-writing helper: all outputs or none, and no folder left behind by a failure."""

from pathlib import Path

import pytest

from hfnav.tools.common import InputError
from hfnav.tools.output import OutputSet


def _tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_an_output_s_missing_folders_are_made_and_it_lands_in_them(tmp_path):
    final = tmp_path / "a" / "b" / "p.txt"
    with OutputSet() as out:
        out.add(final).write_text("done")
    assert final.read_text() == "done"
    assert _tree(tmp_path) == ["a", "a/b", "a/b/p.txt"]  # no temporary file left


def test_a_failed_command_removes_the_folders_it_made_and_keeps_those_it_found(tmp_path):
    (tmp_path / "kept").mkdir()
    with pytest.raises(RuntimeError), OutputSet() as out:
        out.add(tmp_path / "kept" / "new" / "x.txt").write_text("half")
        out.add(tmp_path / "kept" / "other" / "deep" / "y.txt").write_text("half")
        out.add(tmp_path / "kept" / "z.txt").write_text("half")
        raise RuntimeError("interrupted")
    assert _tree(tmp_path) == ["kept"]


def test_a_folder_that_cannot_be_made_is_refused_naming_the_output(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match=r"p\.npz: cannot create the directory"), OutputSet() as out:
        out.add(tmp_path / "file" / "sub" / "p.npz")
    assert _tree(tmp_path) == ["file"]


def test_a_refusal_after_a_folder_was_made_removes_it(tmp_path):
    (tmp_path / "in.toml").write_text("x")
    with pytest.raises(InputError, match="exists; pass --force"), OutputSet() as out:
        out.add(tmp_path / "new" / "p.npz")
        out.add(tmp_path / "in.toml")  # exists, and no --force
    assert _tree(tmp_path) == ["in.toml"]


def test_a_folder_another_command_made_at_the_same_moment_is_shared_and_left_to_it(tmp_path, monkeypatch):
    real = Path.mkdir

    def made_by_the_other_command_first(self, *args, **kwargs):
        real(self, *args, **kwargs)
        raise FileExistsError(str(self))

    monkeypatch.setattr(Path, "mkdir", made_by_the_other_command_first)
    with pytest.raises(RuntimeError), OutputSet() as out:
        out.add(tmp_path / "a" / "b" / "x.txt").write_text("half")
        raise RuntimeError("interrupted")
    monkeypatch.undo()
    assert _tree(tmp_path) == ["a", "a/b"]  # no error, and neither folder was this command's to remove


def test_an_output_that_appears_meanwhile_fails_the_commit_and_keeps_what_was_placed(tmp_path):
    with pytest.raises(InputError, match="appeared while this command ran"), OutputSet() as out:
        out.add(tmp_path / "new" / "x.txt").write_text("x")
        out.add(tmp_path / "new" / "y.txt").write_text("y")
        (tmp_path / "new" / "y.txt").write_text("another command's")
    assert _tree(tmp_path) == ["new", "new/x.txt", "new/y.txt"]  # no temporary file left
    assert (tmp_path / "new" / "y.txt").read_text() == "another command's"
