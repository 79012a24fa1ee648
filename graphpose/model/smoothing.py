"""The smoothing problem, independent of the solver: knots, attachments, residuals.

The state ``x = [q, qdot]`` (20) is estimated at *knots* (default: the camera frames). Every
observation between two knots (a 200 Hz robot sample, a camera frame off the knot grid, a
generic linear observation) is attached to its interval through the exact Gaussian-process
interpolation of the white-noise-acceleration prior (:mod:`graphpose.model.interpolation`), so
every robot sample is used and becomes a two-knot factor. The interpolation's own conditional
spread is neglected: between camera-rate knots it is small against the sensors' noise.

The cost (GTSAM's convention, half the sum of squares)::

    sum_k 1/2 |motion_k|^2 + sum_r 1/2 |stylus_r|^2 + sum_{f,p} rho(|keypoint_{f,p}|^2)
    + sum_k 1/2 |limit_k|^2 [+ 1/2 |smoothness_k|^2] [+ 1/2 |prior_0|^2] [+ linear obs]

with the shared residuals of :mod:`graphpose.model.motion`, :mod:`graphpose.model.observations` and
:mod:`graphpose.model.joints`, ``rho`` a robust loss on each keypoint's 2-vector (iteratively
reweighted). :meth:`SmoothingProblem.evaluate` returns every residual and its Jacobians with
respect to the two knots in one batched call per residual type (the robot samples in chunks
of ``ROBOT_CHUNK``); a backend only assembles and solves. Nothing here depends on GTSAM.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import NamedTuple, Protocol

import numpy as np

from graphpose.model.interpolation import (
    Attachment,
    attach,
    chain_rule,
    interpolate,
    interpolated_values,
    interpolation_coefficient_values,
    interpolation_coefficients,
    stacked_chain_rule,
)
from graphpose.model.joints import N_JOINTS, limit_residual
from graphpose.model.kinematics import forward_kinematics
from graphpose.model.knots import initial_trajectory, knot_times
from graphpose.model.motion import (
    STATE_SIZE,
    MotionModel,
    motion_residual,
    motion_residual_values,
    velocity_smoothness_values,
)
from graphpose.model.observations import (
    STYLUS_RESIDUAL_SIZE,
    KeypointResidual,
    StylusMeasurement,
    StylusResidual,
    StylusSensor,
    keypoint_residual,
    stylus_residual,
)
from graphpose.model.problem import Problem
from graphpose.model.robust import ROBUST_LOSSES, RobustLoss, robust_loss, robust_loss_values
from graphpose.model.validity import PostureValidity

ROBOT_CHUNK = 4096
"""Robot samples evaluated per call of the shared residuals."""


def keypoint_irls(config: SmoothingConfig, residual: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rho, sqrt_weight)`` (C, K) of whitened keypoint residuals ``residual`` (C, K, 2) or
    (C, 2 K) (u then v of each keypoint): each keypoint's robust cost and the square root of its
    IRLS weight under ``config``'s loss, the same for its two rows."""
    C = len(residual)
    rho, w = robust_loss(config.robust, np.sum(np.reshape(residual, (C, -1, 2)) ** 2, axis=-1), config.robust_scale)
    return rho, np.sqrt(w)


# The problem.


