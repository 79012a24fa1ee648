"""The motion model's spectral density fitted to a reference trajectory."""

import numpy as np
import pytest

from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import MotionModel, fitted_acceleration_psd


def test_the_fit_recovers_the_density_a_trajectory_was_drawn_with():
    rng = np.random.default_rng(4)
    qc = np.linspace(0.5, 20.0, N_JOINTS)
    model = MotionModel(tuple(qc))
    dts = rng.uniform(0.02, 0.05, size=20_000)        # irregular steps: the fit uses each interval's own
    x = np.zeros((len(dts) + 1, 2 * N_JOINTS))
    for k, dt in enumerate(dts):
        x[k + 1] = model.sample(rng, x[k], float(dt))
    t = np.concatenate([[0.0], np.cumsum(dts)])
    fitted = fitted_acceleration_psd(t, x[:, :N_JOINTS], x[:, N_JOINTS:])
    # 40,000 squared unit normals per joint: relative s.d. of the mean 0.7 %.
    np.testing.assert_allclose(fitted / qc, 1.0, atol=0.03)


def test_a_trajectory_at_constant_velocity_fits_no_acceleration():
    t = np.linspace(0.0, 2.0, 61)
    q = 0.3 * t[:, None] * np.arange(1, N_JOINTS + 1) + 0.1
    np.testing.assert_allclose(fitted_acceleration_psd(t, q), 0.0, atol=1e-20)


def test_bad_trajectories_are_refused():
    t = np.linspace(0.0, 1.0, 5)
    with pytest.raises(ValueError, match="T >= 2"):
        fitted_acceleration_psd(t, np.zeros((4, N_JOINTS)))
    with pytest.raises(ValueError, match="strictly increasing"):
        fitted_acceleration_psd(t[::-1], np.zeros((5, N_JOINTS)))
    with pytest.raises(ValueError, match="non-finite"):
        fitted_acceleration_psd(t, np.full((5, N_JOINTS), np.nan))
    with pytest.raises(ValueError, match="qdot"):
        fitted_acceleration_psd(t, np.zeros((5, N_JOINTS)), np.zeros((5, 3)))
