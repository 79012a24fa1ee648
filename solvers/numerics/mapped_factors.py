"""The NLP's traced factor types evaluated over many factors at once, for the factor-graph smoothers.

:class:`MappedFactors` maps one type of :class:`solvers.numerics.traced_factors.TracedFactors` (compiled to C
when a compiler is found) over ``n`` factors and keeps the mapped function and its buffers per
size, so that the next call of that size only copies its inputs in. The fixed-lag smoother's
window rows (:class:`solvers.fixed_lag.window_rows.CompiledRows`) and the batch smoother's robot rows
(:class:`CompiledObservationRows`) both use it: the same scalar definitions as the numpy residuals of
:mod:`graphpose.model.observations`, traced once (:mod:`graphpose.model.symbolic`), so the same rows to
round-off.
"""

from __future__ import annotations

from typing import Literal, overload

import numpy as np

from graphpose.model.motion import STATE_SIZE
from graphpose.model.problem import Problem
from graphpose.model.smoothing import Attachment, SmoothingConfig

MAPPED_SIZE_STEP = 32
"""The compiled types are mapped over at least this many factors (the rest evaluated on copies
and ignored): creating a mapped function costs ~0.4 ms, more than 32 robot samples."""
MAPPED_SIZE_LARGE = 512
"""Up to this many factors the mapped sizes double (:func:`mapped_size`); beyond, they are its
multiples."""


