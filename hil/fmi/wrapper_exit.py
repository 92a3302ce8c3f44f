"""Keep a Python host from crashing at exit after it ran an FMU built by pythonfmu.

pythonfmu's native wrapper (``libpythonfmu-export``, copied into every FMU as
``binaries/<platform>/<model>.so``) keeps one interpreter state in a static ``std::shared_ptr``
and, in a library destructor (``__attribute__((destructor))``), assigns ``nullptr`` to it. At
process exit (or ``dlclose``) the C++ static destructors run first, so the destructor writes to a
``shared_ptr`` that is already destroyed and releases its control block a second time: valgrind
reports "Invalid read ... in finalizePythonInterpreter ... inside a block of size 128 free'd",
and glibc now and then aborts the exiting host with "corrupted double-linked list" (upstream:
PythonFMU issues 228 and 229). The output of the host is complete by then; its exit status is not.

The wrapper exports that destructor's body as ``finalizePythonInterpreter``. Called while the
interpreter still runs, it empties the static pointer (every live instance keeps its own
reference), so the later double release finds nothing to release. :func:`release_static_state`
does that through ``ctypes`` on the library already loaded, and only when this process is a
Python program of its own (a Python host such as FMPy): in a host that is not Python, the
wrapper owns the interpreter and emptying the pointer would finalise it.
"""

from __future__ import annotations

import ctypes
import os
import sys
from pathlib import Path

__all__ = ["binaries_of", "python_is_the_host", "release_static_state"]

#: The wrapper's exported function that empties its static interpreter state.
SYMBOL = "finalizePythonInterpreter"


def python_is_the_host() -> bool:
    """True when this interpreter is a Python program's own (FMPy, ``hil``), not one a native
    host started inside the FMU's wrapper (``sys.orig_argv`` is empty there)."""
    return bool(getattr(sys, "orig_argv", None))


def release_static_state(library: str | Path | ctypes.CDLL) -> bool:
    """Empty pythonfmu's static interpreter state in ``library`` if it is loaded and exports it.

    Parameters
    ----------
    library : str, Path or ctypes.CDLL
        The FMU's binary (its path: it is looked up among the loaded libraries only, never
        loaded), or the handle a host already holds (FMPy's ``FMU2Slave.dll``).

    Returns
    -------
    bool
        True when the state was released; False when this process is not a Python host, the
        platform is not Linux (the double release is the ELF destructor order), the library is
        not loaded, or it is not pythonfmu's wrapper.
    """
    if not sys.platform.startswith("linux") or not python_is_the_host():
        return False
    lib = library
    if not isinstance(lib, ctypes.CDLL):
        try:
            lib = ctypes.CDLL(str(library), mode=os.RTLD_NOLOAD)
        except OSError:  # not loaded (or not a library): nothing to release
            return False
    fn = getattr(lib, SYMBOL, None)
    if fn is None:
        return False
    fn.restype = None
    fn.argtypes = []
    fn()
    return True


def binaries_of(resources: str | Path) -> list[Path]:
    """The FMU's Linux binaries next to its ``resources`` folder (``binaries/linux64/*.so``)."""
    folder = Path(resources).parent / "binaries" / "linux64"
    return sorted(folder.glob("*.so")) if folder.is_dir() else []
