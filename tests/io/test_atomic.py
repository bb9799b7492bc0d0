"""atomic_write: temp file next to the target, renamed on success, removed on failure."""

from __future__ import annotations

import os
import stat

import pytest
import torch

from torchhdr.core.errors import ImageWriteError, ValueRangeError
from torchhdr.io import atomic_write, write_image


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_success_creates_parents_and_keeps_suffix(tmp_path):
    out = tmp_path / "a" / "b" / "result.png"
    with atomic_write(out) as tmp:
        assert tmp.parent == out.parent
        assert tmp.suffix == ".png"
        assert tmp != out
        tmp.write_bytes(b"data")
        assert not out.exists()  # nothing is visible before the block ends
    assert out.read_bytes() == b"data"
    assert _leftovers(out.parent) == []


def test_new_file_gets_umask_permissions(tmp_path):
    mask = os.umask(0o022)
    os.umask(mask)
    out = tmp_path / "perm.txt"
    with atomic_write(out) as tmp:
        tmp.write_text("x")
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~mask


def test_replacing_keeps_mode_of_existing_file(tmp_path):
    out = tmp_path / "keep.txt"
    out.write_text("old")
    os.chmod(out, 0o640)
    with atomic_write(out) as tmp:
        tmp.write_text("new")
    assert out.read_text() == "new"
    assert stat.S_IMODE(out.stat().st_mode) == 0o640


def test_error_removes_temp_and_keeps_existing_file(tmp_path):
    out = tmp_path / "old.png"
    out.write_bytes(b"previous content")
    with pytest.raises(ImageWriteError, match=r"old\.png.*writing failed.*RuntimeError: encoder broke") as info:
        with atomic_write(out) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("encoder broke")
    assert isinstance(info.value.__cause__, RuntimeError)
    assert isinstance(info.value, OSError)
    assert out.read_bytes() == b"previous content"
    assert _leftovers(tmp_path) == []


def test_typed_errors_pass_through_and_clean_up(tmp_path):
    out = tmp_path / "x.exr"
    with pytest.raises(ValueRangeError, match="bad values"):
        with atomic_write(out):
            raise ValueRangeError("bad values")
    assert list(tmp_path.iterdir()) == []


def test_empty_or_missing_output_is_an_error(tmp_path):
    out = tmp_path / "nothing.png"
    with pytest.raises(ImageWriteError, match=r"nothing\.png.*empty file"):
        with atomic_write(out):
            pass
    with pytest.raises(ImageWriteError, match=r"nothing\.png.*left no file"):
        with atomic_write(out) as tmp:
            tmp.unlink()
    assert list(tmp_path.iterdir()) == []


def test_target_is_a_folder(tmp_path):
    with pytest.raises(ImageWriteError, match="existing folder"):
        with atomic_write(tmp_path):
            pass


def test_parent_cannot_be_created(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ImageWriteError, match="cannot create the parent folder"):
        with atomic_write(blocker / "sub" / "out.png"):
            pass


def test_failing_image_writer_leaves_existing_file(tmp_path, monkeypatch):
    from PIL import Image

    out = tmp_path / "frame.png"
    write_image(out, torch.zeros(3, 4, 4))
    before = out.read_bytes()

    def broken_save(self, *args, **kwargs):
        fp = args[0]
        with open(fp, "wb") as fh:
            fh.write(b"\x89PNG partial")
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", broken_save)
    with pytest.raises(ImageWriteError, match=r"frame\.png.*disk full"):
        write_image(out, torch.ones(3, 4, 4))
    assert out.read_bytes() == before
    assert _leftovers(tmp_path) == []
