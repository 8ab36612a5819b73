"""Atomic writes: a reader sees the old file or the new one, never half of one."""

from __future__ import annotations

import os

import pytest

from paintcam.base import files as jobio


def test_failed_write_leaves_the_old_file_and_no_temp(tmp_path, monkeypatch):
    f = tmp_path / "prog.ngc"
    jobio.atomic_write_bytes(f, b"old program\n")

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError):
        jobio.atomic_write_bytes(f, b"new program that never lands\n" * 1000)
    assert f.read_bytes() == b"old program\n"
    assert os.listdir(tmp_path) == ["prog.ngc"]


def test_failed_first_write_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "replace", lambda a, b: (_ for _ in ()).throw(OSError(5, "I/O error")))
    with pytest.raises(OSError):
        jobio.write_json(tmp_path / "report.json", {"a": 1})
    assert os.listdir(tmp_path) == []


def test_write_is_complete(tmp_path):
    data = os.urandom(1 << 20)
    jobio.atomic_write_bytes(tmp_path / "blob.bin", data)
    assert (tmp_path / "blob.bin").read_bytes() == data
