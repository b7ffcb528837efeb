"""The one reader of untrusted files: links, FIFOs, devices, folders and sizes."""

import os

import pytest

from fem_granular.safe_read import UnsafeFileError, read_regular, read_regular_text


def test_reads_a_regular_file(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("héllo")
    assert read_regular_text(p, "file", 100) == "héllo"


def test_refuses_a_symlink_unless_followed(tmp_path):
    target = tmp_path / "t.txt"
    target.write_text("x")
    link = tmp_path / "l.txt"
    link.symlink_to(target)
    with pytest.raises(UnsafeFileError, match="symlink"):
        read_regular(link, "status", 10)
    assert read_regular(link, "case file", 10, follow=True) == b"x"


def test_a_link_to_dev_zero_is_refused_without_reading(tmp_path):
    link = tmp_path / "status.json"
    link.symlink_to("/dev/zero")
    with pytest.raises(UnsafeFileError, match="character device"):
        read_regular(link, "run status", 10, follow=True)


def test_a_fifo_does_not_block(tmp_path):
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    with pytest.raises(UnsafeFileError, match="FIFO"):
        read_regular(fifo, "run log", 10)


def test_folder_missing_and_size(tmp_path):
    with pytest.raises(UnsafeFileError, match="folder"):
        read_regular(tmp_path, "case file", 10)
    with pytest.raises(UnsafeFileError, match="cannot be opened"):
        read_regular(tmp_path / "nope", "case file", 10)
    big = tmp_path / "big"
    big.write_bytes(b"x" * 11)
    with pytest.raises(UnsafeFileError, match="11 bytes, more than the 10"):
        read_regular(big, "case file", 10)
    assert read_regular(big, "case file", 11) == b"x" * 11


def test_not_utf8(tmp_path):
    p = tmp_path / "b"
    p.write_bytes(b"ab\xff")
    with pytest.raises(UnsafeFileError, match="byte 2"):
        read_regular_text(p, "case file", 10)
