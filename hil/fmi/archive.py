"""An FMU file read as untrusted input: the zip archive checked, then extracted with limits.

An FMU is a zip archive (FMI 2.0, section 2.3) that may come from anyone. Before anything is
extracted, :func:`inspect_fmu` reads the archive's central directory and refuses, in one line
naming the file (:class:`FmuArchiveError`):

* a file that is not a readable zip archive (``BadZipFile``, an unsupported compression method's
  ``NotImplementedError``, an undecodable name's ``UnicodeDecodeError``, an encrypted entry, ...);
* more than :data:`MAX_ENTRIES` entries, an entry larger than :data:`MAX_ENTRY_BYTES`, a total
  larger than :data:`MAX_TOTAL_BYTES` (sizes as the archive declares them: ``zipfile`` never
  inflates an entry beyond its declared size, and the extraction counts again), an entry
  compressed more than :data:`MAX_RATIO` times (a zip bomb), a ``modelDescription.xml`` larger
  than :data:`MAX_DESCRIPTION_BYTES`;
* an entry whose name is absolute, climbs out (``..``), holds a backslash, a drive or a NUL,
  repeats another, or is a symbolic link.

:func:`extract_fmu` then writes each entry below the destination with ``O_EXCL | O_NOFOLLOW``
(:mod:`hil.campaign.safefs`), so nothing lands outside it.
"""

from __future__ import annotations

import os
import stat
import zipfile
from pathlib import Path, PurePosixPath

__all__ = ["FmuArchiveError", "inspect_fmu", "extract_fmu", "MAX_ENTRIES", "MAX_ENTRY_BYTES", "MAX_TOTAL_BYTES",
           "MAX_RATIO", "MAX_DESCRIPTION_BYTES"]

#: Most entries an FMU may hold (an exported FMU has a few dozen).
MAX_ENTRIES: int = 10_000
#: Largest entry, uncompressed (a platform binary is a few MB).
MAX_ENTRY_BYTES: int = 256 * 1024 * 1024
#: Largest total, uncompressed, extracted to the temporary folder.
MAX_TOTAL_BYTES: int = 512 * 1024 * 1024
#: Largest compression ratio of an entry above 1 MiB (binaries compress 2-5x, XML 10-30x).
MAX_RATIO: int = 200
#: Largest ``modelDescription.xml``, uncompressed.
MAX_DESCRIPTION_BYTES: int = 64 * 1024 * 1024


class FmuArchiveError(ValueError):
    """The FMU file is not a zip archive that may be extracted (one line naming the file)."""


def _bad_name(name: str) -> str | None:
    if not name or "\x00" in name:
        return "is empty or holds a NUL byte"
    if "\\" in name:
        return "holds a backslash"
    if name.startswith("/"):
        return "is absolute"
    parts = PurePosixPath(name).parts
    if parts and ":" in parts[0]:
        return "names a drive"
    if ".." in parts:
        return "climbs out of the archive (..)"
    return None


def _check_entry(where: str, zi: zipfile.ZipInfo, seen: set[str]) -> None:
    """One entry's name, kind and sizes (:func:`inspect_fmu`); adds its name to ``seen``."""
    name = zi.filename
    why = _bad_name(name)
    if why is not None:
        raise FmuArchiveError(f"{where}: entry {name!r} {why}; an FMU's entries are relative paths inside it")
    key = name.rstrip("/")
    if key in seen:
        raise FmuArchiveError(f"{where}: entry {name!r} appears twice")
    seen.add(key)
    if stat.S_ISLNK(zi.external_attr >> 16):
        raise FmuArchiveError(f"{where}: entry {name!r} is a symbolic link; an FMU holds files and folders only")
    if zi.flag_bits & 0x1:
        raise FmuArchiveError(f"{where}: entry {name!r} is encrypted; an FMU's entries are not")
    if zi.file_size > MAX_ENTRY_BYTES:
        raise FmuArchiveError(f"{where}: entry {name!r} must be at most {MAX_ENTRY_BYTES} bytes uncompressed; "
                              f"it declares {zi.file_size}")
    if zi.file_size > (1 << 20) and zi.file_size > MAX_RATIO * max(zi.compress_size, 1):
        raise FmuArchiveError(f"{where}: entry {name!r} inflates {zi.file_size} bytes from {zi.compress_size} "
                              f"(more than {MAX_RATIO} times): a zip bomb is not extracted")
    if key == "modelDescription.xml" and zi.file_size > MAX_DESCRIPTION_BYTES:
        raise FmuArchiveError(f"{where}: modelDescription.xml must be at most {MAX_DESCRIPTION_BYTES} bytes; "
                              f"it declares {zi.file_size}")


