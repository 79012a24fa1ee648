"""Camera-only smoothing, where forearm pronation and the wrist move no landmark.

- when GTSAM refuses a definite but ill-conditioned information (its dense Cholesky's
  near-indeterminacy test), the marginals are the block-tridiagonal inverse's; when that is not
  definite either, the regularised GTSAM marginals; any other solver error is not hidden;
- on the bundled real Pose2Sim files (60 fps), the smoother and the NLP started from it give one
  row per frame, the smoother with finite deviations that are large for the unobserved joints.
"""

from __future__ import annotations

import numpy as np
import pytest

import graphpose as gp
from graphpose.model.joints import N_JOINTS
from solvers.numerics.gtsam_graphs import UNOBSERVED_REGULARISATION, marginals_or_regularised

UNOBSERVED = [7, 8]     # forearm pronation, wrist flexion: no keypoint of the layout moves with them
OBSERVED = [0, 1, 2, 3, 4, 5, 6]


def _block_tridiagonal(rng, T: int, n: int, floor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random symmetric block-tridiagonal matrix (``D``, ``B`` and the dense ``H``) with its
    smallest eigenvalue shifted to ``floor``."""
    H = np.zeros((T * n, T * n))
    for k in range(T):
        A = rng.standard_normal((n, n))
        H[k * n:(k + 1) * n, k * n:(k + 1) * n] = A @ A.T
        if k < T - 1:
            C = rng.standard_normal((n, n))
            H[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] = C
            H[(k + 1) * n:(k + 2) * n, k * n:(k + 1) * n] = C.T
    H += (floor - np.linalg.eigvalsh(H)[0]) * np.eye(T * n)
    D = np.stack([H[k * n:(k + 1) * n, k * n:(k + 1) * n] for k in range(T)])
    B = np.stack([H[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] for k in range(T - 1)])
    return D, B, H


def _refused(regularisation: float) -> np.ndarray:
    raise RuntimeError("\nIndeterminate linear system detected while working near variable\n3 (Symbol: 3).")


def test_refused_definite_marginals_are_the_block_tridiagonal_inverse(rng):
    T, n = 6, 4
    D, B, H = _block_tridiagonal(rng, T, n, 1e-3)
    diagnostics: dict = {}
    P, shift = marginals_or_regularised(_refused, diagnostics, lambda: (D, B))
    inverse = np.linalg.inv(H)
    expected = np.stack([inverse[k * n:(k + 1) * n, k * n:(k + 1) * n] for k in range(T)])
    assert shift == 0.0 and diagnostics == {"marginals_from": "block-tridiagonal"}
    assert np.allclose(P, expected, rtol=1e-8, atol=0)


def test_an_indefinite_system_falls_back_to_the_regularised_marginals(rng):
    D, B, _ = _block_tridiagonal(rng, 5, 4, -10.0)      # no shift the band inverse tries helps
    asked: list[float] = []

    def marginals(regularisation: float) -> np.ndarray:
        if regularisation == 0.0:
            _refused(regularisation)
        asked.append(regularisation)
        return np.ones((5, 4, 4))

    diagnostics: dict = {}
    P, shift = marginals_or_regularised(marginals, diagnostics, lambda: (D, B))
    assert asked == [UNOBSERVED_REGULARISATION] and shift == UNOBSERVED_REGULARISATION
    assert diagnostics == {"marginals_regularised": UNOBSERVED_REGULARISATION}
    assert np.array_equal(P, np.ones((5, 4, 4)))


def test_other_solver_errors_are_not_hidden(rng):
    D, B, _ = _block_tridiagonal(rng, 3, 2, 1.0)

    def broken(regularisation: float) -> np.ndarray:
        raise RuntimeError("gtsam: out of memory")

    with pytest.raises(RuntimeError, match="out of memory"):
        marginals_or_regularised(broken, {}, lambda: (D, B))



def test_the_camera_only_smoother_on_real_files_reports_the_unobserved_wrist_as_unknown(real_camera_session):
    session = real_camera_session
    estimate = gp.estimate(session, backend="smoother", sensors="camera")
    assert len(estimate.t) == len(session.keypoints.t) == 100
    assert estimate.q.shape == (100, N_JOINTS) and np.all(np.isfinite(estimate.q))
    assert estimate.q_std is not None and np.all(np.isfinite(estimate.q_std))
    assert estimate.diagnostics["marginals_from"] == "block-tridiagonal"
    unobserved = np.median(estimate.q_std[:, UNOBSERVED])
    assert unobserved > np.radians(30.0)
    # the observed arm joints' deviations hold the arm's depth mirrors (tens of degrees), still far below
    assert unobserved > 3 * np.median(estimate.q_std[:, OBSERVED])


def test_the_camera_only_nlp_on_real_files_estimates_every_frame(real_camera_session):
    session = real_camera_session
    estimate = gp.estimate(session, backend="nlp", sensors="camera")
    assert len(estimate.t) == 100 and np.all(np.isfinite(estimate.q))
    assert estimate.diagnostics["motion_psd"] is not None
