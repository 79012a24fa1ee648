"""The smoother's marginals with the detector's constant keypoint offsets considered.

A detector's keypoint is not the joint centre: each keypoint of a session is off by an offset
that stays (:mod:`graphpose.model.keypoint_offsets`). A smoother that does not estimate it
(per-keypoint offsets trade against the torso posture, which the camera alone sees) has
marginals that assume white detection errors and leave it out, and so are too narrow.

This module adds the offsets' effect as a *consider* covariance (Schmidt): an offset ``b_j``
(keypoint k, image axis a, metres at the subject, zero-mean with deviation ``sigma``) shifts
every detection of that keypoint by ``b_j fx / depth`` pixels, and the smoother's optimum by
``s_j b_j`` to first order, with ``s_j = H^-1 J^T c_j`` (``H`` the Gauss-Newton information at
the optimum, ``J`` the camera rows' Jacobians, ``c_j`` the rows' derivative with respect to the
offset: the confidence weight over the deviation, times the IRLS weight, times ``fx / depth``).
The marginal covariance of knot t becomes ``P_t + sigma^2 sum_j s_j[t] s_j[t]^T``.

Had the offsets been estimated jointly with the trajectory (zero-mean prior of deviation
``sigma``), the trajectory's covariance would be the trajectory block of the augmented
information's inverse: ``P_t + sum_jl s_j[t] M_jl s_l[t]^T`` with ``M = (I / sigma^2 + I_b)^-1``
and ``I_b = W - G^T S`` what the data say of the offsets once the trajectory is marginalised
(:func:`offset_information`; ``W`` the offsets' own information). In a linear-Gaussian model no
estimator's error is smaller (the Bayesian Cramer-Rao bound, attained by the joint posterior
mean); ``M <= sigma^2 I``, so it never exceeds the consider covariance, and equals it in the
directions the data cannot see (``I_b = 0``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.model.keypoint_offsets import camera_depth, offset_derivatives
from graphpose.model.kinematics import forward_kinematics
from graphpose.model.motion import STATE_SIZE
from graphpose.model.observations import keypoint_residual
from graphpose.model.smoothing import SmoothingProblem, interpolate
from solvers.numerics.block_tridiagonal import block_tridiagonal_solve


class OffsetColumns(NamedTuple):
    """How the camera rows at an optimum depend on the constant keypoint offsets ``b_j``
    (keypoint ``j // 2``, image axis ``j % 2``, metres at the subject)."""

    g: np.ndarray
    """(2 K, T, 20) ``J^T c_j``, summed over the frames onto their intervals' knots."""
    c: np.ndarray
    """(C, 2 K) each row's derivative with respect to its own keypoint's offset."""
    residual: np.ndarray
    """(C, 2 K) the rows' whitened, weighted values at the optimum."""


def offset_columns(sp: SmoothingProblem, X: np.ndarray) -> OffsetColumns:
    """:class:`OffsetColumns` of the camera rows at the knot states ``X``."""
    T = sp.n_knots
    K = len(sp.problem.keypoints.std_px) if sp.problem.keypoints is not None else 0
    att, pixels, confidence = sp.camera_attachment, sp.pixels, sp.confidence
    if att is None or pixels is None or confidence is None or not len(att.interval) or K == 0:
        return OffsetColumns(np.zeros((2 * K, T, STATE_SIZE)), np.zeros((0, 2 * K)), np.zeros((0, 2 * K)))
    sensor = sp.problem.require_keypoints()
    # One forward kinematics for the camera rows and the landmarks' depths.
    kin = forward_kinematics(sp.problem.body, interpolate(X, att)[:, :N_JOINTS], jacobians=True)
    rows = sp.camera_rows(X, True, keypoint_residual(sensor, kin, pixels, confidence, jacobians=True))
    c = offset_derivatives(sp, sensor.camera.fx / camera_depth(sensor, kin.landmarks), rows.sqrt_weight)
    return columns_of(rows.block, c, T)


def columns_of(block, c: np.ndarray, T: int) -> OffsetColumns:
    """:class:`OffsetColumns` of a camera block (its rows and Jacobians on the knots, a
    :class:`graphpose.model.smoothing.Block`) with the rows' derivatives ``c`` (C, K) from
    :func:`graphpose.model.keypoint_offsets.offset_derivatives`, on ``T`` knots."""
    C, K = c.shape

    def per_offset(d: np.ndarray) -> np.ndarray:
        """(2 K, C, 20) each frame's J_row^T c_row, row j = 2 k + axis."""
        J = d.reshape(C, K, 2, STATE_SIZE) * c[:, :, None, None]
        return np.moveaxis(J, 0, 2).reshape(2 * K, C, STATE_SIZE)

    # g_j: summed over the frames, each on its interval's two knots (one frame per interval, as
    # with knots at the camera frames: a plain indexed sum; else np.add.at, much slower).
    G = np.zeros((2 * K, T, STATE_SIZE))
    interval = block.interval
    distinct = len(interval) < 2 or bool(np.all(np.diff(interval) > 0))
    for at, d in ((interval, block.d_k), (interval + 1, block.d_k1)):
        if distinct:
            G[:, at] += per_offset(d)
        else:
            # numpy's stubs type ufunc.at's indices as an integer array; a tuple of index objects is valid
            np.add.at(G, (slice(None), at), per_offset(d))  # pyright: ignore[reportArgumentType]
    return OffsetColumns(G, np.repeat(c, 2, axis=1), block.value)


def offset_sensitivities(sp: SmoothingProblem, X: np.ndarray, D: np.ndarray, B: np.ndarray,
                         shift: float = 0.0, columns: OffsetColumns | None = None) -> np.ndarray:
    """(2 K, T, 20) ``s_j``: how the optimum ``X`` moves per metre of a constant offset of
    keypoint ``j // 2`` along image axis ``j % 2`` (u, v), given the optimum's Gauss-Newton
    information as block-tridiagonal ``D`` (T, 20, 20) and ``B`` (T-1, 20, 20) (plus
    ``shift`` on the diagonal, as the marginals' regularisation; ``columns``: the optimum's
    :func:`offset_columns`, when already computed)."""
    G = (columns or offset_columns(sp, X)).g
    if not np.any(G):             # no keypoints, or no frame sees one
        return np.zeros_like(G)
    return np.stack([block_tridiagonal_solve(D, B, g, shift=shift) for g in G])


def with_offsets_considered(sp: SmoothingProblem, X: np.ndarray, P: np.ndarray, D: np.ndarray, B: np.ndarray,
                            offset_std_m: float, shift: float = 0.0) -> np.ndarray:
    """The marginal covariances ``P`` (T, 20, 20) of the optimum ``X`` with the offsets of
    deviation ``offset_std_m`` considered (``D``, ``B``, ``shift``: see :func:`offset_sensitivities`)."""
    if offset_std_m == 0:
        return P
    return P + consider_covariance(offset_sensitivities(sp, X, D, B, shift), offset_std_m)


def with_offsets_estimated(P: np.ndarray, S: np.ndarray, estimated: np.ndarray, covariance: np.ndarray | None,
                           offset_std_m: float) -> np.ndarray:
    """The marginal covariances ``P`` (T, 20, 20) of a trajectory whose sensitivities to the
    offsets are ``S`` (2 K, T, 20), with the ``estimated`` offsets' remaining uncertainty
    (their ``covariance``, free x free; None: considered at ``offset_std_m`` like the others)
    and the other offsets considered at their prior deviation (their effect through the
    estimated ones' adjustment left out)."""
    free = np.asarray(estimated, dtype=bool) if covariance is not None else np.zeros(len(S), dtype=bool)
    out = P + consider_covariance(S[~free], offset_std_m)
    return out if covariance is None or not free.any() else out + offsets_covariance(S[free], covariance)


def offset_information(columns: OffsetColumns, S: np.ndarray) -> np.ndarray:
    """(2 K, 2 K) ``I_b = W - G^T S``: the Gauss-Newton information the camera rows carry about the
    offsets once the trajectory is marginalised (``columns`` and ``S`` of the same optimum,
    :func:`offset_columns` and :func:`offset_sensitivities`; metres at the subject)."""
    return np.diag(np.sum(columns.c**2, axis=0)) - np.einsum("jta,lta->jl", columns.g, S)


def offsets_covariance(S: np.ndarray, M: np.ndarray) -> np.ndarray:
    """(T, 20, 20) ``sum_jl s_j[t] M_jl s_l[t]^T``: what offsets with covariance ``M`` (J, J)
    add to the marginals of a trajectory whose sensitivities to them are ``S`` (J, T, 20)."""
    return np.einsum("jta,jl,ltb->tab", S, 0.5 * (M + M.T), S)


def estimated_offsets_covariance(S: np.ndarray, information: np.ndarray, offset_std_m: float) -> np.ndarray:
    """(T, 20, 20) what estimating the offsets (prior deviation ``offset_std_m``) jointly with the
    trajectory adds to its marginals ``P``: :func:`offsets_covariance` with their posterior
    ``M = (I / sigma^2 + information)^-1`` (``information`` from :func:`offset_information`; see
    the module)."""
    return offsets_covariance(S, np.linalg.inv(np.eye(len(information)) / offset_std_m**2 + information))


def consider_covariance(S: np.ndarray, offset_std_m: float) -> np.ndarray:
    """(T, 20, 20) ``sigma^2 sum_j s_j[t] s_j[t]^T`` from :func:`offset_sensitivities`."""
    return offset_std_m**2 * np.einsum("jta,jtb->tab", S, S)
