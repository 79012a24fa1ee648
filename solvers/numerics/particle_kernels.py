"""The particle filter's numpy work outside the model's residuals, as hand-written C (kernels/*.c).

Each kernel is bit-identical to the numpy code it replaces (numpy's operations in numpy's order,
no fused multiply-adds; tests/test_pf_compiled_matches_numpy.py compares bit for bit): the
motion model's draw (:meth:`ParticleKernels.predict`, :meth:`graphpose.model.motion.MotionModel.sample`),
resampling with roughening (:meth:`ParticleKernels.roughen`,
:func:`solvers.numerics.resampling.roughen`) and systematic resampling
(:meth:`ParticleKernels.systematic`); the random draws stay numpy's, in the same order. The
float32 Box-Muller transform (:meth:`ParticleKernels.box_muller`,
:class:`solvers.numerics.normals.Float32Normals`) uses glibc's vector log / cos / sin and so
matches numpy's to a few float32 ulp only. They are compiled into the library of the filter's
batched functions (:func:`kernels_source`), whose loader subclasses :class:`ParticleKernels`.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from solvers.numerics.batched import BatchedFunctions
from solvers.numerics.codegen import include
from solvers.numerics.normals import ColumnNormals, Float32Normals

_FLOAT64 = np.dtype(np.float64)
_KERNELS = "solvers.numerics"
_LOWER, _UPPER = (np.ascontiguousarray(v, dtype=float) for v in (LOWER, UPPER))


def kernels_source() -> str:
    """The C of the kernels, to compile into a :func:`solvers.numerics.batched.batched_source` library."""
    return "".join(include(_KERNELS, name) for name in ("motion.c", "roughen.c", "systematic.c", "box_muller.c"))


def motion_noise(normals: ColumnNormals | Float32Normals, n: int, chunk: int, out: np.ndarray) -> np.ndarray:
    """The standard normals of one prediction of ``n`` states (:meth:`ParticleKernels.predict`'s
    ``noise``), drawn as ``MotionModel.sample`` draws them per chunk of ``chunk`` states (``n1``
    then ``n2``, each ``normals.standard_normal((m, 10))``): the same random stream, into ``out``
    (20 n,), returned."""
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        for block in (0, 1):
            offset = 2 * N_JOINTS * start + block * N_JOINTS * m
            normals.fill(out[offset:offset + N_JOINTS * m].reshape(N_JOINTS, m))
    return out


class ParticleKernels(BatchedFunctions):
    """The kernels of a library built with :func:`kernels_source`, called on numpy arrays."""

    def __init__(self, library: Path, functions):
        super().__init__(library, functions)
        i64, ptr, double = ctypes.c_longlong, ctypes.c_void_p, ctypes.c_double
        self._motion = self.kernel("gp_pf_motion", [i64, i64, ptr, i64, i64, ptr, i64, i64, ptr, ptr, ptr, ptr,
                                                    ctypes.c_int])
        self._roughen = self.kernel("gp_pf_roughen", [i64, ptr, i64, i64] + [ptr] * 3 + [double] * 2 + [ptr] * 5
                                    + [double] + [ptr] * 2)
        self._systematic = self.kernel("gp_pf_systematic", [i64, ptr, double, ptr, ptr])
        self._box_muller = self.kernel("gp_pf_box_muller", [i64, i64, ptr, ptr])

    def predict(self, x: np.ndarray, noise: np.ndarray, chunk: int, factors, clip: bool) -> np.ndarray:
        """The motion model's draw for every state in ``x`` (N, 20), float64, any layout: ``q' = q +
        dt qdot + a n1``, ``qdot' = qdot + b n1 + c n2`` with ``factors = (dt, a, b, c)`` from
        :meth:`graphpose.model.motion.MotionModel.sample_factors`, then, with ``clip``, the joint angles
        clipped to the limits as ``np.clip`` does; numpy's operations in numpy's order, no fused
        multiply-adds: bit-identical to ``MotionModel.sample`` and ``np.clip``. ``noise`` (20 N,)
        float64: per chunk of ``chunk`` particles (the last one shorter), its ``n1`` then ``n2``
        as (10, m) row-major blocks. Returns the new states (N, 20), Fortran-ordered."""
        n = len(x)
        if x.dtype is not _FLOAT64 or x.shape != (n, 2 * N_JOINTS) or x.strides[0] % 8 or x.strides[1] % 8:
            raise ValueError(f"compiled predict: bad states {x.dtype} {x.shape}")
        if noise.dtype is not _FLOAT64 or noise.shape != (2 * N_JOINTS * n,) or not noise.flags.c_contiguous:
            raise ValueError(f"compiled predict: bad noise {noise.dtype} {noise.shape}")
        dt, a, b, c = factors
        packed = np.concatenate([[dt], a, b, c]).astype(float, copy=False)
        out = np.empty((n, 2 * N_JOINTS), order="F")
        self._motion(n, chunk, x.ctypes.data, x.strides[0] // 8, x.strides[1] // 8, out.ctypes.data, 1, n,
                     noise.ctypes.data, packed.ctypes.data, _LOWER.ctypes.data, _UPPER.ctypes.data, int(clip))
        return out

    def box_muller(self, uniforms: np.ndarray, out: np.ndarray) -> None:
        """:class:`solvers.numerics.normals.Float32Normals`' transform of ``2 half`` float32
        ``uniforms`` into the first ``out.size`` standard normals, written to ``out`` (float64,
        C-contiguous, at most ``2 half`` entries) in its order; float32 arithmetic as numpy's, glibc's
        vector log / cos / sin (a few float32 ulp from numpy's)."""
        if uniforms.dtype != np.float32 or uniforms.ndim != 1 or len(uniforms) % 2 or not uniforms.flags.c_contiguous:
            raise ValueError(f"compiled box_muller: bad uniforms {uniforms.dtype} {uniforms.shape}")
        if out.dtype is not _FLOAT64 or not out.flags.c_contiguous or out.size > len(uniforms):
            raise ValueError(f"compiled box_muller: bad output {out.dtype} {out.shape}")
        self._box_muller(len(uniforms) // 2, out.size, uniforms.ctypes.data, out.ctypes.data)

    def systematic(self, weights: np.ndarray, u: float) -> np.ndarray:
        """:func:`solvers.numerics.resampling.systematic`'s ancestors (N,) for normalised ``weights`` (N,)
        and its uniform draw ``u``, by one merge instead of a binary search per particle: the
        same indices."""
        weights = np.ascontiguousarray(weights, dtype=float)
        if weights.ndim != 1:
            raise ValueError(f"compiled systematic: bad weights {weights.shape}")
        n = len(weights)
        out, cumulative = np.empty(n, dtype=np.intp), np.empty(n)
        self._systematic(n, weights.ctypes.data, float(u), out.ctypes.data, cumulative.ctypes.data)
        return out

    def roughen(self, x: np.ndarray, ancestors: np.ndarray, z: np.ndarray, factor: float, rate: float,
                scale: np.ndarray, preserved: np.ndarray | None = None, noise: np.ndarray | None = None,
                mean: np.ndarray | None = None, hsd: np.ndarray | None = None, shrink: float = 1.0) -> np.ndarray:
        """Resampling with roughening, as :func:`solvers.numerics.resampling.roughen`
        does it, bit for bit: the ancestors' states ``x[ancestors]``, then ``x + z.T *
        spread`` with ``spread = np.ptp(x, axis=0) * factor * rate * scale``; for the ``preserved``
        coordinates (boolean (20,), with ``noise`` (k, N), ``mean`` and ``hsd`` (k,)) then ``mean +
        shrink * (x - mean) + hsd * noise.T``; then the joint angles clipped to the limits.
        ``x`` (N, 20) float64 any layout, ``ancestors`` (N,) indices, ``z`` (20, N) row-major.
        Returns the new states (N, 20), Fortran-ordered."""
        n = len(ancestors)
        if x.dtype is not _FLOAT64 or x.ndim != 2 or x.shape[1] != 2 * N_JOINTS or x.strides[0] % 8 or x.strides[1] % 8:
            raise ValueError(f"compiled roughen: bad states {x.dtype} {x.shape}")
        ancestors = np.ascontiguousarray(ancestors, dtype=np.int64)
        if n and not (0 <= ancestors.min() and ancestors.max() < len(x)):
            raise ValueError("compiled roughen: ancestor out of range")
        z = np.ascontiguousarray(z, dtype=float)
        if z.shape != (2 * N_JOINTS, n):
            raise ValueError(f"compiled roughen: bad normals {z.shape}")
        keep = np.full(2 * N_JOINTS, -1, dtype=np.int64)
        if preserved is not None and np.any(preserved):
            keep[np.flatnonzero(preserved)] = np.arange(int(np.count_nonzero(preserved)))
            noise, mean, hsd = (np.ascontiguousarray(a, dtype=float) for a in (noise, mean, hsd))
            k = int(np.count_nonzero(preserved))
            if noise.shape != (k, n) or mean.shape != (k,) or hsd.shape != (k,):
                raise ValueError("compiled roughen: bad preserved-kernel inputs")
        else:
            noise = mean = hsd = np.zeros(1)
        scale = np.ascontiguousarray(scale, dtype=float)
        if scale.shape != (2 * N_JOINTS,):
            raise ValueError(f"compiled roughen: bad scale {scale.shape}")
        out = np.empty((n, 2 * N_JOINTS), order="F")
        self._roughen(n, x.ctypes.data, x.strides[0] // 8, x.strides[1] // 8, ancestors.ctypes.data,
                      out.ctypes.data, z.ctypes.data, float(factor), float(rate), scale.ctypes.data,
                      keep.ctypes.data, noise.ctypes.data, mean.ctypes.data, hsd.ctypes.data, float(shrink),
                      _LOWER.ctypes.data, _UPPER.ctypes.data)
        return out

    def roughen_drawn(self, x: np.ndarray, ancestors: np.ndarray, normals: ColumnNormals | Float32Normals,
                      buffer: np.ndarray, factor: float, rate: float, scale: np.ndarray,
                      preserved: np.ndarray | None = None, moments: tuple[np.ndarray, np.ndarray] | None = None,
                      ) -> np.ndarray:
        """:func:`solvers.numerics.resampling.roughen` in one compiled pass (:meth:`roughen`), on
        the same draws from ``normals`` (``buffer``: (20 N,) or longer, reused for Gordon's jitter)."""
        n = len(ancestors)
        z = buffer[:2 * N_JOINTS * n].reshape(2 * N_JOINTS, n)
        normals.fill(z)
        if moments is None or preserved is None:
            return self.roughen(x, ancestors, z, factor, rate, scale)
        mean, sd = moments
        noise = np.empty((len(mean), n))
        normals.fill(noise)
        return self.roughen(x, ancestors, z, factor, rate, scale, preserved, noise, mean, factor * sd,
                            np.sqrt(1.0 - factor * factor))