def mapped_size(n: int) -> int:
    """The size the compiled types are mapped over for ``n`` factors: :data:`MAPPED_SIZE_STEP`
    doubled until it holds them, or beyond :data:`MAPPED_SIZE_LARGE` a multiple of that. Each size
    keeps its mapped function and buffers (and CasADi's work memory), so an online window whose
    factor count varies maps to a few sizes, not one per step of 32. The padding rows are fewer
    than the factors below :data:`MAPPED_SIZE_LARGE`, and fewer than it beyond (a long batch's)."""
    M = MAPPED_SIZE_STEP
    while M < n and M < MAPPED_SIZE_LARGE:
        M *= 2
    return M if M >= n else -(-n // MAPPED_SIZE_LARGE) * MAPPED_SIZE_LARGE


class MappedFactors:
    """Values and Jacobians of many factors of one traced type per call (see the module)."""

    def __init__(self, problem: Problem, config: SmoothingConfig, compile: str, keypoint_offsets: bool = False):
        """``keypoint_offsets``: the keypoint type with the detector's offsets as an input (set
        by :meth:`run`), its data ending with their scale to pixels, its Jacobians with their
        columns after the knots' (:func:`solvers.numerics.traced_factors.factor_types`)."""
        from solvers.numerics.traced_factors import TracedFactors

        # Traced without a robust loss: the keypoint rows then are the plain whitened residual
        # and its Jacobian, which the callers' IRLS weights scale (the NLP's robust types carry
        # its own curvature correction instead).
        self.types = TracedFactors.of(problem, SmoothingConfig(robust="none"), False, compile,
                                      estimate_keypoint_offsets=keypoint_offsets)
        self.lengths = problem.body.lengths.as_array()
        self._mapped: dict[tuple[str, int], tuple] = {}

    @property
    def compiled(self) -> bool:
        """Whether the types run as C (else CasADi's virtual machine)."""
        return self.types.compiled

    @overload
    def run(self, name: str, xa: np.ndarray, xb: np.ndarray, data: np.ndarray,
            jacobians: Literal[True] = True, keypoint_offsets: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]: ...

    @overload
    def run(self, name: str, xa: np.ndarray, xb: np.ndarray, data: np.ndarray,
            jacobians: bool, keypoint_offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]: ...

    def run(self, name: str, xa: np.ndarray, xb: np.ndarray, data: np.ndarray,
            jacobians: bool = True, keypoint_offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Values (n, rows) and transposed Jacobians (n, 40 [+ 2 K], rows) on ``[x_a, x_b]``
        (and the keypoint offsets, when traced with them) of ``n`` factors of type ``name``
        (views into buffers that the next call of the type and size overwrites; Jacobians None
        without ``jacobians``). ``keypoint_offsets`` (2 K,): their values (default zero)."""
        n = len(xa)
        M = mapped_size(n)
        entry = self._mapped.get((name, M))
        if entry is None:   # mapped functions and their buffers per size, reused call to call
            entry = self._mapped[name, M] = self._map(name, M)
            for a, b in zip(entry[0], (xa, xb, data)):   # the rows past n: a valid input, evaluated and ignored
                a[...] = b[0]
        (ina, inb, indata, inoffsets), value, jacobian, (run_value, run_jacobian), _ = entry
        ina[:n], inb[:n], indata[:n] = xa, xb, data
        inoffsets[...] = 0.0 if keypoint_offsets is None else keypoint_offsets
        if not jacobians:
            run_value()
            return value[:n], None
        run_jacobian()   # the value too (one pass shares the chain's subexpressions)
        return value[:n], jacobian[:n]

    def _map(self, name: str, M: int) -> tuple:
        ft, types = self.types.types[name], self.types
        f = types.residual[name]
        # The inputs by name (the session-wide unknowns at their fixed values: the lengths, no
        # camera correction or time offset), so an added unknown does not shift them.
        fixed = {"lengths": self.lengths, "params": ft.values}
        inputs = []
        for i, input_name in enumerate(f.name_in()):
            size = f.size1_in(i) * f.size2_in(i)
            inputs.append(np.tile(fixed[input_name], (M, 1)) if input_name in fixed else np.zeros((M, size)))
        order = {n: i for i, n in enumerate(f.name_in())}
        value, jacobian = np.zeros((M, ft.rows)), np.zeros((M, 2 * STATE_SIZE + len(ft.globals), ft.rows))
        runs, keep = [], []
        for f, outputs in ((types.residual[name], [value]), (types.jacobian[name], [jacobian, value])):
            mapped = f.map(M)
            buffer, run = mapped.buffer()
            for i, a in enumerate(inputs):
                buffer.set_arg(i, memoryview(a))
            for i, out in enumerate(outputs):
                # numpy's stubs give ndarray __buffer__ only for Python >= 3.12; it is a buffer on every version
                buffer.set_res(i, memoryview(out))  # pyright: ignore[reportArgumentType]
            runs.append(run)
            keep.append((mapped, buffer))
        keep.append(inputs)   # the buffers point into every one of them
        return ((inputs[order["xa"]], inputs[order["xb"]], inputs[order["data"]], inputs[order["keypoint_offsets"]]),
                value, jacobian, runs, keep)


class CompiledObservationRows:
    """The robot samples' and camera frames' rows of a :class:`graphpose.model.smoothing.SmoothingProblem`
    from the compiled robot and keypoint factor types, as its
    :attr:`~graphpose.model.smoothing.SmoothingProblem.observation_rows`. On the 60 s bench session
    (12,000 robot samples, 1,787 frames), with Jacobians: ~38 ms against ~110 ms for the numpy
    stylus residual and its chain rule through the interpolation, ~3 ms against ~28 ms for the
    keypoints. The robot samples' factor data are packed once per attachment (cached by the
    attachment object); the frames' every call (their detections change as the keypoint
    offsets are corrected)."""

    def __init__(self, factors: MappedFactors, sensor):
        self.factors, self.sensor = factors, sensor
        self._robot: dict[int, tuple] = {}

    @classmethod
    def for_problem(cls, problem: Problem, compile: str) -> CompiledObservationRows | None:
        """The compiled rows of ``problem``'s observations; None when ``compile`` is ``"none"``,
        or when no C compiler (or no CasADi) is found and ``compile`` is ``"auto"`` (CasADi's
        virtual machine would be no faster than the numpy functions)."""
        if compile == "none":
            return None
        try:
            factors = MappedFactors(problem, SmoothingConfig(), compile)
        except ImportError:      # no CasADi (an optional extra)
            if compile == "jit":
                raise
            return None
        return cls(factors, problem.keypoints) if factors.compiled else None

    def _robot_data(self, att: Attachment, robot) -> np.ndarray:
        from solvers.numerics.traced_factors import robot_data

        hit = self._robot.get(id(att))
        if hit is not None and hit[0] is att and hit[1] is robot:
            return hit[2]
        data = robot_data(att, robot)
        self._robot[id(att)] = (att, robot, data)
        return data

    def _rows(self, name: str, X: np.ndarray, att: Attachment, data: np.ndarray, jacobians: bool) -> tuple:
        value, J = self.factors.run(name, X[att.interval], X[att.interval + 1], data, jacobians)
        # copies (the buffers are the next call's), the Jacobians' contiguous: the assembly reads any strides
        return value.copy(), None if J is None else np.swapaxes(J.copy(), 1, 2)

    def stylus(self, X: np.ndarray, att: Attachment, robot, jacobians: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """See :class:`graphpose.model.smoothing.ObservationRows`."""
        return self._rows("robot", X, att, self._robot_data(att, robot), jacobians)

    def keypoints(self, X: np.ndarray, att: Attachment, pixels: np.ndarray, confidence: np.ndarray,
                  jacobians: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """See :class:`graphpose.model.smoothing.ObservationRows`."""
        from solvers.numerics.traced_factors import frames_data

        if self.sensor is None:
            raise ValueError("camera frames given, but the problem has no keypoint sensor")
        return self._rows("keypoint", X, att, frames_data(self.sensor, att, pixels, confidence), jacobians)
