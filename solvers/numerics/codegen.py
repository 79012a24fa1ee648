"""Code generation shared by the backends: the C compiler, C compiled once into a cached shared
library and loaded, the package's C kernels, and CasADi's generated C.

A library is cached on disk (``GRAPHPOSE_CACHE`` or ``~/.cache/graphpose``) under a hash of the
host, the compiler command and the complete source text, so that any change of the source (a
kernel file, the model's generated code) compiles anew and an unchanged one is compiled once.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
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


def compile_cached(code: str, compiler: str, libraries: tuple[str, ...] = ()) -> Path:
    """The shared library of ``code``, compiled once and cached under a hash of the host, the
    command and the code; ``libraries``: further linker arguments (``-lmvec``) besides libm."""
    command = (compiler,) + COMPILER_FLAGS + tuple(libraries)
    key = hashlib.sha256((platform.node() + " " + " ".join(command) + "\n" + code).encode()).hexdigest()[:20]
    directory = cache_dir()
    library = directory / f"gp_{key}.so"
    if library.exists():
        return library
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=directory) as work:
        source = Path(work) / "source.c"
        source.write_text(code)
        built = Path(work) / "lib.so"
        subprocess.run([compiler, *COMPILER_FLAGS, str(source), "-o", str(built), *libraries, "-lm"], check=True,
                       capture_output=True)
        os.replace(built, library)     # atomic: parallel processes may race to build the same file
    return library


def load_library(path: Path) -> ctypes.CDLL:
    """A compiled library, loaded for ``ctypes`` calls."""
    return ctypes.CDLL(str(path))


def kernel_source(package: str, name: str) -> str:
    """The text of the C kernel file ``name`` shipped in ``package``'s ``kernels`` folder."""
    return resources.files(package).joinpath("kernels", name).read_text()


def casadi_source(functions, file_name: str) -> str:
    """CasADi's C for ``functions`` (one translation unit, no header); ``file_name`` prefixes
    its internal symbols."""
    import casadi as ca      # optional: only the compiled paths need it

    generator = ca.CodeGenerator(file_name, {"with_header": False})
    for f in functions:
        generator.add(f)
    return generator.dump()
