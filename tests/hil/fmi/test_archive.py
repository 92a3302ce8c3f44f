"""An FMU file is untrusted input (issue 30 item 4): every archive defect is one line, limits come first.

Reproductions of what fuzzing found in ``hil/fmi/port.py``: ``BadZipFile``, ``NotImplementedError``
and ``UnicodeDecodeError`` from :mod:`zipfile`, FMPy's bare ``Exception("Illegal path")`` for an
absolute entry, ``NotADirectoryError`` for a symlinked entry, and a 1 MB zip bomb that
extracted 1,019 MB before it was refused.
"""

from __future__ import annotations

import stat
import struct
import tempfile
import zipfile
from pathlib import Path

import pytest
from click.testing import CliRunner

from hil.fmi import archive
from hil.fmi.archive import FmuArchiveError, extract_fmu, inspect_fmu
from hil.fmi.port import FmiError, FmiPort

MD = '<?xml version="1.0"?><fmiModelDescription fmiVersion="2.0" modelName="m" guid="g"/>'


def _zip(path: Path, entries: dict[str, bytes], **kw) -> Path:
    with zipfile.ZipFile(path, "w", **kw) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return path


def _refused(path: Path, match: str) -> None:
    with pytest.raises(FmiError, match=match) as info:
        FmiPort(path)
    assert "\n" not in str(info.value)


def test_not_a_zip_is_one_line(tmp_path):
    p = tmp_path / "x.fmu"
    p.write_bytes(b"PK\x03\x04 not really a zip")
    _refused(p, "not a zip archive")


def test_a_truncated_central_directory_is_one_line(tmp_path):
    p = _zip(tmp_path / "x.fmu", {"modelDescription.xml": MD})
    data = p.read_bytes()
    p.write_bytes(data[:-30] + b"\x00" * 30)  # the end record damaged (BadZipFile)
    _refused(p, "readable zip archive|modelDescription")


def test_an_unsupported_compression_method_is_one_line(tmp_path):
    p = _zip(tmp_path / "x.fmu", {"modelDescription.xml": MD})
    data = bytearray(p.read_bytes())
    cd = data.rfind(b"PK\x01\x02")
    data[cd + 10:cd + 12] = struct.pack("<H", 99)  # method 99 in the central directory: NotImplementedError
    lh = data.find(b"PK\x03\x04")
    data[lh + 8:lh + 10] = struct.pack("<H", 99)
    p.write_bytes(bytes(data))
    with pytest.raises(FmiError, match="zip archive") as info:
        FmiPort(p)
    assert "\n" not in str(info.value)


def test_an_undecodable_utf8_name_is_one_line(tmp_path):
    p = _zip(tmp_path / "x.fmu", {"modelDescription.xml": MD, "resources/abc": b"x"})
    data = bytearray(p.read_bytes())
    for sig, flag_at, name_at in ((b"PK\x01\x02", 8, 46), (b"PK\x03\x04", 6, 30)):
        i = data.rfind(sig) if sig == b"PK\x01\x02" else data.rfind(sig)
        flags = struct.unpack_from("<H", data, i + flag_at)[0] | 0x800  # the name is said to be UTF-8
        struct.pack_into("<H", data, i + flag_at, flags)
        data[i + name_at + 10:i + name_at + 12] = b"\xff\xfe"  # ... and is not
    p.write_bytes(bytes(data))
    _refused(p, "zip archive")


@pytest.mark.parametrize("name, why", [("/etc/evil", "absolute"), ("../evil", "climbs out"),
                                       ("resources/../../evil", "climbs out"), ("a\\b", "backslash")])
def test_an_entry_outside_the_archive_is_refused_before_extraction(tmp_path, name, why):
    p = _zip(tmp_path / "x.fmu", {"modelDescription.xml": MD, name: b"x"})
    _refused(p, why)
    assert not (tmp_path / "evil").exists()


