"""CasADi functions evaluated over a batch in C: one call per batch, SIMD lanes where the host has AVX.

:func:`batched_source` is the C of a set of CasADi functions, each with a loop over the batch
(``{name}_loop``, kernels/batch_loop.c) that gathers each item's entries from arrays of any
memory layout; :class:`BatchedFunctions` calls those loops through ``ctypes``.

Where the host has AVX (AVX-512: 8 lanes, AVX: 4; kernels/simd.h chooses by ``__AVX512F__`` /
``__AVX__``) the loop runs the items in SIMD lanes through a vector copy of each function,
``{name}_vec``: CasADi's straight-line C with every value a vector of GCC's vector extensions,
the same operations lane by lane (``+ - * /`` and sqrt are IEEE, the other functions libm's per
lane), so only the compiler's fused multiply-adds may round differently. That copy is the one
part generated here from CasADi's output (:func:`vector_function`), because CasADi's C uses
constructs GCC's vector types do not accept (``arg[0] ? arg[0][0] : 0``, scalar assignments,
comparisons as 0 / 1); everything else is the C in kernels/.

A function with ``cos`` and ``sin`` inputs (of joint angles) can have its loop compute them
from the angles (kernels/trig.c; glibc's vector functions over the lanes where libmvec is
linked, ``GP_MVEC``, kernels/simd_trig.c), in float64 or in float32.
"""

from __future__ import annotations

import ctypes
import re
import threading
from collections.abc import Callable
from pathlib import Path
from subprocess import CalledProcessError
from typing import Any, TypeVar

import numpy as np

from solvers.numerics.codegen import casadi_source, compile_cached, include, load_library

T = TypeVar("T")

ADDRESS_CACHE = 32
"""Shared inputs whose data address is kept (see :meth:`BatchedFunctions.shared_address`)."""
_FLOAT64 = np.dtype(np.float64)
_KERNELS = "solvers.numerics"

