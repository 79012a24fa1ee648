"""Standard normal draws for a cloud of states stored coordinate-major: numpy's, in that memory
order (:class:`ColumnNormals`), or Box-Muller from float32 uniforms (:class:`Float32Normals`, the
particle filter's ``precision="float32"``)."""

from __future__ import annotations

import numpy as np


class ColumnNormals:
    """``rng.standard_normal`` drawn in the filter's memory order (each coordinate contiguous
    over the particles), so that the motion model's arithmetic on them stays fast."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def standard_normal(self, size) -> np.ndarray:
        shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        return self.rng.standard_normal(shape[::-1]).T

    def fill(self, out: np.ndarray) -> None:
        """``out`` (k, m) float64, C-contiguous, set to ``standard_normal((m, k)).T`` (the same draws)."""
        self.rng.standard_normal(out=out)


class Float32Normals:
    """Standard normal draws by the Box-Muller transform of float32 uniforms from ``rng``.

    Stands in for the Generator where the filter draws noise (``MotionModel.sample`` calls its
    ``standard_normal``). The tails end at sqrt(-2 ln 2^-24) = 5.8 sd (probability 7e-9 beyond).
    """

    def __init__(self, rng: np.random.Generator, model=None):
        self.rng = rng
        self.model = model
        """What does :meth:`fill`'s transform in compiled code (its ``box_muller(uniforms, out)``,
        e.g. the particle filter's :class:`solvers.pf.compiled.CompiledModel`), or None: numpy."""

    def standard_normal(self, size) -> np.ndarray:
        shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        n = int(np.prod(shape))
        half = (n + 1) // 2
        u = self.rng.random(2 * half, dtype=np.float32)
        radius = np.sqrt(np.float32(-2.0) * np.log(np.float32(1.0) - u[:half]))  # 1 - u in (0, 1]
        angle = np.float32(2.0 * np.pi) * u[half:]
        out = np.empty(2 * half, dtype=np.float32)
        np.multiply(radius, np.cos(angle), out=out[:half])
        np.multiply(radius, np.sin(angle), out=out[half:])
        return out[:n].reshape(shape[::-1]).T      # the filter's memory order, as ColumnNormals

    def fill(self, out: np.ndarray) -> None:
        """``out`` (k, m) float64, C-contiguous, set to ``standard_normal((m, k)).T``: the same
        uniforms and transform, by numpy or, with :attr:`model`, compiled (glibc's vector log / cos
        / sin: a few float32 ulp from numpy's, and faster)."""
        if self.model is None:
            out[...] = self.standard_normal(out.shape[::-1]).T
            return
        n = out.size
        self.model.box_muller(self.rng.random(2 * ((n + 1) // 2), dtype=np.float32), out.reshape(-1))
