"""Small C helpers of the optimiser, compiled on first use with the same C
compiler the FMUs are built with, and cached per source hash.

`cs_run()` is one whole Co-Simulation run (cs_loop.c: setup, initialization,
the communication loop, terminate), or None if it cannot be built here (then
the runner makes the same calls from Python, correctly but slower).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

__all__ = ["cs_run"]

_SOURCE = Path(__file__).with_name("cs_loop.c")
_loaded = {}


def _cache_dirs():
    """Where the compiled helpers may live: $CODESIGN_CACHE, else the user's cache
    folder, then (not writable, e.g. a read-only home) the temporary folder."""
    if os.environ.get("CODESIGN_CACHE"):
        return [Path(os.environ["CODESIGN_CACHE"])]
    home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return [Path(home) / "codesign",
            Path(tempfile.gettempdir()) / f"codesign-{os.getuid() if hasattr(os, 'getuid') else 0}"]


def _build(source, library):
    from codesign.generator.build import find_c_compiler
    library.parent.mkdir(parents=True, exist_ok=True)
    # compile to a temporary name, then rename: concurrent first uses (process
    # pools) never load a half-written library
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=library.parent)
    os.close(fd)
    cmd = [find_c_compiler(), "-std=c99", "-O2", "-fPIC", "-shared", str(source), "-o", tmp]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        raise OSError(f"compiling {source.name} failed: {proc.stderr.strip()[:500]}")
    os.replace(tmp, library)


def cs_run():
    """The compiled C function that runs one whole Co-Simulation, if it can be built.

    The first call compiles ``cs_loop.c`` (once per source hash, into
    ``$CODESIGN_CACHE``, the user's cache folder or the temporary folder) and
    loads it; later calls return the same function.  Setting the environment
    variable ``CODESIGN_NO_NATIVE`` disables it.

    Returns
    -------
    ctypes function or None
        ``cs_run(address) -> int``, whose one argument is the address of the
        runner's run plan (a ``ctypes`` structure) and whose result is 0 on
        success, else the index of the FMI call that failed; None where it
        cannot be compiled or loaded (no C compiler, no writable folder): the
        runner then makes the same calls from Python.
    """
    if "cs_run" not in _loaded:
        fn = None
        if os.environ.get("CODESIGN_NO_NATIVE") is None:
            try:
                digest = hashlib.sha256(_SOURCE.read_bytes()).hexdigest()[:16]
                lib = None
                for folder in _cache_dirs():
                    library = folder / f"cs_loop-{digest}.so"
                    try:
                        if not library.is_file():
                            _build(_SOURCE, library)
                        lib = ctypes.CDLL(str(library))
                        break
                    except OSError:
                        continue
                if lib is None:
                    raise OSError("cs_loop.c could not be built or loaded")
                fn = lib.cs_run
                fn.argtypes = [ctypes.c_void_p]
                fn.restype = ctypes.c_int
            except Exception:     # the Python twin does the same work
                fn = None
        _loaded["cs_run"] = fn
    return _loaded["cs_run"]