@dataclass(frozen=True)
class SmoothingConfig:
    """How the session is cut into knots and how keypoint outliers are treated."""

    knot_rate: float | None = None
    """Knots per second; None: one knot per camera frame (robot mode: 30 Hz if there are none)."""
    robust: RobustLoss = "cauchy"
    """Robust loss on each keypoint (Cauchy by default against OpenPose outliers and occlusion).
    A robust loss matters under occlusion; Huber and Cauchy tie within the seeds' spread in
    ``bench/study_robust_loss.py``, so Cauchy stays."""
    robust_scale: float = 2.0
    """The loss's scale, in keypoint deviations."""
    prior_std: tuple[float, float] = (1.0, 2.0)
    """Deviation (rad, rad/s) of a weak prior on the first knot, centred on the initial guess,
    which keeps robot-only problems (whose arm redundancy no sensor sees) well posed."""
    validity_weight: float = 0.0
    """Weight of the posture validity prior ``-log v_p`` (:mod:`graphpose.model.validity`, Jiang & Liu
    2018) on every knot but the last; 0: off. 1 is the paper's weighting: its filter multiplies
    the weights by v_p once per update, and the knots are the camera frames by default."""

    def __post_init__(self) -> None:
        if self.knot_rate is not None and not (np.isfinite(self.knot_rate) and self.knot_rate > 0):
            raise ValueError(f"knot_rate must be positive, got {self.knot_rate}")
        if self.robust not in ROBUST_LOSSES:
            raise ValueError(f"robust must be one of {', '.join(ROBUST_LOSSES)}, got {self.robust!r}")
        if not self.robust_scale > 0:
            raise ValueError(f"robust_scale must be positive, got {self.robust_scale}")
        if len(self.prior_std) != 2 or not all(s > 0 for s in self.prior_std):
            raise ValueError(f"prior_std must be two positive deviations, got {self.prior_std}")
        if not (np.isfinite(self.validity_weight) and self.validity_weight >= 0):
            raise ValueError(f"validity_weight must be finite and non-negative, got {self.validity_weight}")


@dataclass(frozen=True, eq=False)
class LinearObservations:
    """Generic ``y = H x(t) + noise`` observations of the state (for tests and simple sensors)."""

    t: np.ndarray
    """(n,) s."""
    y: np.ndarray
    """(n, m)."""
    H: np.ndarray
    """(m, 20)."""
    std: np.ndarray
    """(m,) deviations."""

    def __post_init__(self) -> None:
        y = np.atleast_2d(np.asarray(self.y, dtype=float))
        H = np.atleast_2d(np.asarray(self.H, dtype=float))
        std = np.broadcast_to(np.asarray(self.std, dtype=float), (H.shape[0],)).copy()
        if H.shape[1] != STATE_SIZE or y.shape != (len(np.ravel(self.t)), H.shape[0]) or np.any(std <= 0):
            raise ValueError(f"linear observations: need H (m, {STATE_SIZE}), y (n, m) and positive std")
        object.__setattr__(self, "t", np.asarray(self.t, dtype=float).ravel())
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "std", std)


class Block(NamedTuple):
    """One residual type for all its factors: whitened values and Jacobians on the two knots."""

    value: np.ndarray
    """(n, m)."""
    d_k: np.ndarray | None
    """(n, m, 20) with respect to x_k (None when not requested)."""
    d_k1: np.ndarray | None
    """(n, m, 20) with respect to x_{k+1}."""
    interval: np.ndarray
    """(n,) interval k of each factor."""
    d: np.ndarray | None = None
    """(n, m, 40) ``[d_k | d_k1]`` in one array when the evaluation has it (``d_k``, ``d_k1``
    are then views into it); None otherwise."""

    def jacobian(self) -> np.ndarray:
        """(n, m, 40) ``[d_k | d_k1]``, of a block evaluated with Jacobians (a clear error otherwise)."""
        if self.d_k is None or self.d_k1 is None:
            raise ValueError("this residual block was evaluated without its Jacobians")
        return self.d if self.d is not None else np.concatenate([self.d_k, self.d_k1], axis=-1)