def test_a_symlinked_entry_is_refused(tmp_path):
    p = tmp_path / "x.fmu"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("modelDescription.xml", MD)
        zi = zipfile.ZipInfo("binaries")
        zi.external_attr = (stat.S_IFLNK | 0o777) << 16
        zf.writestr(zi, "/tmp")
        zf.writestr("binaries/linux64/m.so", b"x")
    _refused(p, "symbolic link")


def test_a_duplicate_entry_is_refused(tmp_path):
    p = tmp_path / "x.fmu"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("modelDescription.xml", MD)
        with pytest.warns(UserWarning):
            zf.writestr("modelDescription.xml", MD)
    _refused(p, "appears twice")


def test_a_zip_bomb_is_refused_before_anything_is_extracted(tmp_path, monkeypatch):
    """1,019 MB of zeros in a 1 MB archive: refused from the declared sizes, nothing extracted."""
    p = tmp_path / "bomb.fmu"
    with zipfile.ZipFile(p, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", MD)
        with zf.open("resources/zeros", "w", force_zip64=True) as fh:
            block = bytes(1 << 20)
            for _ in range(1019):
                fh.write(block)
    assert p.stat().st_size < 2 << 20
    made = []
    real = tempfile.mkdtemp
    monkeypatch.setattr(tempfile, "mkdtemp", lambda *a, **k: made.append(real(*a, **k)) or made[-1])
    _refused(p, "zip bomb|at most")
    assert made == []  # refused before the temporary folder existed


def test_limits_on_total_and_count_are_checked_from_the_directory(tmp_path, monkeypatch):
    p = _zip(tmp_path / "x.fmu", {"modelDescription.xml": MD, **{f"resources/{i}": b"0" * 100 for i in range(5)}})
    monkeypatch.setattr(archive, "MAX_ENTRIES", 4)
    with pytest.raises(FmuArchiveError, match="at most 4 entries; it holds 6"):
        inspect_fmu(p)
    monkeypatch.setattr(archive, "MAX_ENTRIES", 10)
    monkeypatch.setattr(archive, "MAX_TOTAL_BYTES", 400)
    with pytest.raises(FmuArchiveError, match="at most 400 bytes"):
        inspect_fmu(p)
    monkeypatch.setattr(archive, "MAX_TOTAL_BYTES", 10_000)
    monkeypatch.setattr(archive, "MAX_ENTRY_BYTES", 99)
    with pytest.raises(FmuArchiveError, match="at most 99 bytes uncompressed"):
        inspect_fmu(p)


def test_an_entry_that_lies_about_its_size_fails_the_extraction_in_one_line(tmp_path):
    p = _zip(tmp_path / "x.fmu", {"modelDescription.xml": MD, "resources/a": b"A" * 1000}, compression=zipfile.ZIP_STORED)
    data = bytearray(p.read_bytes())
    i = data.rfind(b"PK\x01\x02")
    while i >= 0 and data[i + 46:i + 46 + 11] != b"resources/a":
        i = data.rfind(b"PK\x01\x02", 0, i)
    struct.pack_into("<I", data, i + 24, 10)  # declares 10 bytes (stored: the CRC then fails)
    p.write_bytes(bytes(data))
    with pytest.raises(FmuArchiveError, match="extracting it failed|inflates"):
        extract_fmu(p, tmp_path / "out")


def test_a_valid_archive_extracts_inside_its_folder(tmp_path):
    p = _zip(tmp_path / "x.fmu", {"modelDescription.xml": MD, "resources/a/b.txt": b"b", "binaries/": b""})
    out = extract_fmu(p, tmp_path / "out")
    assert (out / "resources" / "a" / "b.txt").read_bytes() == b"b" and (out / "modelDescription.xml").is_file()


def test_hil_trial_with_a_bad_fmu_is_one_line(tmp_path):
    from hil.cli.main import main as hil_main

    p = _zip(tmp_path / "x.fmu", {"modelDescription.xml": MD, "/abs": b"x"})
    res = CliRunner().invoke(hil_main, ["trial", "--plant", f"fmi://{p}"])
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    assert len(res.stderr.strip().splitlines()) == 1 and "absolute" in res.stderr
