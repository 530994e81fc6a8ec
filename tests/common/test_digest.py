"""A file's sha256 is that of its bytes, read past the 1 MiB block."""

import hashlib

import pytest

from common.digest import file_sha256


@pytest.mark.unit
def test_file_sha256_is_the_files_bytes(tmp_path):
    (tmp_path / "f").write_bytes(b"x" * 3_000_000)
    assert file_sha256(tmp_path / "f") == hashlib.sha256(b"x" * 3_000_000).hexdigest()
