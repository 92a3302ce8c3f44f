"""A SPEC file is read like a scenario file (issue 30 item 4): each defect is one SweepSpecError line naming the file.

Before: a SPEC that is not UTF-8 ended in ``UnicodeDecodeError``, deep nesting in ``RecursionError``.
"""

from __future__ import annotations

import os

import pytest

from hil.sweep import spec as S
from hil.sweep.spec import SweepSpecError, load_spec


def _refused(path, match):
    with pytest.raises(SweepSpecError, match=match) as info:
        load_spec(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_not_utf8_is_one_line_with_the_offset(tmp_path):
    p = tmp_path / "s.toml"
    p.write_bytes(b'[sweep]\nname = "caf\xe9"\n')
    _refused(p, r"must be UTF-8 text; got byte 0xe9 at offset 19 \(line 2\)")


@pytest.mark.parametrize("text", ["x = " + "[" * 5000 + "]" * 5000, "x = " + "{a = " * 3000 + "1" + "}" * 3000,
                                  "[grid]\n" + ".".join(["a"] * 3000) + " = [1]\n"])
def test_deep_nesting_is_one_line(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    _refused(p, "nested too deeply|unknown SPEC|must|not valid TOML")


def test_a_fifo_or_folder_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    _refused(fifo, "must be a regular file")
    (tmp_path / "d.toml").mkdir()
    _refused(tmp_path / "d.toml", "which is a folder")


def test_a_file_above_the_limit_is_refused_before_reading(tmp_path, monkeypatch):
    p = tmp_path / "s.toml"
    p.write_text("# " + "x" * 200 + "\n")
    monkeypatch.setattr(S, "MAX_SPEC_BYTES", 100)
    _refused(p, r"must be at most 100 bytes .* got 203 bytes")


def test_content_errors_name_the_file_and_the_key(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[sweep]\nname = "x"\n[grid]\nseed = []\n')
    _refused(p, r"SPEC file .*s\.toml': grid\.seed must list at least one value")
