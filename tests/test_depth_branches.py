"""The two depth branches of a monocular arm (camera-only estimates)."""

from __future__ import annotations

import numpy as np

from graphpose.model.estimate import Estimate
from graphpose.model.kinematics import LANDMARKS, forward_kinematics
from graphpose.model.problem import problem_for_session
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.depth_branches import BRANCHES, choose_branch, mirrored_landmarks, mirrored_start
from solvers.registry import BackendOptions, backend

S, E, W = (LANDMARKS.index(n) for n in ("RShoulder", "RElbow", "RWrist"))


def _session():
    return simulate_session(4, "a", 2, SimulationSettings(duration=2.0)).session


def _true_arm():
    """The simulated session's true posture as an estimate, its body, camera and landmarks."""
    session = _session()
    truth = session.reference
    assert truth is not None
    estimate = Estimate(truth.t, truth.q, np.gradient(truth.q, truth.t, axis=0), backend="truth")
    return estimate, session.body, session.camera, forward_kinematics(session.body, truth.q).landmarks


def test_the_mirrored_arm_projects_where_the_arm_does_with_its_segment_lengths():
    estimate, body, camera, original = _true_arm()
    mirrored = mirrored_landmarks(estimate, body, camera)
    np.testing.assert_allclose(np.linalg.norm(mirrored[:, E] - mirrored[:, S], axis=1), body.lengths.upper_arm,
                               rtol=1e-9)
    # the wrist on its own ray at the forearm's length from the moved elbow, or as near as the ray comes
    assert np.all(np.linalg.norm(mirrored[:, W] - mirrored[:, E], axis=1) >= body.lengths.lower_arm - 1e-9)
    centre = camera.require_extrinsics().inverse().translation
    ray = (original[:, E] - centre) / np.linalg.norm(original[:, E] - centre, axis=1, keepdims=True)
    foot = np.sum(ray * (original[:, S] - centre), axis=1)       # the shoulder's depth along the elbow's ray

    def side(points):
        return np.sign(np.sum(ray * (points[:, E] - centre), axis=1) - foot)

    assert np.all(side(original) != side(mirrored))     # the elbow on the other side of the shoulder in depth
    for i in (E, W):
        np.testing.assert_allclose(camera.project(mirrored[:, i])[0], camera.project(original[:, i])[0], atol=1e-6)
    depth = np.linalg.norm(original[:, E] - centre, axis=1) - np.linalg.norm(mirrored[:, E] - centre, axis=1)
    assert np.median(np.abs(depth)) > 0.02          # the other branch is elsewhere in depth
    start = mirrored_start(estimate, body, camera)
    fitted = forward_kinematics(body, start.q).landmarks
    # the start is on the other branch in most frames (its elbow nearer the mirrored elbow than the
    # original; where the wrist is out of reach, the fit compromises)
    assert np.mean(np.linalg.norm(fitted[:, E] - mirrored[:, E], axis=1)
                   < np.linalg.norm(fitted[:, E] - original[:, E], axis=1)) > 0.5


def _smoothed(q, cost, std=0.01):
    t = np.arange(len(q)) / 30.0
    return Estimate(t, q, np.zeros_like(q), np.full_like(q, std), None, "smoother", "camera",
                    {"final_cost": cost, "initialiser": "x"})


def test_tied_branches_widen_the_deviations_to_hold_both_and_a_clear_winner_keeps_its_own():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(20, 10))
    b = a + rng.normal(0, 0.3, a.shape)
    tied = choose_branch(_smoothed(a, 500.0), _smoothed(b, 510.0), rows=1000)
    assert tied.diagnostics["depth_branches"]["ambiguous"] and np.array_equal(tied.q, a)
    assert np.all(tied.q_std >= np.abs(a - b))
    clear = choose_branch(_smoothed(a, 500.0), _smoothed(b, 900.0), rows=1000)
    assert not clear.diagnostics["depth_branches"]["ambiguous"]
    np.testing.assert_array_equal(clear.q_std, np.full_like(a, 0.01))
    swapped = choose_branch(_smoothed(b, 900.0), _smoothed(a, 500.0), rows=1000)
    np.testing.assert_array_equal(swapped.q, a)
    c = a + rng.normal(0, 0.6, a.shape)       # of several tied branches, the widest difference counts
    many = choose_branch(_smoothed(a, 500.0), _smoothed(b, 505.0), _smoothed(c, 510.0), rows=1000)
    assert many.diagnostics["depth_branches"]["tied"] == 2
    assert np.all(many.q_std >= np.maximum(np.abs(a - b), np.abs(a - c)))