_OPERAND = r"(?:a\d+|-?\d+\.?\d*(?:e[+-]?\d+)?)"
_LITERAL = re.compile(r"-?\d+\.?\d*(?:e[+-]?\d+)?")
_VECTOR_RULES = [(re.compile(pattern.replace("OP", _OPERAND)), replacement) for pattern, replacement in (
    (r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0", r"arg[\1][\2]"),
    (r"\((OP)([-+*/])(OP)\)", r"(\1\2\3)"),
    (r"\(-(OP)\)", r"(-\1)"),
    (r"\((OP)(<|<=|==|!=)(OP)\)", r"gp_bool(\1\2\3)"),
    (r"\(!(OP)\)", r"gp_bool(\1==0.0)"),
    (r"\((OP)&&(OP)\)", r"gp_bool((\1!=0.0)&(\2!=0.0))"),
    (r"\((OP)\|\|(OP)\)", r"gp_bool((\1!=0.0)|(\2!=0.0))"),
    (r"\((OP)\?(OP):0\)", r"GP_SEL0(\1,\2)"),
    (r"\((OP)\?(OP):(OP)\)", r"GP_IF(\1,\2,\3)"),
    (r"casadi_sq\((OP)\)", r"(\1*\1)"),
    (r"casadi_(fmax|fmin)\((OP),(OP)\)", r"gp_\1(\2,\3)"),
    (r"(sqrt|sin|cos|tan|exp|log|asin|acos|atan|fabs|log1p)\((OP)\)", r"gp_\1(\2)"),
    (r"(atan2|pow)\((OP),(OP)\)", r"gp_\1(\2,\3)"),
)]


def trig_columns(q: np.ndarray, single: bool = False) -> np.ndarray:
    """(N, 2 n): the cosines then the sines of the angles ``q`` (N, n) by numpy (in float32 if
    ``single``), Fortran-ordered: the ``cos`` / ``sin`` inputs a loop otherwise computes itself."""
    n = q.shape[1]
    trig = np.empty((len(q), 2 * n), order="F")
    if single:
        q = q.astype(np.float32)
    np.cos(q, out=trig[:, :n])
    np.sin(q, out=trig[:, n:])
    return trig


class NotVectorisable(ValueError):
    """CasADi's C holds a construct :func:`vector_function` does not know (the batch then stays scalar)."""


def vector_expression(expression: str) -> str:
    """One right-hand side of CasADi's straight-line C on vectors (kernels/simd.h)."""
    if _LITERAL.fullmatch(expression):
        return f"gp_splat({expression})"
    for index, (pattern, replacement) in enumerate(_VECTOR_RULES):
        match = pattern.fullmatch(expression)
        if match:
            if index == 0:                      # an input entry
                return match.expand(replacement)
            groups = [f"gp_splat({g})" if g and _LITERAL.fullmatch(g) else g for g in match.groups()]
            return re.sub(r"\\(\d)", lambda m, groups=groups: groups[int(m.group(1)) - 1], replacement)
    raise NotVectorisable(expression)


def vector_function(code: str, name: str) -> str:
    """``name``'s CasADi function in ``code`` rewritten on vectors of batch items (``{name}_vec``),
    or :class:`NotVectorisable` for a construct the rewriting does not know."""
    wrapper = re.search(rf"int {name}\(const casadi_real\*\* arg.*?\{{\n  return (casadi_f\d+)\(", code, re.S)
    if wrapper is None:
        raise NotVectorisable(name)
    body = re.search(rf"static int {wrapper.group(1)}\(const casadi_real\*\* arg[^\n]*\{{\n(.*?)\n  return 0;\n\}}",
                     code, re.S)
    if body is None:
        raise NotVectorisable(name)
    lines = [f"static void {name}_vec(const gp_vec** arg, gp_vec** res) {{"]
    for line in body.group(1).split("\n"):
        if m := re.fullmatch(r"  casadi_real ((?:a\d+, )*a\d+);", line):
            lines.append(f"  gp_vec {m.group(1)};")
        elif m := re.fullmatch(r"  (a\d+)=(.*);", line):
            lines.append(f"  {m.group(1)}={vector_expression(m.group(2))};")
        elif m := re.fullmatch(rf"  if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=({_OPERAND});", line):
            value = m.group(3)
            lines.append(f"  res[{m.group(1)}][{m.group(2)}]={vector_expression(value) if value[0] != 'a' else value};")
        else:
            raise NotVectorisable(line)
    lines.append("}")
    return "\n".join(lines) + "\n"


def trig_inputs(f) -> tuple[int, int] | None:
    """The indices of ``f``'s ``cos`` and ``sin`` inputs, or None."""
    names = [f.sx_in(k)[0].name().rsplit("_", 1)[0] if f.nnz_in(k) else "" for k in range(f.n_in())]
    if "cos" in names and "sin" in names:
        return names.index("cos"), names.index("sin")
    return None


def loop_instance(f) -> str:
    """kernels/batch_loop.c instantiated for the CasADi function ``f`` (``{name}_loop``)."""
    sizes_in = [f.nnz_in(k) for k in range(f.n_in())]
    sizes_out = [f.nnz_out(k) for k in range(f.n_out())]
    defines = {"GP_F": f.name(), "GP_N_IN": f.n_in(), "GP_N_OUT": f.n_out(),
               "GP_IN_SIZES": ", ".join(map(str, sizes_in)), "GP_OUT_SIZES": ", ".join(map(str, sizes_out)),
               "GP_MAX_IN": max(sizes_in), "GP_MAX_OUT": max(sizes_out), "GP_SZ_ARG": max(1, f.sz_arg()),
               "GP_SZ_RES": max(1, f.sz_res()), "GP_SZ_IW": max(1, f.sz_iw()), "GP_SZ_W": max(1, f.sz_w())}
    trig = trig_inputs(f)
    if trig is not None:
        defines.update(GP_TRIG_COS=trig[0], GP_TRIG_SIN=trig[1], GP_N_TRIG=f.nnz_in(trig[0]))
    return "".join(f"#define {k} {v}\n" for k, v in defines.items()) + include(_KERNELS, "batch_loop.c")


def batched_source(functions, file_name: str, vectorise: bool = True, mvec: bool = False, kernels: str = "") -> str:
    """The C of ``functions`` (CasADi's, ``file_name`` prefixing its symbols), each with its loop
    over a batch; with ``vectorise`` (and a CasADi output :func:`vector_function` knows) the loops
    run SIMD lanes where the host has AVX; with ``mvec`` the lanes' cosines and sines are glibc's
    vector functions (the library then links libmvec). ``kernels``: further C compiled into the
    same library (placed before the vector code)."""
    code = ("#define GP_MVEC 1\n" if mvec else "") + casadi_source(functions, file_name)
    code += include(_KERNELS, "trig.c") + kernels
    vectors = {}
    if vectorise:
        try:
            vectors = {f.name(): vector_function(code, f.name()) for f in functions}
        except NotVectorisable:
            vectors = {}
    if vectors:
        code += (include(_KERNELS, "simd.h") + include(_KERNELS, "simd_trig.c") + "#if GP_LANES > 1\n"
                 + "".join(vectors.values()) + "#endif\n")
    return code + "".join(loop_instance(f) for f in functions)


def compile_batched(source: Callable[[bool, bool], str], cc: str, load: Callable[[Path], T]) -> T | None:
    """``load`` of the library of ``source(vectorise, mvec)`` (:func:`batched_source`): with the
    vector trig from libmvec; without it libm per lane; the scalar code alone if a compiler
    refuses the vectors. None when none of them compiles and loads."""
    for vectorise, mvec in ((True, True), (True, False), (False, False)):
        try:
            return load(compile_cached(source(vectorise, mvec), cc, ("-lmvec",) if mvec else ()))
        except (OSError, CalledProcessError):
            continue
    return None


class BatchedFunctions:
    """The loops of a library built from :func:`batched_source`, called on numpy arrays."""

    def __init__(self, library: Path, functions):
        self.library = load_library(library)
        self._n_in = {f.name(): f.n_in() for f in functions}
        self._n_out = {f.name(): f.n_out() for f in functions}
        self._loops = {}
        for name in self._n_in:
            loop = getattr(self.library, f"{name}_loop")
            loop.restype = ctypes.c_int
            loop.argtypes = [ctypes.c_longlong] + [ctypes.c_void_p] * 7
            self._loops[name] = loop
        self._local = threading.local()
        """Per thread and function, the ctypes arrays of pointers, steps and strides handed to the
        loop (reused: building them costs more than the loop on a small batch)."""
        self._addresses: dict[int, tuple[np.ndarray, int]] = {}
        """Data addresses of recently passed shared inputs (a caller passes the same vectors at
        every call and reading an address is not free), by ``id``, with the array itself (kept
        alive, so that the ``id`` is not reused while cached)."""
        self._derived: dict[tuple, tuple] = {}
        """Inputs derived from shared ones (:meth:`derived`)."""

    def kernel(self, name: str, argtypes: list) -> Any:
        """A hand-written C function of the library (returning an ``int`` status) with its
        ``ctypes`` argument types."""
        function = getattr(self.library, name)
        function.restype = ctypes.c_int
        function.argtypes = argtypes
        return function

    def derived(self, key: tuple, make: Callable[[], np.ndarray], source: np.ndarray | None = None) -> np.ndarray:
        """The input ``make()`` derived from a shared one, kept under ``key`` (while ``source``, when
        given, is the same array with the same values), so that the same array object is passed
        again and its address found in :meth:`shared_address`'s cache."""
        hit = self._derived.get(key)
        if hit is None or (source is not None and (hit[0] is not source or hit[2] != source.tobytes())):
            if len(self._derived) >= ADDRESS_CACHE:
                self._derived.clear()
            hit = self._derived[key] = (source, make(), None if source is None else source.tobytes())
        return hit[1]

    def shared_address(self, name: str, a: np.ndarray) -> int:
        """The address of a shared input (checked when first seen)."""
        hit = self._addresses.get(id(a))
        if hit is not None and hit[0] is a:
            return hit[1]
        if a.dtype is not _FLOAT64 or a.ndim != 1 or not a.flags.c_contiguous:
            raise ValueError(f"compiled {name}: a shared input must be a contiguous float64 vector, "
                             f"got {a.dtype} {a.shape}")
        if len(self._addresses) >= ADDRESS_CACHE:
            self._addresses.clear()
        address = a.ctypes.data
        self._addresses[id(a)] = (a, address)
        return address

    def _buffers(self, name: str):
        buffers = getattr(self._local, "buffers", None)
        if buffers is None:
            buffers = self._local.buffers = {}
        if name not in buffers:
            n_in, n_out = self._n_in[name], self._n_out[name]
            buffers[name] = ((ctypes.c_void_p * n_in)(), (ctypes.c_longlong * n_in)(), (ctypes.c_longlong * n_in)(),
                             (ctypes.c_void_p * n_out)(), (ctypes.c_longlong * n_out)(),
                             (ctypes.c_longlong * n_out)(), (ctypes.c_longlong * 4)())
        return buffers[name]

    def call(self, name: str, n: int, inputs, outputs, angles=None) -> None:
        """``inputs``/``outputs``: (array, first column) for a per-item block of an (N, m)
        array of any memory layout, or (1-D array, None) shared by every item; ``angles``: None
        (the ``cos`` and ``sin`` inputs given) or (array, first column, mode): the loop computes
        them from these joint angles, in float64 (mode 1) or float32 (mode 2), and their
        entries in ``inputs`` are ``(None, None)``."""
        buffers = self._buffers(name)
        per_call: dict[int, tuple[int, int, int, int]] = {}    # a per-item array's, once per call
        trig = buffers[6]
        trig[0] = 0
        if angles is not None:
            a, column, mode = angles
            layout = self._layout(name, a, n, per_call)
            trig[0], trig[1], trig[2], trig[3] = mode, layout[0] + column * layout[3], layout[1], layout[2]
        for items, (base, step, elem) in ((inputs, buffers[:3]), (outputs, buffers[3:6])):
            for k, (a, column) in enumerate(items):
                if a is None:                    # computed by the loop (angles)
                    base[k], step[k], elem[k] = None, 0, 1
                    continue
                if column is None:
                    base[k], step[k], elem[k] = self.shared_address(name, a), 0, 1
                    continue
                layout = self._layout(name, a, n, per_call)
                base[k], step[k], elem[k] = layout[0] + column * layout[3], layout[1], layout[2]
        if self._loops[name](n, *buffers):
            raise RuntimeError(f"compiled {name} failed")

    @staticmethod
    def _layout(name: str, a: np.ndarray, n: int, per_call: dict) -> tuple[int, int, int, int]:
        """A per-item array's address, item and column steps (entries) and column stride
        (bytes), checked; read once per call."""
        layout = per_call.get(id(a))
        if layout is None:
            strides = a.strides
            if a.dtype is not _FLOAT64 or a.ndim != 2 or a.shape[0] != n or strides[0] % 8 or strides[1] % 8:
                raise ValueError(f"compiled {name}: bad array argument {a.dtype} {a.shape}")
            layout = per_call[id(a)] = (a.ctypes.data, strides[0] // 8, strides[1] // 8, strides[1])
        return layout
