"""read_json: every malformed or oversized file is one clear error of the caller's type."""

from __future__ import annotations

import pytest

from csar_torchrl.json_files import read_json


class _Mine(Exception):
    pass


@pytest.mark.parametrize("content", [b"[" * 100000, b'{"a": ' + b"9" * 5000 + b"}",
                                     b"\xff\xfe", b"{", b"", b"NaNx"])
def test_malformed_json_raises_the_callers_error_naming_the_file(tmp_path, content):
    path = tmp_path / "f.json"
    path.write_bytes(content)
    with pytest.raises(_Mine, match=r"f\.json is not a valid thing"):
        read_json(path, what="thing", error=_Mine)


def test_an_oversized_file_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "big.json"
    path.write_bytes(b"[" + b"1," * 1000 + b"1]")
    with pytest.raises(ValueError, match="more than a index can be"):
        read_json(path, max_bytes=100, what="index")
    assert read_json(path, max_bytes=10_000)[:2] == [1, 1]


def test_a_missing_file_stays_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_json(tmp_path / "nope.json", error=_Mine)