def test_camera_alone_the_smoother_compares_every_branch():
    session = _session()
    estimate = backend("smoother").run(session, problem_for_session(session, "camera"),
                                       BackendOptions(particles=100, seed=1))
    report = estimate.diagnostics["depth_branches"]
    assert len(report["costs"]) == 4 and report["costs"] == sorted(report["costs"])   # the start and 3 flips
    assert report["cost_spread"] > 0 and estimate.q_std is not None


def test_camera_alone_every_branch_is_fitted_under_the_first_fits_motion_density(monkeypatch):
    """The costs compared are of one problem: a branch fitted under a density of its own would
    pay a different motion prior (a looser density, a lower cost for the same fit)."""
    import solvers.factor_graph.smoother as smoother

    fits, run = [], smoother.run_smoother

    def recorded(session, problem, config, *args, **kwargs):
        estimate = run(session, problem, config, *args, **kwargs)
        fits.append((config.motion_psd, problem.motion.acceleration_psd, estimate))
        return estimate

    monkeypatch.setattr(smoother, "run_smoother", recorded)
    session = _session()
    backend("smoother").run(session, problem_for_session(session, "camera"), BackendOptions(particles=100, seed=1))
    (first_density, _, first), *branches = fits
    assert first_density == "em" and len(branches) == 3
    for density, psd, _ in branches:
        assert density == "prior"
        np.testing.assert_allclose(psd, first.diagnostics["motion_psd"], rtol=1e-12)


def test_each_arm_segment_flips_on_its_own():
    estimate, body, camera, original = _true_arm()
    forearm_only = mirrored_landmarks(estimate, body, camera, elbow=False, wrist=True)
    np.testing.assert_allclose(forearm_only[:, E], original[:, E])
    assert np.median(np.linalg.norm(forearm_only[:, W] - original[:, W], axis=1)) > 0.01
    np.testing.assert_allclose(camera.project(forearm_only[:, W])[0], camera.project(original[:, W])[0], atol=1e-6)


def test_the_reported_spread_holds_the_arms_depth_mirror():
    from solvers.depth_branches import MIRROR_REACH_M, with_mirror_spread

    estimate, body, camera, _ = _true_arm()
    narrow = Estimate(estimate.t, estimate.q, estimate.qdot, np.full_like(estimate.q, np.deg2rad(1.0)),
                      backend="smoother", diagnostics={"depth_branches": {"tied": 0}})
    wide = with_mirror_spread(narrow, body, camera)
    assert wide.diagnostics["depth_branches"]["tied"] == 0           # the report is extended, not replaced
    share = wide.diagnostics["depth_branches"]["mirror_frames"]
    assert 0.5 < share <= 1.0
    np.testing.assert_array_equal(wide.q, narrow.q)                  # the point estimate stays
    assert wide.q_std is not None and narrow.q_std is not None
    assert np.all(wide.q_std >= narrow.q_std)
    reached_somewhere = False
    for elbow, wrist in BRANCHES:
        mirror = mirrored_start(estimate, body, camera, elbow, wrist)
        reached = forward_kinematics(body, mirror.q).landmarks
        target = mirrored_landmarks(estimate, body, camera, elbow, wrist)
        ok = (np.linalg.norm(reached[:, E] - target[:, E], axis=1) < MIRROR_REACH_M) & \
            (np.linalg.norm(reached[:, W] - target[:, W], axis=1) < MIRROR_REACH_M)
        reached_somewhere |= bool(ok.any())
        # where a mirror is reached, each joint's deviation covers the distance to it
        assert np.all(wide.q_std[ok] >= np.abs(mirror.q[ok] - narrow.q[ok]) - 1e-12)
    assert reached_somewhere
    # the arm's deviations grew well beyond the 1 deg given (the mirrors are far in depth)
    assert np.median(np.rad2deg(wide.q_std[:, 3:7])) > 5.0


def test_the_mirror_spread_from_given_mirrors_is_the_same_as_from_its_own():
    from solvers.depth_branches import with_mirror_spread

    estimate, body, camera, _ = _true_arm()
    narrow = Estimate(estimate.t, estimate.q, estimate.qdot, np.full_like(estimate.q, np.deg2rad(1.0)))
    mirrors = [mirrored_start(narrow, body, camera, elbow, wrist) for elbow, wrist in BRANCHES]
    given, own = with_mirror_spread(narrow, body, camera, mirrors), with_mirror_spread(narrow, body, camera)
    assert given.q_std is not None and own.q_std is not None
    np.testing.assert_array_equal(given.q_std, own.q_std)
    assert given.diagnostics == own.diagnostics
