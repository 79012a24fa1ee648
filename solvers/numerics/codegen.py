"""Code generation shared by the backends: the C compiler, C compiled once into a cached shared
library and loaded, the package's C kernels, and CasADi's generated C.

The C kernels are files shipped with the package (a ``kernels`` folder beside the module that
uses them), which generated source includes by path (:func:`include`). A library is cached on
disk (``GRAPHPOSE_CACHE`` or ``~/.cache/graphpose``) under a hash of the host, the compiler
command, the source and the text of every kernel file it includes, so that any change of the
source compiles anew and an unchanged one is compiled once.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import re
import shutil
import stat
import subprocess
import tempfile
from importlib import resources
from pathlib import Path

COMPILER_FLAGS = ("-O2", "-march=native", "-fPIC", "-shared")
"""No fast-math (NaN and infinity behave as in numpy); ``-march=native`` (fused multiply-adds,
wider registers) is faster and moves results by round-off only, so a library is cached per host."""


def compiler() -> str | None:
    """The C compiler to use (``CC`` or gcc / cc on the path), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return name
    return None


def cache_dir() -> Path:
    """Where compiled libraries are kept (outside the source tree)."""
    return Path(os.environ.get("GRAPHPOSE_CACHE") or Path.home() / ".cache" / "graphpose") / "compiled"


class UnsafeCacheError(ValueError):
    """A cached library, or a folder holding it, that another user could have written: loading
    it would run their code."""


def check_private(path: Path) -> None:
    """Refuse ``path`` (a cached library or a cache folder) unless the user owns it and no one
    else may write it; a symbolic link is refused too (where it points is not checked).

    Raises:
        UnsafeCacheError: naming the path, why, and what to do.
    """
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return
    if stat.S_ISLNK(info.st_mode):
        problem = "is a symbolic link"
    elif hasattr(os, "getuid") and info.st_uid != os.getuid():
        problem = f"belongs to user id {info.st_uid}, not to you ({os.getuid()})"
    elif info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        problem = f"is writable by {'others' if info.st_mode & stat.S_IWOTH else 'its group'} " \
                  f"(mode {stat.filemode(info.st_mode)})"
    else:
        return
    raise UnsafeCacheError(f"{path}: the compiled-kernel cache {problem}; refusing to load code from it. Remove it, "
                           "or set GRAPHPOSE_CACHE to a folder of your own")


def _check_cache_folders(directory: Path) -> None:
    for folder in (directory.parent, directory):
        check_private(folder)


def compile_cached(code: str, compiler: str, libraries: tuple[str, ...] = ()) -> Path:
    """The shared library of ``code``, compiled once and cached under a hash of the host, the
    command and the code; ``libraries``: further linker arguments (``-lmvec``) besides libm."""
    command = (compiler,) + COMPILER_FLAGS + tuple(libraries)
    h = hashlib.sha256((platform.node() + " " + " ".join(command) + "\n" + code).encode())
    for path in _included_files(code):
        h.update(b"\0" + str(path).encode() + b"\0" + path.read_bytes())
    key = h.hexdigest()[:20]
    directory = cache_dir()
    library = directory / f"gp_{key}.so"
    _check_cache_folders(directory)
    if library.exists():
        check_private(library)
        return library
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    _check_cache_folders(directory)
    with tempfile.TemporaryDirectory(dir=directory) as work:
        source = Path(work) / "source.c"
        source.write_text(code)
        built = Path(work) / "lib.so"
        subprocess.run([compiler, *COMPILER_FLAGS, str(source), "-o", str(built), *libraries, "-lm"], check=True,
                       capture_output=True)
        os.chmod(built, 0o755)         # never group- or world-writable, whatever the umask
        os.replace(built, library)     # atomic: parallel processes may race to build the same file
    return library


def load_library(path: Path) -> ctypes.CDLL:
    """A compiled library, loaded for ``ctypes`` calls (refused unless it and its folder are the
    user's own, :func:`check_private`)."""
    check_private(Path(path).parent)
    check_private(Path(path))
    return ctypes.CDLL(str(path))


_LOCAL_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.M)


def kernel_path(package: str, name: str) -> Path:
    """The C kernel file ``name`` shipped in ``package``'s ``kernels`` folder."""
    return Path(str(resources.files(package).joinpath("kernels", name)))


def include(package: str, name: str) -> str:
    """The line that includes the kernel file ``name`` of ``package`` (:func:`kernel_path`)."""
    return f'#include "{kernel_path(package, name)}"\n'


def _included_files(code: str, directory: Path | None = None, seen: dict[Path, None] | None = None) -> list[Path]:
    """The files ``code`` includes with quotes (by absolute path, as :func:`include` writes
    them; theirs relative to their folder), and theirs, each once: what the cache key covers
    besides the source."""
    seen = {} if seen is None else seen
    for name in _LOCAL_INCLUDE.findall(code):
        path = (Path(name) if directory is None else directory / name).resolve()
        if path not in seen and path.is_file():
            seen[path] = None
            _included_files(path.read_text(), path.parent, seen)
    return list(seen)


def casadi_source(functions, file_name: str) -> str:
    """CasADi's C for ``functions`` (one translation unit, no header); ``file_name`` prefixes
    its internal symbols."""
    import casadi as ca  # optional: only the compiled paths need it

    generator = ca.CodeGenerator(file_name, {"with_header": False})
    for f in functions:
        generator.add(f)
    return generator.dump()
