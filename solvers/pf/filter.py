"""The paper's particle filter, vectorised over particles, online and offline.

The paper (Sec. 4.2, 5.3): particles drawn uniformly over the joint ranges with zero
velocities; propagation by the constant-velocity model; weights from the robot likelihood, the
keypoint likelihood or both, times the posture validity v_p; normalisation and resampling; the
most probable particle reported. That is ``proposal="bootstrap"`` with the paper's noise
(:mod:`graphpose.model.noise`), N = 500 and resampling at every update.

In 20 dimensions against the paper's tight noise the bootstrap filter degenerates (the
effective sample size falls to a handful). The documented remedies are options here:

- ``likelihood_inflation`` (k): weights use every deviation multiplied by k (a tempered
  likelihood, exponent 1/k^2);
- ``roughening`` (K): after resampling, each state coordinate is jittered by
  ``K * range * N^(-1/20)`` (Gordon, Salmond & Smith 1993);
- ``proposal="manifold"``: at every robot sample each particle is moved onto the measured
  stylus pose and twist by the smallest joint correction (Gauss-Newton on the whitened pose
  residual, then on the twist), so the particles explore only the arm's redundancy (the null
  space of the stylus Jacobian) and the keypoints choose among them. The first robot sample
  projects the uniform initial particles the same way. The correction is treated as part of
  the proposal and not weighted (the robot residual left after it is); this is an
  approximation of the optimal proposal for a near-exact robot measurement.
- ``reset_fraction`` (sensor resetting, :mod:`solvers.pf.reset`): at every camera frame a
  fraction of the particles is drawn around a per-frame inverse-kinematics solution of the
  stylus pose and the keypoints, in the null space of the stylus, with the weights of that
  mixture proposal for a model in which the posture is, with a small probability per frame,
  redrawn from the initial prior. It undoes sample impoverishment: under occlusion the cloud
  can collapse on a wrong trunk-rotation / arm-swivel branch and, without it, never come back.
  ``reset_gate_nats`` optionally draws only at the frames whose keypoints contradict the cloud.

Numerics: log-weights throughout, resampling when the effective sample size falls below
``ess_threshold * N``, and a collapse (no finite weight) re-spreads the particles around the
last estimate and is counted in the diagnostics. Particles outside the joint limits get zero
weight (the paper's truncated limits); the manifold proposal instead clips its predictions and
corrections to the limits, so that a cloud still spread over the whole range (where roughening
leaves many particles on a limit) is not wiped out by one prediction.

How the fast path works (compiled C of the same model, bit-identical kernels, the particles'
memory order, float32): docs/particle_filter.md.

The settings are :class:`solvers.pf.config.ParticleFilterConfig` (importable from here too), the
noise draws :mod:`solvers.numerics.normals`; the figures behind the defaults are in
docs/particle_filter.md.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict
from typing import NamedTuple

import numpy as np

from graphpose.model.estimate import Estimate
from graphpose.model.inverse_kinematics import ik_step, manifold_step
from graphpose.model.joints import LOWER, N_JOINTS, UPPER, sample_uniform, within_limits
from graphpose.model.kinematics import forward_kinematics
from graphpose.model.motion import STATE_SIZE
from graphpose.model.observability import nearest_keypoints, unseen_joints
from graphpose.model.observations import (
    StylusMeasurement,
    keypoint_inputs,
    keypoint_residual,
    stylus_residual,
)
from graphpose.model.parameters import body_parameters, camera_parameters, measurement_vector, robot_parameters
from graphpose.model.problem import Problem
from solvers.numerics.normals import ColumnNormals, Float32Normals
from solvers.numerics.particle_kernels import motion_noise
from solvers.numerics.resampling import SCHEMES, preserved_moments, roughen
from solvers.pf.compiled import compiled_model
from solvers.pf.config import ParticleFilterConfig, Precision, Proposal
from solvers.pf.reset import SensorReset, evidence_gap

__all__ = ["ColumnNormals", "FilterState", "Float32Normals", "ParticleFilter", "ParticleFilterConfig",
           "PREDICT_CHUNK", "Precision", "Proposal", "run_particle_filter"]

_FIRST_PROJECTION_ITERATIONS = 8
"""Gauss-Newton steps that bring the uniform initial particles onto the first stylus pose."""
PREDICT_CHUNK = 4096
"""Particles per call of the motion model: its temporaries then stay small enough to be reused
instead of freshly mapped (the timing that chose it: docs/particle_filter.md)."""


class FilterState(NamedTuple):
    """What the online filter reports after an update."""

    t: float
    q: np.ndarray
    """(10,) the most probable particle's joint angles, rad (the paper's estimate)."""
    qdot: np.ndarray
    """(10,) its joint rates, rad/s."""
    mean: np.ndarray
    """(10,) weighted mean of the joint angles, rad."""
    std: np.ndarray
    """(10,) weighted standard deviation of the joint angles, rad."""
    ess: float
    """Effective sample size after the update (before any resampling)."""


class ParticleFilter:
    """Online particle filter: feed robot samples and camera frames in time order."""

    def __init__(self, problem: Problem, config: ParticleFilterConfig, rng: np.random.Generator, t0: float):
        self.problem, self.config, self.rng = problem, config, rng
        self.normals = Float32Normals(rng) if config.precision == "float32" else ColumnNormals(rng)
        """Where the process and roughening noise come from."""
        self.validity = None
        if config.use_validity:
            from graphpose.model.validity import PostureValidity

            self.validity = PostureValidity.from_package("float32")
        n = config.n_particles
        self._x = np.zeros((n, STATE_SIZE), order="F")
        self._x[:, :N_JOINTS] = sample_uniform(rng, n)
        self.log_w = np.full(n, -np.log(n))
        self.t = float(t0)
        self.projected = False
        self.stats = {"updates": 0, "resamplings": 0, "collapses": 0, "ess_sum": 0.0, "ess_min": float(n),
                      "resets": 0, "reset_takeovers": 0, "reset_gated": 0}
        unseen = unseen_joints(problem)
        self.unseen = np.tile(unseen & (config.decouple_unseen and self.validity is None), 2)
        """State coordinates no sensor observes, kept through resampling (``decouple_unseen``)."""
        self._last = self._summary(float(n))
        self.roughening_scale = np.ones(STATE_SIZE)
        self.preserved = np.zeros(STATE_SIZE, dtype=bool)
        """State coordinates that get the spread-preserving kernel (``unobserved_kernel``)."""
        self._nearest_keypoints = nearest_keypoints(problem) if problem.keypoints is not None else None
        self._detections: dict[bytes, tuple[np.ndarray | None, np.ndarray]] = {}
        """:meth:`_note_detections`' results by detection pattern."""
        self.fast = None
        self._single = config.precision == "float32"
        """The compiled loops compute the joint angles' cosines and sines in float32."""
        if config.compiled:
            indices = problem.keypoints.landmark_indices if problem.keypoints is not None else ()
            self.fast = compiled_model(indices)
        if self.fast is not None:
            if isinstance(self.normals, Float32Normals):
                self.normals.model = self.fast
            self._body = body_parameters(problem.body)
            self._robot = robot_parameters(problem.stylus) if problem.stylus is not None else None
            self._camera = camera_parameters(problem.keypoints) if problem.keypoints is not None else None
        self._measurement_cache: tuple[StylusMeasurement, np.ndarray] | None = None
        self._noise: np.ndarray | None = None
        """The compiled prediction's standard normals (reused)."""
        self._measurement: StylusMeasurement | None = None
        """The latest robot sample (the reset's inverse kinematics puts the hand there)."""
        self.reset = None
        if config.reset_fraction > 0 and problem.uses_keypoints:
            self.reset = SensorReset(rng, config.reset_hypotheses, config.reset_iterations, config.reset_widening,
                                     config.likelihood_inflation, np.flatnonzero(~unseen))
        self._reset_rows: np.ndarray | None = None
        """The rows drawn by the reset at the latest camera frame (for the diagnostics)."""

    @property
    def x(self) -> np.ndarray:
        """(N, 20) the particles' states. Stored with each coordinate contiguous over the
        particles (Fortran order): numpy's element-wise work on the joint angles or rates alone
        (``x[:, :10]``) is then one long loop instead of N loops of 10."""
        return self._x

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self._x = np.asfortranarray(value, dtype=float)

    # The filter steps.

    def predict(self, t: float) -> None:
        """Propagate every particle to time ``t`` by the motion model."""
        dt = t - self.t
        if dt < 0:
            raise ValueError(f"observations must come in time order: {t} s after {self.t} s")
        if dt > 0 and self.fast is not None:
            noise = motion_noise(self.normals, len(self.x), PREDICT_CHUNK, self._noise_buffer(len(self.x)))
            self._x = self.fast.predict(self.x, noise, PREDICT_CHUNK,
                                        self.problem.motion.sample_factors(dt), self.config.proposal == "manifold")
            self.t = t
        elif dt > 0:
            x, n = self.x, len(self.x)
            if n <= PREDICT_CHUNK:
                x_new = self.problem.motion.sample(self.normals, x, dt)
            else:
                x_new = np.empty_like(x, order="F")
                for start in range(0, n, PREDICT_CHUNK):
                    x_new[start:start + PREDICT_CHUNK] = self.problem.motion.sample(
                        self.normals, x[start:start + PREDICT_CHUNK], dt)
            self.x = x_new
            if self.config.proposal == "manifold":
                # the manifold proposal keeps its particles inside the limits (see the module docstring)
                np.clip(self.x[:, :N_JOINTS], LOWER, UPPER, out=self.x[:, :N_JOINTS])
            self.t = t

    def _noise_buffer(self, n: int) -> np.ndarray:
        """A reused (20 n,) float64 buffer for the compiled path's standard normals."""
        if self._noise is None or len(self._noise) != STATE_SIZE * n:
            self._noise = np.empty(STATE_SIZE * n)
        return self._noise

    def update_robot(self, t: float, measurement: StylusMeasurement) -> FilterState:
        """A robot sample: predict to ``t``, then weight (and, for the manifold proposal, move)."""
        self.predict(t)
        if not self.problem.uses_stylus:
            return self._last
        self._measurement = measurement
        self._measurement_cache = None            # (a caller may reuse a sample object with new values)
        if self.config.proposal == "manifold":
            squares = self._project(measurement)
        elif self.fast is not None:
            squares = self.fast.stylus_sum_of_squares(None, self.x, self._body, self._robot,
                                                      self._measurement_vector(measurement), self._single)
        else:
            kin = forward_kinematics(self.problem.body, self.x[:, :N_JOINTS])
            r = stylus_residual(self.problem.require_stylus(), kin, self.x[:, N_JOINTS:], measurement).value
            squares = np.sum(r * r, axis=1)
        return self._reweight(-0.5 * squares / self.config.likelihood_inflation**2)

    def update_likelihood(self, t: float, log_likelihood: Callable[[np.ndarray], np.ndarray]) -> FilterState:
        """Any other measurement: predict to ``t`` and weight by ``log_likelihood(states (N, 20)) -> (N,)``."""
        self.predict(t)
        return self._reweight(np.asarray(log_likelihood(self.x), dtype=float) / self.config.likelihood_inflation**2)

    def update_camera(self, t: float, pixels: np.ndarray, confidence: np.ndarray) -> FilterState:
        """A camera frame's keypoints (K, 2) px and confidences (K,), in the sensor's landmark order."""
        self.predict(t)
        if not self.problem.uses_keypoints:
            return self._record()
        observed, weight = keypoint_inputs(self.problem.require_keypoints(), pixels, confidence)
        detected = bool(np.any(weight))
        frame = None if self.fast is None else _contiguous_inputs(observed, weight)
        refined = None
        if self.reset is not None and (self._measurement is not None or not self.problem.uses_stylus) and detected:
            refined = self._refine(pixels, confidence, observed, weight, frame)
            if refined is not None and self.config.reset_gate_nats == 0:
                self._draw(refined)            # ungated: draw at every frame (before the likelihood)
        if not detected:
            return self._record()      # nothing detected: no information
        self._note_detections(weight)
        squares = self._keypoint_squares(self.x, pixels, confidence, frame)
        if refined is not None and self.config.reset_gate_nats > 0:
            squares = self._gated_draw(refined, squares, pixels, confidence, frame)
        return self._reweight(-0.5 * squares / self.config.likelihood_inflation**2)

    def inject(self, rows: np.ndarray, states: np.ndarray, log_ratio: np.ndarray) -> None:
        """The mixture proposal's weights: particles ``rows`` are replaced by ``states`` (n, 20),
        drawn from a reset proposal ``g`` for a model in which the state is redrawn from ``r``
        with probability ``reset_probability``; ``log_ratio`` (n,) is ``log r - log g`` of each.
        Call after :meth:`predict` and before the likelihood (see :mod:`solvers.pf.reset`)."""
        eps, beta = self.config.reset_probability, len(rows) / self.config.n_particles
        log_w = self.log_w + (np.log1p(-eps) - np.log1p(-beta))
        log_w[rows] = self.log_w[rows] + np.log(eps) - np.log(beta) + log_ratio
        self.log_w = log_w
        self.x[rows] = states
        self._reset_rows = rows
        self.stats["resets"] += 1

    def _measurement_vector(self, measurement: StylusMeasurement) -> np.ndarray:
        """:func:`solvers.pf.compiled.measurement_vector` of a robot sample, computed once per sample
        (the manifold step, the inverse kinematics and the reset's manifold step take it)."""
        cached = self._measurement_cache
        if cached is None or cached[0] is not measurement:
            cached = self._measurement_cache = (measurement, measurement_vector(measurement))
        return cached[1]

    def _refine(self, pixels: np.ndarray, confidence: np.ndarray, observed: np.ndarray,
                weight: np.ndarray, frame: tuple[np.ndarray, np.ndarray] | None = None,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The reset's inverse kinematics at a camera frame (:meth:`SensorReset.refine`): the best
        hypothesis and its Jacobians, None when the frame gets no reset."""
        reset, measurement = self._reset_inputs()
        fast = self.fast
        if fast is not None and measurement is not None:
            m = self._measurement_vector(measurement)
            cam_pixels, w = frame if frame is not None else _contiguous_inputs(observed, weight)

            def step(q, scales):
                return fast.ik_step(q, None, self._body, self._robot, m, self._camera, cam_pixels, w, scales)
        else:
            def step(q, scales):
                return ik_step(self.problem, q, measurement, pixels, confidence, scales)
        return reset.refine(self._last.q, step)

    def _reset_inputs(self) -> tuple[SensorReset, StylusMeasurement | None]:
        """The reset and the latest robot sample (None camera alone): a fused frame's reset runs only with both."""
        if self.reset is None or (self._measurement is None and self.problem.uses_stylus):
            raise ValueError("a camera frame's reset needs the reset enabled and a robot sample before the frame")
        return self.reset, self._measurement

    def _draw(self, refined: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
        """Draw ``reset_fraction`` of the particles around the refined hypothesis, move them onto
        the stylus manifold and weight them for the mixture proposal (:meth:`inject`); returns
        the rows drawn."""
        centre, J_pose, J_k = refined
        n = self.config.n_particles
        count = max(1, int(round(self.config.reset_fraction * n)))
        # which particles the reset draws: a systematic subset, independent of their states
        rows = (self.rng.random() + np.arange(count)) * (n / count)
        rows = np.minimum(rows.astype(np.intp), n - 1)
        reset, measurement = self._reset_inputs()
        q, log_ratio = reset.draw(centre, J_pose, J_k, count)
        states = np.asfortranarray(self.x[rows])    # the rates, and the joints no draw sets, are the particle's
        states[:, reset.free] = q[:, reset.free]
        if measurement is not None:                 # (camera alone: no stylus manifold to move onto)
            states, left = self._manifold_steps(states, measurement, 1)
            # the residual the manifold step leaves is weighted as at a robot sample
            log_ratio = log_ratio - 0.5 * left / self.config.likelihood_inflation**2
        self.inject(rows, states, log_ratio)
        return rows

    def _gated_draw(self, refined: tuple[np.ndarray, np.ndarray, np.ndarray], squares: np.ndarray,
                    pixels: np.ndarray, confidence: np.ndarray,
                    frame: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The gated reset (``reset_gate_nats`` > 0), after the predicted cloud's keypoint sums of
        squares ``squares`` (N,): draw only when the best hypothesis explains the frame's
        keypoints better than the cloud by more than the margin (:func:`solvers.pf.reset.evidence_gap`);
        returns the sums of squares of the particles as they then are (the drawn rows'
        recomputed)."""
        k2 = self.config.likelihood_inflation**2
        centre = refined[0]
        gap = evidence_gap(self.log_w, -0.5 * squares / k2,
                           -0.5 * self._keypoint_squares(centre[None], pixels, confidence, frame)[0] / k2)
        if not gap > self.config.reset_gate_nats:
            self.stats["reset_gated"] += 1
            return squares
        rows = self._draw(refined)
        squares = squares.copy()
        squares[rows] = self._keypoint_squares(self.x[rows], pixels, confidence, frame)
        return squares

    def _keypoint_squares(self, x: np.ndarray, pixels: np.ndarray, confidence: np.ndarray,
                          frame: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The keypoint sums of squares (n,) of states or postures ``x`` (n, >= 10) at a frame
        (``frame``: its :func:`_contiguous_inputs`, computed here if not given)."""
        if self.fast is not None:
            if frame is None:
                frame = _contiguous_inputs(*keypoint_inputs(self.problem.require_keypoints(), pixels, confidence))
            return self.fast.keypoint_sum_of_squares(None, self._body, self._camera, frame[0], frame[1], q=x,
                                                     single=self._single)
        q = np.asfortranarray(x[:, :N_JOINTS])
        kin = forward_kinematics(self.problem.body, q)
        r = keypoint_residual(self.problem.require_keypoints(), kin, pixels, confidence)
        return np.sum(r.value ** 2, axis=(1, 2))

    def _note_detections(self, weight: np.ndarray) -> None:
        """Which joints the frame's detections, weights (K,), inform: sets :attr:`roughening_scale`."""
        preserve = self.config.unobserved_kernel == "preserve"
        if self.config.roughening_unobserved == 1.0 and not preserve:
            return
        detected = np.asarray(weight) > 0
        key = detected.tobytes()
        cached = self._detections.get(key)          # a few detection patterns recur frame after frame
        if cached is None:
            if self._nearest_keypoints is None:
                raise ValueError("keypoint detections given to a filter whose problem has no camera sensor")
            informed = np.array([k is None or bool(np.any(detected[k])) for k in self._nearest_keypoints])
            informed = np.concatenate([informed, informed])
            if preserve:
                cached = (~informed, informed.astype(float))
            else:
                cached = (None, np.where(informed, 1.0, self.config.roughening_unobserved))
            self._detections[key] = cached
        if preserve:
            preserved = cached[0]
            assert preserved is not None        # cached with the preserve kernel's mask
            self.preserved = preserved.copy()
        self.roughening_scale = cached[1].copy()

    def _project(self, measurement: StylusMeasurement) -> np.ndarray:
        """The manifold proposal: the smallest corrections onto the measured pose (in q) and twist
        (in qdot); returns the sum of squares of the whitened residual left, to first order."""
        iterations = self.config.manifold_iterations if self.projected else _FIRST_PROJECTION_ITERATIONS
        self.projected = True
        self.x, squares = self._manifold_steps(self.x, measurement, iterations)
        return squares

    def _manifold_steps(self, x: np.ndarray, measurement: StylusMeasurement,
                        iterations: int) -> tuple[np.ndarray, np.ndarray]:
        """``iterations`` Gauss-Newton steps of the manifold proposal on states ``x`` (n, 20):
        the moved states and the sum of squares of the residual left, to first order."""
        if self.fast is not None:
            m = self._measurement_vector(measurement)
            for _ in range(iterations):
                x, squares = self.fast.project(None, x, self._body, self._robot, m, self._single)
            return x, squares
        q, qdot = x[:, :N_JOINTS], x[:, N_JOINTS:]
        for _ in range(iterations):
            q, qdot, squares = manifold_step(self.problem, q, qdot, measurement)
        return np.asfortranarray(np.concatenate([q, qdot], axis=1)), squares

    def _reweight(self, log_likelihood: np.ndarray) -> FilterState:
        log_w = self.log_w + log_likelihood
        q = self.x[:, :N_JOINTS]
        log_w = np.where(within_limits(q), log_w, -np.inf)
        if self.validity is not None:
            log_w = log_w + self.validity.log_validity(q)
        finite = np.isfinite(log_w)
        rows, self._reset_rows = self._reset_rows, None
        if not finite.any():
            self._recover()
            return self._record()
        # (the array methods: numpy's reductions without the function wrappers' overhead)
        log_w = np.where(finite, log_w - log_w[finite].max(), -np.inf)
        log_w -= np.log(np.exp(log_w).sum())
        self.log_w = log_w
        w = np.exp(log_w)
        if rows is not None and w[rows].sum() > 0.5:
            self.stats["reset_takeovers"] += 1     # the reset's particles carry most of the weight
        ess = float(1.0 / (w * w).sum())
        self.stats["updates"] += 1
        self.stats["ess_sum"] += ess
        self.stats["ess_min"] = min(self.stats["ess_min"], ess)
        self._last = self._summary(ess, w)
        state = self._last
        if ess < self.config.ess_threshold * self.config.n_particles:
            unseen = self.x[:, self.unseen]      # (a copy) no weight depends on them: their posterior is their prior
            self._resample(w)
            self.x[:, self.unseen] = unseen
        return state

    def _resample(self, w: np.ndarray) -> None:
        n, factor = self.config.n_particles, self.config.roughening
        moments = None                          # the spread-preserving kernel's, before resampling
        if factor > 0 and bool(np.any(self.preserved)):
            moments = preserved_moments(self.x, w, self.preserved)
        if self.fast is not None and self.config.resampling == "systematic":
            ancestors = self.fast.systematic(w, self.rng.random())     # the same draw and indices
        else:
            ancestors = SCHEMES[self.config.resampling](w, self.rng)
        rate = n ** (-1.0 / STATE_SIZE)
        if self.fast is not None and factor > 0:     # the same in one compiled pass, on the same draws
            self._x = self.fast.roughen_drawn(self.x, ancestors, self.normals, self._noise_buffer(n), factor, rate,
                                              self.roughening_scale, self.preserved, moments)
        else:
            self.x = roughen(self.x, ancestors, self.normals, factor, rate, self.roughening_scale, self.preserved,
                             moments)
        self.log_w = np.full(n, -np.log(n))
        self.stats["resamplings"] += 1

    def _recover(self) -> None:
        """Every weight vanished: re-spread the particles around the last estimate."""
        n = self.config.n_particles
        centre = np.concatenate([self._last.q, self._last.qdot])
        spread = np.concatenate([np.maximum(self._last.std, np.deg2rad(5.0)), np.full(N_JOINTS, 0.2)])
        self.x = centre + self.rng.standard_normal((n, STATE_SIZE)) * spread
        self.x[:, :N_JOINTS] = np.clip(self.x[:, :N_JOINTS], LOWER, UPPER)
        self.log_w = np.full(n, -np.log(n))
        self.stats["collapses"] += 1

    # Reporting.

    def _summary(self, ess: float, w: np.ndarray | None = None) -> FilterState:
        """The estimate of the current particles; ``w``: ``exp(log_w)`` if already computed."""
        w = np.exp(self.log_w) if w is None else w
        best = int(self.log_w.argmax())
        q = self.x[:, :N_JOINTS]
        mean = w @ q
        std = np.sqrt(np.maximum(w @ (q - mean) ** 2, 0.0))
        unseen = self.unseen[:N_JOINTS]
        if unseen.any():        # their weights carry nothing about them: the cloud's own spread
            u = q[:, unseen]
            mean[unseen], std[unseen] = u.mean(axis=0), u.std(axis=0)
        return FilterState(self.t, q[best].copy(), self.x[best, N_JOINTS:].copy(), mean, std, ess)

    def _record(self, ess: float | None = None) -> FilterState:
        self._last = self._summary(self._last.ess if ess is None else ess)
        return self._last

    @property
    def state(self) -> FilterState:
        return self._last

    def diagnostics(self) -> dict:
        updates = max(1, self.stats["updates"])
        return {"updates": self.stats["updates"], "resamplings": self.stats["resamplings"],
                "collapses": self.stats["collapses"], "ess_mean": self.stats["ess_sum"] / updates,
                "ess_min": self.stats["ess_min"], "resets": self.stats["resets"],
                "reset_takeovers": self.stats["reset_takeovers"], "reset_gated": self.stats["reset_gated"]}


def run_particle_filter(session, problem: Problem, config: ParticleFilterConfig, seed: int,
                        progress=None) -> Estimate:
    """Filter a recorded session; one estimate per camera frame (in robot mode too).

    ``progress``, when given, is called with the fraction done now and then.
    """
    rng = np.random.default_rng(seed)
    robot, camera = session.robot, session.keypoints
    start = session.start if session.start is not None else 0.0
    total = session.n_observations
    pf = ParticleFilter(problem, config, rng, start)
    F = len(camera.t)
    out_q, out_qdot, out_mean, out_std = (np.zeros((F, N_JOINTS)) for _ in range(4))
    started = time.perf_counter()
    for step, (t, kind, i) in enumerate(session.events()):     # one at a time: no arrays of every event
        if kind == 0:
            pf.update_robot(float(t), robot.measurement(i))
        else:
            state = pf.update_camera(float(t), camera.pixels[i], camera.confidence[i])
            out_q[i], out_qdot[i], out_mean[i], out_std[i] = state.q, state.qdot, state.mean, state.std
        if progress is not None and step % 200 == 0:
            progress(step / total)
    elapsed = time.perf_counter() - started
    diagnostics = pf.diagnostics() | {"wall_time_s": elapsed, "events": total,
                                      "seconds_per_event": elapsed / max(1, total),
                                      "config": asdict(config), "seed": seed}
    return Estimate(camera.t.copy(), out_q, out_qdot, out_std, out_mean, "pf", problem.mode, diagnostics)


def _contiguous_inputs(observed: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A frame's keypoint inputs as the compiled functions take them: contiguous pixels (2K,), weights (K,)."""
    return np.ascontiguousarray(observed.ravel()), np.ascontiguousarray(weight, dtype=float)
