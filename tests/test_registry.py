"""The backend registry: what each backend runs, and from where the batch smoothers start."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from graphpose.io.session import thinned_robot
from graphpose.model.problem import problem_for_session
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.registry import (
    START_ROBOT_RATE_HZ,
    BackendOptions,
    backend,
    filter_start,
    run_nlp,
    run_smoother,
    smoothers_problem,
)


@pytest.fixture(scope="module")
def session():
    return simulate_session(2, "b", 3, SimulationSettings(duration=1.5)).session


@pytest.mark.parametrize("name", ["smoother", "nlp"])
def test_the_batch_smoothers_start_from_the_pf_backends_estimate(session, name):
    """Under the problem's own motion prior (the estimated density: the next test)."""
    from solvers.factor_graph.config import SmootherConfig
    from solvers.nlp.solver import NlpConfig

    problem = problem_for_session(session, "fused")
    options = BackendOptions(particles=100, seed=4, keypoint_offset_std_m=0.0, motion_psd="prior")
    fractions = []
    estimate = backend(name).run(session, problem, options, fractions.append)
    pf = backend("pf").run(thinned_robot(session, START_ROBOT_RATE_HZ), problem, options)   # the robot at 100 Hz
    assert session.robot.t.size > thinned_robot(session, START_ROBOT_RATE_HZ).robot.t.size
    np.testing.assert_array_equal(filter_start(session, problem, options).q, pf.q)
    if name == "smoother":
        direct = run_smoother(session, smoothers_problem(problem, options), SmootherConfig(), options.seed,
                              initial=pf)
        key, given = "initialiser_s", estimate.diagnostics["initialiser"]
    else:
        direct = run_nlp(session, smoothers_problem(problem, options), NlpConfig(), options.seed, initial=pf)
        key, given = "warm_start_s", estimate.diagnostics["warm_start"]
    np.testing.assert_allclose(estimate.q, direct.q, atol=1e-9)
    assert given == "pf"
    # The filter's time is counted in the run's.
    assert 0 < estimate.diagnostics[key] < estimate.diagnostics["wall_time_s"]
    assert fractions and all(0 <= f <= 1 for f in fractions) and fractions == sorted(fractions)
    assert fractions[-1] == pytest.approx(1.0)


def test_by_default_the_smoother_estimates_the_motion_density_and_the_nlp_solves_under_it_from_the_smoother(session):
    from solvers.factor_graph.config import SmootherConfig
    from solvers.nlp.solver import NlpConfig

    problem = problem_for_session(session, "fused")
    options = BackendOptions(particles=100, seed=4)
    smoothed = backend("smoother").run(session, problem, options)
    pf = filter_start(session, problem, options)
    config = SmootherConfig(motion_psd="em", keypoint_offset_std_m=options.keypoint_offset_std_m,
                            estimate_keypoint_offsets=False)
    direct = run_smoother(session, smoothers_problem(problem, options), config, options.seed, initial=pf)
    np.testing.assert_allclose(smoothed.q, direct.q, atol=1e-9)
    psd = smoothed.diagnostics["motion_psd"]
    assert len(psd) == 10 and "keypoint_offsets_m" not in smoothed.diagnostics
    assert not np.allclose(psd, problem.motion.acceleration_psd)
    nlp = backend("nlp").run(session, problem, options)
    assert nlp.diagnostics["warm_start"] == "smoother" and nlp.diagnostics["motion_psd"] == psd
    tuned = smoothers_problem(problem, options)
    tuned = replace(tuned, motion=replace(tuned.motion, acceleration_psd=tuple(psd)))
    own = run_nlp(session, tuned, NlpConfig(), options.seed, initial=smoothed)
    np.testing.assert_allclose(nlp.q, own.q, atol=1e-9)


