"""The public API: import graphpose as gp."""

from __future__ import annotations

import numpy as np
import pytest

import graphpose as gp
from graphpose.app.cli.main import main
from graphpose.model.problem import problem_for_session
from solvers.registry import BackendOptions, backend


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    folder = tmp_path_factory.mktemp("api") / "s"
    assert main(["simulate", str(folder), "--duration", "2", "--seed", "4", "--task", "b"]) == 0
    return gp.read_session(folder)


def test_estimate_is_the_registrys_backend_with_the_options_by_name(session):
    est = gp.estimate(session, backend="pf", sensors="fused", seed=2, particles=80)
    direct = backend("pf").run(session, problem_for_session(session, "fused"), BackendOptions(seed=2, particles=80))
    np.testing.assert_array_equal(est.q, direct.q)
    assert isinstance(est, gp.Estimate) and est.backend == "pf"
    with pytest.raises(TypeError):
        gp.estimate(session, backend="pf", particle=80)      # a misspelt option is an error


def test_rula_scores_every_step_of_an_estimate(session):
    est = gp.estimate(session, backend="pf", particles=60)
    _, scores = gp.rula(est, session.body)
    assert len(scores.final) == len(est.t) and np.all((1 <= scores.final) & (scores.final <= 7))


def test_deviation_is_the_papers_box_plot_of_the_joint_angle_deviation(session):
    ref = session.reference
    assert ref is not None
    t = ref.t[::3] + 0.004                                   # between the reference's samples
    t = t[t <= ref.t[-1]]
    offset = np.deg2rad(np.linspace(1.0, 10.0, len(gp.JOINTS)))
    q = np.column_stack([np.interp(t, ref.t, ref.q[:, j]) for j in range(len(gp.JOINTS))]) + offset
    est = gp.Estimate(t, q, np.zeros_like(q))
    d = gp.deviation(est, ref)
    assert isinstance(d, gp.DeviationSummary) and d.count == q.size
    # 1, 2, ..., 10 deg at every step
    np.testing.assert_allclose([d.median, d.q75, d.whisker], [5.5, 8.0, 10.0], atol=1e-9)
    later = gp.Estimate(t + 100.0, q, np.zeros_like(q))
    with pytest.raises(ValueError, match="covers none of the estimate's"):
        gp.deviation(later, ref)


@pytest.mark.parametrize("name", ["pf", "pf-paper"])
def test_an_online_estimator_replays_to_the_batch_filters_estimate(session, name):
    online = gp.online_estimator(session, backend=name, seed=5, particles=60)
    times, kinds, index = session.observations()
    q = []
    for t, kind, i in zip(times.tolist(), kinds, index):
        if kind == 0:
            online.update_robot(t, session.robot.measurement(i))
        else:
            q.append(online.update_camera(t, session.keypoints.pixels[i], session.keypoints.confidence[i]).q)
    batch = gp.estimate(session, backend=name, seed=5, particles=60)
    assert len(q) == len(batch.t)
    np.testing.assert_allclose(np.array(q), batch.q, atol=1e-12)


def test_an_online_estimator_exists_for_the_online_backends_only(session):
    with pytest.raises(ValueError, match="no online estimator for backend 'smoother'"):
        gp.online_estimator(session, backend="smoother")  # pyright: ignore[reportCallIssue, reportArgumentType]  (deliberately invalid)