class Evaluation(NamedTuple):
    """Every residual of the problem at one trajectory, IRLS-weighted where robust."""

    cost: float
    """The (robust) cost, 1/2 sum of squares convention."""
    binary: list[Block]
    """Residuals on two consecutive knots: motion, smoothness, robot samples, camera frames, linear."""
    limit: np.ndarray
    """(T, 10) hinge values."""
    limit_d: np.ndarray | None
    """(T, 10) diagonal Jacobians."""
    prior: np.ndarray
    """(20,) whitened prior on knot 0 (Jacobian: ``SmoothingProblem.prior_sqrt_information``)."""
    parts: dict[str, float]
    """Cost per residual type."""
    camera: Block | None = None
    """The camera frames' block of ``binary`` (None: no camera frames)."""
    camera_sqrt_weight: np.ndarray | None = None
    """(C, K) the square roots of its IRLS weights."""

    def limit_jacobian(self) -> np.ndarray:
        """:attr:`limit_d`, of an evaluation with Jacobians (a clear error otherwise)."""
        if self.limit_d is None:
            raise ValueError("this evaluation has no Jacobians (evaluate with jacobians=True)")
        return self.limit_d


@dataclass(frozen=True, eq=False)
class SmoothingProblem:
    """A session's estimation problem on a knot grid (built by :meth:`from_session`)."""

    problem: Problem
    knots: np.ndarray
    """(T,) s."""
    robot: StylusMeasurement | None
    robot_attachment: Attachment | None
    pixels: np.ndarray | None
    """(C, K, 2) NaN where not detected."""
    confidence: np.ndarray | None
    camera_attachment: Attachment | None
    config: SmoothingConfig = SmoothingConfig()
    prior_mean: np.ndarray | None = None
    """(20,) mean of the first knot's prior; None: no prior."""
    prior_sqrt_information: np.ndarray | None = None
    """(20, 20) whitening of the prior."""
    linear: LinearObservations | None = None
    linear_attachment: Attachment | None = None
    observation_rows: ObservationRows | None = field(default=None, compare=False)
    """Another evaluator of the robot samples' and camera frames' rows (the same residuals): the
    smoothers' compiled ones (:class:`solvers.numerics.mapped_factors.CompiledObservationRows`). None (and
    for an attachment without observations, as a segment in a gap): the numpy functions of
    :mod:`graphpose.model.observations`."""

    def __post_init__(self) -> None:
        for name, f in (("robot", (self.robot, self.robot_attachment)),
                        ("camera", (self.pixels, self.confidence, self.camera_attachment)),
                        ("linear", (self.linear, self.linear_attachment)),
                        ("prior", (self.prior_mean, self.prior_sqrt_information))):
            if len({g is None for g in f}) > 1:
                raise ValueError(f"smoothing problem: the {name} fields must all be given or all be None")

    @classmethod
    def from_session(cls, session, problem: Problem, config: SmoothingConfig = SmoothingConfig()) -> SmoothingProblem:
        """The problem of a recorded session (robot samples and camera frames per ``problem.mode``)."""
        robot, camera = session.robot, session.keypoints
        times = [a for a, used in ((robot.t, problem.uses_stylus), (camera.t, problem.uses_keypoints))
                 if used and len(a)]
        if not times:
            raise ValueError(f"session {session.name}: no {problem.mode} observations to smooth")
        t0 = min(float(a[0]) for a in times)
        t1 = max(float(a[-1]) for a in times)
        knots = knot_times(camera.t, t0, t1, config.knot_rate)
        sp = cls(problem, knots, None, None, None, None, None, config)
        if problem.uses_stylus and len(robot.t):
            object.__setattr__(sp, "robot", robot.measurement(slice(None)))
            object.__setattr__(sp, "robot_attachment", attach(knots, robot.t))
        if problem.uses_keypoints and len(camera.t):
            object.__setattr__(sp, "pixels", np.asarray(camera.pixels, dtype=float))
            object.__setattr__(sp, "confidence", np.asarray(camera.confidence, dtype=float))
            object.__setattr__(sp, "camera_attachment", attach(knots, camera.t))
        return sp

    @classmethod
    def linear_problem(cls, knots: np.ndarray, motion: MotionModel, observations: LinearObservations,
                       prior_mean: np.ndarray | None = None, prior_covariance: np.ndarray | None = None,
                       limit_std: float = 1e6) -> SmoothingProblem:
        """A linear-Gaussian problem: the motion model and linear observations only (the
        joint limits' hinge made negligible by ``limit_std``)."""
        # mode "robot" without robot samples: only the motion model, the linear observations
        # and the (negligible) limits remain.
        problem = Problem(motion=motion, mode="robot", stylus=StylusSensor(), limit_std=limit_std)
        sp = cls(problem, np.asarray(knots, dtype=float), None, None, None, None, None,
                 SmoothingConfig(robust="none"), linear=observations,
                 linear_attachment=attach(knots, observations.t))
        if prior_mean is not None:
            if prior_covariance is None:
                raise ValueError("linear_problem: prior_mean given without its prior_covariance")
            sp = sp.with_prior(prior_mean, np.linalg.inv(np.linalg.cholesky(prior_covariance)))
        return sp

    def with_prior(self, mean: np.ndarray, sqrt_information: np.ndarray | None = None) -> SmoothingProblem:
        """The same problem with a Gaussian prior on the first knot (default deviations: the config's)."""
        if sqrt_information is None:
            std = np.repeat(np.asarray(self.config.prior_std, dtype=float), N_JOINTS)
            sqrt_information = np.diag(1.0 / std)
        mean = np.asarray(mean, dtype=float)
        if mean.shape != (STATE_SIZE,):
            raise ValueError(f"prior mean must have shape ({STATE_SIZE},), got {mean.shape}")
        return SmoothingProblem(self.problem, self.knots, self.robot, self.robot_attachment, self.pixels,
                                self.confidence, self.camera_attachment, self.config, mean,
                                np.asarray(sqrt_information, dtype=float), self.linear, self.linear_attachment,
                                self.observation_rows)

    @property
    def n_knots(self) -> int:
        return len(self.knots)

    def data_rows(self) -> int:
        """How many whitened residual rows the motion prior, the robot samples and the detected
        keypoints contribute: a trajectory that fits them has a cost (half the sum of squares)
        near half this, and one far above it does not fit its data."""
        rows = (self.n_knots - 1) * STATE_SIZE
        if self.robot_attachment is not None and self.problem.uses_stylus:
            rows += len(self.robot_attachment.interval) * STYLUS_RESIDUAL_SIZE
        if self.pixels is not None and self.confidence is not None and self.problem.uses_keypoints:
            rows += 2 * int(np.count_nonzero(self.problem.require_keypoints().weights(self.pixels, self.confidence)))
        return rows

    def segment(self, first: int, stop: int) -> SmoothingProblem:
        """The problem of knots ``first .. stop - 1`` alone: the observations attached to its
        intervals (an observation on a knot shared with a neighbouring segment stays with the
        interval it was attached to), the first knot's prior only if ``first`` is 0."""
        T = self.n_knots
        if not 0 <= first < stop - 1 < T:
            raise ValueError(f"segment [{first}, {stop}) of {T} knots: need 0 <= first and first + 2 <= stop <= {T}")

        def cut(att: Attachment | None) -> tuple[np.ndarray | None, Attachment | None]:
            if att is None:
                return None, None
            interval = att.interval
            if len(interval) < 2 or np.all(interval[1:] >= interval[:-1]):
                # Time-ordered observations (as attach makes them): the segment's are one run,
                # found by bisection, so cutting S segments costs O(n), not O(n S).
                keep = np.arange(*np.searchsorted(interval, [first, stop - 1]))
            else:
                keep = np.flatnonzero((interval >= first) & (interval < stop - 1))
            return keep, Attachment(interval[keep] - first, att.lam[keep], att.psi[keep],
                                    None if att.tau is None else att.tau[keep])

        keep_r, robot_att = cut(self.robot_attachment)
        keep_c, camera_att = cut(self.camera_attachment)
        keep_l, linear_att = cut(self.linear_attachment)
        robot = None if keep_r is None or self.robot is None else StylusMeasurement(*(f[keep_r] for f in self.robot))
        lin = self.linear
        linear = None if keep_l is None or lin is None else LinearObservations(lin.t[keep_l], lin.y[keep_l], lin.H,
                                                                               lin.std)
        prior = first == 0 and self.prior_mean is not None
        return SmoothingProblem(self.problem, self.knots[first:stop], robot, robot_att,
                                None if keep_c is None or self.pixels is None else self.pixels[keep_c],
                                None if keep_c is None or self.confidence is None else self.confidence[keep_c],
                                camera_att, self.config, self.prior_mean if prior else None,
                                self.prior_sqrt_information if prior else None, linear, linear_att,
                                self.observation_rows)

    def _shared_kinematics(self, X: np.ndarray, jacobians: bool) -> tuple | None:
        """(stylus residual, keypoint residual) from ONE forward-kinematics call on the robot
        samples' and the camera frames' states together, for small problems (a fixed-lag
        window: the shared functions' cost is then mostly their fixed overhead). Each residual
        is evaluated on all the states and its own rows kept (the camera rows' stylus residual
        against a robot sample of the same interval, the robot rows' keypoints undetected).
        None: evaluate them apart."""
        ra, ca, robot = self.robot_attachment, self.camera_attachment, self.robot
        if ra is None or ca is None or robot is None or self.pixels is None or self.confidence is None:
            return None
        n, m = len(ra.interval), len(ca.interval)
        if n == 0 or m == 0 or n + m > SHARED_KINEMATICS_MAX or n > ROBOT_CHUNK:
            return None
        problem = self.problem
        x = np.concatenate([interpolate(X, ra), interpolate(X, ca)])
        kin = forward_kinematics(problem.body, x[:, :N_JOINTS], jacobians=jacobians)
        near = np.minimum(np.searchsorted(ra.interval, ca.interval), n - 1)
        measured = StylusMeasurement(*(np.concatenate([f, f[near]]) for f in robot))
        r = stylus_residual(problem.require_stylus(), kin, x[:, N_JOINTS:], measured, jacobians=jacobians)
        K = self.pixels.shape[1]
        pixels = np.concatenate([np.full((n, K, 2), np.nan), self.pixels])
        confidence = np.concatenate([np.zeros((n, K)), self.confidence])
        k = keypoint_residual(problem.require_keypoints(), kin, pixels, confidence, jacobians=jacobians)
        head, tail = slice(None, n), slice(n, None)
        return (StylusResidual(r.value[head], _rows(r.d_q, head), _rows(r.d_qdot, head)),
                KeypointResidual(k.value[tail], k.weight[tail], k.in_front[tail], _rows(k.d_q, tail)))

    def evaluate(self, X: np.ndarray, jacobians: bool = True) -> Evaluation:
        """Every residual (and its Jacobians on the knots) at the knot states ``X`` (T, 20)."""
        X = np.asarray(X, dtype=float)
        T = self.n_knots
        if X.shape != (T, STATE_SIZE):
            raise ValueError(f"knot states: expected shape ({T}, {STATE_SIZE}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("knot states contain non-finite values")
        problem, parts, binary = self.problem, {}, []

        # Motion (one batched call per distinct interval length; the Jacobians are constant).
        dts = np.diff(self.knots)
        keys = np.round(dts, 9)
        value = np.empty((T - 1, STATE_SIZE))
        d_k = np.empty((T - 1, STATE_SIZE, STATE_SIZE)) if jacobians else None
        d_k1 = np.empty((T - 1, STATE_SIZE, STATE_SIZE)) if jacobians else None
        groups = np.unique(keys)
        if len(groups) <= MOTION_GROUPS_MAX:
            for dt in groups:
                idx = np.flatnonzero(keys == dt)
                m = motion_residual(problem.motion, X[idx], X[idx + 1], float(dts[idx[0]]))
                value[idx] = m.value
                if d_k is not None and d_k1 is not None:
                    d_k[idx], d_k1[idx] = m.d_x0, m.d_x1
        else:   # every interval its own length (camera timestamps with jitter): one call with dt per interval
            value[:], d_k, d_k1 = _motion_by_interval(problem.motion, X, dts, jacobians)
        binary.append(Block(value, d_k, d_k1, np.arange(T - 1)))
        parts["motion"] = 0.5 * float(np.sum(value**2))

        std = problem.motion.velocity_smoothness_std
        if std is not None:
            value = np.stack(velocity_smoothness_values(X[:-1].T, X[1:].T, std), axis=-1)
            d = np.zeros((STATE_SIZE // 2, STATE_SIZE))
            d[:, N_JOINTS:] = np.diag(1.0 / np.asarray(std))
            binary.append(Block(value, np.broadcast_to(-d, (T - 1,) + d.shape) if jacobians else None,
                                np.broadcast_to(d, (T - 1,) + d.shape) if jacobians else None, np.arange(T - 1)))
            parts["smoothness"] = 0.5 * float(np.sum(value**2))

        other = self.observation_rows
        shared = None if other is not None else self._shared_kinematics(X, jacobians)
        robot, att = self.robot, self.robot_attachment
        if robot is not None and att is not None and other is not None and len(att.interval):
            value, d = other.stylus(X, att, robot, jacobians)
            binary.append(_block(value, d, att.interval))
            parts["robot"] = 0.5 * float(np.sum(value**2))
        elif robot is not None and att is not None:
            x = interpolate(X, att)
            n = len(x)
            value = np.empty((n, STYLUS_RESIDUAL_SIZE))
            d = np.empty((n, STYLUS_RESIDUAL_SIZE, 2 * STATE_SIZE)) if jacobians else None
            # In chunks: the shared functions' temporaries then stay small (on a long session's
            # samples at once they made the evaluation slower per sample).
            for a in range(0, n, ROBOT_CHUNK):
                c = slice(a, min(a + ROBOT_CHUNK, n))
                if shared is not None:
                    r = shared[0]
                else:
                    kin = forward_kinematics(problem.body, x[c, :N_JOINTS], jacobians=jacobians)
                    measured = StylusMeasurement(*(f[c] for f in robot))
                    r = stylus_residual(problem.require_stylus(), kin, x[c, N_JOINTS:], measured, jacobians=jacobians)
                value[c] = r.value
                if d is not None:
                    d[c] = stacked_chain_rule(np.concatenate(r.jacobians(), axis=-1),
                                              Attachment(att.interval[c], att.lam[c], att.psi[c]))
            binary.append(_block(value, d, att.interval))
            parts["robot"] = 0.5 * float(np.sum(value**2))

        pixels, confidence, att = self.pixels, self.confidence, self.camera_attachment
        if (pixels is not None and confidence is not None and att is not None and other is not None
                and len(att.interval)):
            value, d = other.keypoints(X, att, pixels, confidence, jacobians)
            rho, camera_sw = keypoint_irls(self.config, value)
            sw = np.repeat(camera_sw, 2, axis=1)
            camera = _block(value * sw, None if d is None else d * sw[..., None], att.interval)
            binary.append(camera)
            parts["camera"] = float(np.sum(rho))
        elif att is not None:
            rows = self.camera_rows(X, jacobians, None if shared is None else shared[1])
            camera, camera_sw = rows.block, rows.sqrt_weight
            binary.append(camera)
            parts["camera"] = float(np.sum(rows.rho))
        else:
            camera = camera_sw = None

        att, lin = self.linear_attachment, self.linear
        if att is not None and lin is not None:
            x = interpolate(X, att)
            value = (x @ lin.H.T - lin.y) / lin.std
            J = np.broadcast_to(lin.H / lin.std[:, None], (len(x),) + lin.H.shape) if jacobians else None
            binary.append(_attached_block(value, J, att))
            parts["linear"] = 0.5 * float(np.sum(value**2))

        if self.config.validity_weight > 0:
            binary.append(_validity_rows(X, self.config.validity_weight, jacobians))
            parts["validity"] = 0.5 * float(np.sum(binary[-1].value**2))

        limit, limit_d = limit_residual(X[:, :N_JOINTS], problem.limit_std)
        parts["limits"] = 0.5 * float(np.sum(limit**2))
        prior = np.zeros(STATE_SIZE)
        if self.prior_mean is not None and self.prior_sqrt_information is not None:
            prior = self.prior_sqrt_information @ (X[0] - self.prior_mean)
            parts["prior"] = 0.5 * float(prior @ prior)
        return Evaluation(float(sum(parts.values())), binary, limit, limit_d if jacobians else None, prior, parts,
                          camera, camera_sw)

    def camera_rows(self, X: np.ndarray, jacobians: bool = True, residual: KeypointResidual | None = None
                    ) -> CameraRows:
        """The camera frames' rows at the knot states ``X``: the keypoint residuals with their
        robust (IRLS) weights, attached to the knots (``residual``: the frames' keypoint
        residual, when already computed)."""
        att, pixels, confidence = self.camera_attachment, self.pixels, self.confidence
        if att is None or pixels is None or confidence is None:
            raise ValueError("camera_rows: this smoothing problem has no camera frames")
        if residual is None:
            x = interpolate(X, att)
            kin = forward_kinematics(self.problem.body, x[:, :N_JOINTS], jacobians=jacobians)
            residual = keypoint_residual(self.problem.require_keypoints(), kin, pixels, confidence, jacobians=jacobians)
        r = residual
        rho, sw = keypoint_irls(self.config, r.value)                     # (C, K)
        C, K = r.value.shape[:2]
        value = (r.value * sw[..., None]).reshape(C, 2 * K)
        J = None
        if jacobians:
            J = np.zeros((C, K, 2, STATE_SIZE))
            J[..., :N_JOINTS] = r.jacobian() * sw[..., None, None]
            J = J.reshape(C, 2 * K, STATE_SIZE)
        return CameraRows(_attached_block(value, J, att), rho, r, sw)


class ObservationRows(Protocol):
    """What :attr:`SmoothingProblem.observation_rows` provides: the same rows as the numpy
    functions, before any robust weight, with their Jacobians on ``[x_k, x_k+1]`` (or None)."""

    def stylus(self, X: np.ndarray, att: Attachment, robot: StylusMeasurement, jacobians: bool
               ) -> tuple[np.ndarray, np.ndarray | None]:
        """(n, 12) the robot samples' whitened residuals and (n, 12, 40) Jacobians."""
        ...

    def keypoints(self, X: np.ndarray, att: Attachment, pixels: np.ndarray, confidence: np.ndarray,
                  jacobians: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """(C, 2 K) the camera frames' whitened, confidence-weighted residuals (u then v of each
        keypoint; 0 where not detected) and (C, 2 K, 40) Jacobians."""
        ...


class CameraRows(NamedTuple):
    """:meth:`SmoothingProblem.camera_rows`."""

    block: Block
    """(C, 2 K) rows (u then v of each keypoint), IRLS-weighted, and their Jacobians."""
    rho: np.ndarray
    """(C, K) robust cost per keypoint."""
    residual: KeypointResidual
    """The keypoint residual before the IRLS weights."""
    sqrt_weight: np.ndarray
    """(C, K) square roots of the IRLS weights."""


MOTION_GROUPS_MAX = 16
"""Up to this many distinct knot intervals, the motion residual is evaluated per interval length
(:func:`graphpose.model.motion.motion_residual`, one call each); beyond, all at once."""


def _rows(a: np.ndarray | None, rows: slice) -> np.ndarray | None:
    """``a[rows]``, or None for a Jacobian not evaluated."""
    return None if a is None else a[rows]


@lru_cache(maxsize=1)
def _posture_validity() -> PostureValidity:
    """The packaged validity network, loaded once, when a problem first uses it."""
    return PostureValidity.from_package()


def _validity_rows(X: np.ndarray, weight: float, jacobians: bool) -> Block:
    """The validity prior as one residual per knot but the last, ``r = sqrt(-2 w log v_p)``
    (so that ``r^2 / 2 = -w log v_p``), each on the interval the knot starts (a per-knot term
    then belongs to exactly one interval however the knots are segmented)."""
    log_v, grad = _posture_validity().log_validity_and_gradient(X[:-1, :N_JOINTS])
    # -log v_p >= exp(-logit bound) > 0, so r never vanishes and the division is safe.
    r = np.sqrt(-2.0 * weight * log_v)
    value = r[:, None]
    d_k = d_k1 = None
    if jacobians:
        d_k = np.zeros((len(r), 1, STATE_SIZE))
        d_k[:, 0, :N_JOINTS] = -weight * grad / r[:, None]
        d_k1 = np.zeros_like(d_k)
    return Block(value, d_k, d_k1, np.arange(len(r)))


def _motion_by_interval(motion: MotionModel, X: np.ndarray, dts: np.ndarray, jacobians: bool) -> tuple:
    """The motion residual of every interval with its own ``dt`` in one evaluation of the shared
    scalar definition (:func:`graphpose.model.motion.motion_residual_values`, with arrays for ``dt``),
    and its Jacobians: the residual is linear in ``(x_k, x_k+1)``, so its columns are the
    values at unit states."""
    if np.any(~np.isfinite(dts)) or np.any(dts <= 0):
        raise ValueError("knot intervals must be positive and finite")
    qc = np.asarray(motion.acceleration_psd)
    n = len(dts)

    def values(x0, x1) -> np.ndarray:
        return np.stack(np.broadcast_arrays(*motion_residual_values(x0, x1, dts, qc), np.zeros(n)), axis=-1)[:, :-1]

    value = values(list(X[:-1].T), list(X[1:].T))
    if not jacobians:
        return value, None, None
    zero, d_k, d_k1 = [0.0] * STATE_SIZE, np.empty((n, STATE_SIZE, STATE_SIZE)), np.empty((n, STATE_SIZE, STATE_SIZE))
    for i in range(STATE_SIZE):
        unit = [1.0 if j == i else 0.0 for j in range(STATE_SIZE)]
        d_k[:, :, i], d_k1[:, :, i] = values(unit, zero), values(zero, unit)
    return value, d_k, d_k1


SHARED_KINEMATICS_MAX = 256
"""Up to this many robot samples plus camera frames, one forward-kinematics call serves both."""


def _attached_block(value: np.ndarray, J: np.ndarray | None, att: Attachment) -> Block:
    """The block of observations attached through ``att``, from their Jacobians ``J`` (n, m, 20)
    with respect to the interpolated state (None: no Jacobians)."""
    return _block(value, None if J is None else stacked_chain_rule(J, att), att.interval)


def _block(value: np.ndarray, d: np.ndarray | None, interval: np.ndarray) -> Block:
    """The block of observations on ``interval`` from their Jacobians ``d`` (n, m, 40) on
    ``[x_k, x_k+1]`` (None: no Jacobians)."""
    if d is None:
        return Block(value, None, None, interval)
    return Block(value, d[..., :STATE_SIZE], d[..., STATE_SIZE:], interval, d)


__all__ = ["Attachment", "Block", "Evaluation", "LinearObservations", "ROBUST_LOSSES", "SmoothingConfig",
           "SmoothingProblem", "attach", "chain_rule", "stacked_chain_rule", "initial_trajectory", "interpolate",
           "interpolated_values", "interpolation_coefficient_values", "interpolation_coefficients", "knot_times",
           "keypoint_irls", "robust_loss", "robust_loss_values", "STYLUS_RESIDUAL_SIZE"]