def test_camera_alone_the_smoother_starts_from_the_fixed_lag_smoothers_estimate(session):
    from solvers.factor_graph.config import SmootherConfig

    problem = problem_for_session(session, "camera")
    options = BackendOptions(particles=100, seed=4, keypoint_offset_std_m=0.0, motion_psd="prior")
    fractions = []
    estimate = backend("smoother").run(session, problem, options, fractions.append)
    online = backend("fixed-lag").run(session, problem, options)
    direct = run_smoother(session, smoothers_problem(problem, options), SmootherConfig(), options.seed, initial=online)
    # the smoother from the fixed-lag's estimate is one of the depth branches compared; the best is kept
    branches = estimate.diagnostics["depth_branches"]
    assert any(abs(c - direct.diagnostics["final_cost"]) < 1e-6 for c in branches["costs"])
    assert estimate.diagnostics["final_cost"] == branches["costs"][0] <= direct.diagnostics["final_cost"]
    if branches["chosen"] == "fixed-lag":
        np.testing.assert_allclose(estimate.q, direct.q, atol=1e-9)
    assert 0 < estimate.diagnostics["initialiser_s"] < estimate.diagnostics["wall_time_s"]
    assert fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)


def test_camera_alone_the_nlp_starts_from_its_own_warm_start_filter(session):
    from solvers.nlp.solver import NlpConfig

    problem = problem_for_session(session, "camera")
    options = BackendOptions(particles=100, seed=4, keypoint_offset_std_m=0.0, motion_psd="prior")
    estimate = backend("nlp").run(session, problem, options)
    own = run_nlp(session, smoothers_problem(problem, options), NlpConfig(), options.seed)
    np.testing.assert_allclose(estimate.q, own.q, atol=1e-9)


def test_the_pf_start_ignores_the_nlps_session_unknowns(session):
    problem = problem_for_session(session, "fused")
    options = BackendOptions(particles=100, estimate_lengths=True)
    with pytest.raises(ValueError, match="only the nlp backend"):
        backend("pf").run(session, problem, options)
    assert filter_start(session, problem, options).backend == "pf"


def test_the_fixed_lag_backend_reports_deviations_and_estimates_the_offsets_fused(session):
    """Fused, its lagged estimates carry their marginal deviations (posture.csv's std columns)
    and the keypoint offsets are estimated online; camera alone, or fused with the offsets
    ignored, no deviations (they would be far too small: bench/nees_fixed_lag.py)."""
    fused = backend("fixed-lag").run(session, problem_for_session(session, "fused"), BackendOptions(particles=100))
    assert fused.q_std is not None and np.all(fused.q_std > 0) and fused.q_std.shape == fused.q.shape
    assert np.array(fused.diagnostics["keypoint_offsets_m"]).shape == (5, 2)
    camera = backend("fixed-lag").run(session, problem_for_session(session, "camera"), BackendOptions(particles=100))
    assert camera.q_std is None and "keypoint_offsets_m" not in camera.diagnostics
    # fused with the offsets ignored, the deviations would miss them: none either
    ignored = backend("fixed-lag").run(session, problem_for_session(session, "fused"),
                                       BackendOptions(particles=100, estimate_keypoint_offsets=False))
    assert ignored.q_std is None and "keypoint_offsets_m" not in ignored.diagnostics


def test_the_fixed_lag_smoother_calibrates_its_density_on_its_first_seconds_causally():
    """With the density estimated (the default) and none given, the fixed-lag smoother's first
    ``calibration_s`` are the batch smoother's estimate of them, whose EM density it then runs
    under; what comes later changes neither."""
    from graphpose.io.session import session_until

    session = simulate_session(3, "c", 5, SimulationSettings(duration=3.5)).session
    problem = problem_for_session(session, "fused")
    options = BackendOptions(particles=100, seed=2, calibration_s=1.5)
    online = backend("fixed-lag").run(session, problem, options)
    prefix = session_until(session, 1.5)
    batch = backend("smoother").run(prefix, problem, options)
    assert online.diagnostics["motion_psd"] == batch.diagnostics["motion_psd"]
    assert online.diagnostics["calibration_s"] == 1.5
    early = online.t <= batch.t[-1] - 1e-9
    assert early.sum() >= 40
    np.testing.assert_allclose(online.q[early], batch.q[:early.sum()], atol=1e-12)
    shorter = backend("fixed-lag").run(session_until(session, 3.0), problem, options)
    assert shorter.diagnostics["motion_psd"] == online.diagnostics["motion_psd"]
    given = backend("fixed-lag").run(session, problem,
                                     replace(options, motion_psd_given=tuple(batch.diagnostics["motion_psd"])))
    assert "calibration_s" not in given.diagnostics
    assert given.diagnostics["motion_psd"] == batch.diagnostics["motion_psd"]
    paper = backend("fixed-lag").run(session, problem, replace(options, motion_psd="prior"))
    assert "motion_psd" not in paper.diagnostics