def inspect_fmu(path: str | Path) -> list[zipfile.ZipInfo]:
    """The entries of the FMU at ``path``, checked (module docstring) before anything is extracted.

    Raises
    ------
    FmuArchiveError
        One line naming the file and what is wrong (the limits are this module's constants).
    """
    path = Path(path)
    where = f"FMU {str(path)!r}"
    try:
        if not zipfile.is_zipfile(path):
            raise FmuArchiveError(f"{where} must be a zip archive (FMI 2.0, 2.3); it is not a zip archive")
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except FmuArchiveError:
        raise
    except FileNotFoundError:
        raise FmuArchiveError(f"{where} must exist; it does not") from None
    except Exception as exc:  # BadZipFile, NotImplementedError, UnicodeDecodeError, OSError, EOFError, ...
        raise FmuArchiveError(f"{where} must be a readable zip archive; reading it failed "
                              f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None
    if len(infos) > MAX_ENTRIES:
        raise FmuArchiveError(f"{where} must hold at most {MAX_ENTRIES} entries; it holds {len(infos)}")
    seen: set[str] = set()
    total = 0
    for zi in infos:
        _check_entry(where, zi, seen)
        total += zi.file_size
    if total > MAX_TOTAL_BYTES:
        raise FmuArchiveError(f"{where} must extract to at most {MAX_TOTAL_BYTES} bytes; its entries declare {total}")
    if "modelDescription.xml" not in seen:
        raise FmuArchiveError(f"{where} has no modelDescription.xml; an FMU is a zip archive with one")
    return infos


def extract_fmu(path: str | Path, dest: str | Path) -> Path:
    """Extract the checked FMU at ``path`` into the folder ``dest`` (created); return ``dest``.

    Raises
    ------
    FmuArchiveError
        As :func:`inspect_fmu`, or an entry fails to inflate (a corrupt entry, a CRC error,
        more bytes than declared).
    """
    from hil.campaign import safefs

    path, dest = Path(path), Path(dest)
    infos = inspect_fmu(path)
    dest.mkdir(parents=True, exist_ok=True)
    where = f"FMU {str(path)!r}"
    budget = MAX_TOTAL_BYTES
    try:
        with zipfile.ZipFile(path) as zf:
            for zi in infos:
                target = dest / zi.filename
                if zi.is_dir():
                    safefs.makedirs(dest, target)
                    continue
                safefs.makedirs(dest, target.parent)
                fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
                with os.fdopen(fd, "wb") as out, zf.open(zi) as src:
                    left = min(zi.file_size, MAX_ENTRY_BYTES)
                    while True:
                        chunk = src.read(1 << 20)
                        if not chunk:
                            break
                        left -= len(chunk)
                        budget -= len(chunk)
                        if left < 0 or budget < 0:
                            raise FmuArchiveError(f"{where}: entry {zi.filename!r} inflates to more than it declares")
                        out.write(chunk)
                if zi.external_attr >> 16 & 0o100:  # keep the executable bit (binaries)
                    os.chmod(target, 0o755)
    except FmuArchiveError:
        raise
    except Exception as exc:  # zlib.error, BadZipFile (CRC), EOFError, OSError, NotImplementedError, ...
        raise FmuArchiveError(f"{where} must be a readable zip archive; extracting it failed "
                              f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None
    return dest
