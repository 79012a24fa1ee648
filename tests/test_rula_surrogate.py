"""RULA's surrogate: its distance to the exact grand score (uniform postures and near the working
posture), its limit as the widths go to zero, the profile, and its CasADi form and gradients."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import BODY, working_posture
from graphpose import ergonomics as rula
from graphpose.model.joints import LOWER, UPPER, sample_uniform


def _distance(q, settings=rula.SurrogateSettings()):
    exact = rula.score_postures(BODY, q)[1].final
    smooth = rula.surrogate_scores(BODY, q, settings=settings)
    return float(np.mean(np.abs(smooth - exact))), float(np.mean(np.rint(smooth) == exact))


def test_surrogate_distance_on_uniform_postures():
    q = sample_uniform(np.random.default_rng(20221213), 20_000)
    mae, agreement = _distance(q)
    print(f"\nsurrogate vs exact, uniform within the limits: mean |diff| {mae:.3f}, agreement {agreement:.1%}")
    assert mae < 0.2 and agreement > 0.9


def test_surrogate_distance_near_the_working_posture():
    rng = np.random.default_rng(20221214)
    q = np.clip(working_posture() + np.deg2rad(rng.uniform(-10.0, 10.0, (20_000, 10))), LOWER, UPPER)
    mae, agreement = _distance(q)
    print(f"\nsurrogate vs exact, working posture +-10 deg: mean |diff| {mae:.3f}, agreement {agreement:.1%}")
    assert mae < 0.25 and agreement > 0.8


def test_surrogate_tends_to_the_exact_score():
    q = sample_uniform(np.random.default_rng(5), 5_000)
    narrow = rula.SurrogateSettings(angle_width_deg=0.01, distance_width_m=1e-5)
    mae, agreement = _distance(q, narrow)
    assert mae < 0.005 and agreement > 0.999
    wide = _distance(q, rula.SurrogateSettings(angle_width_deg=6.0))[0]
    assert wide > _distance(q)[0] > mae


def test_surrogate_follows_the_profile():
    q = working_posture()
    light = float(rula.surrogate_scores(BODY, q))
    heavy = float(rula.surrogate_scores(BODY, q,
                                        rula.RulaProfile(load_kg=12.0, load_pattern="static", muscle_use=True)))
    assert 1.0 <= light < heavy <= 7.0


def test_surrogate_on_casadi_matches_numpy_and_has_gradients():
    ca = pytest.importorskip("casadi")
    f = rula.surrogate_function(BODY)
    q = sample_uniform(np.random.default_rng(7), 20)
    np.testing.assert_allclose([float(f(x)) for x in q], rula.surrogate_scores(BODY, q), rtol=1e-12, atol=1e-12)
    x = ca.SX.sym("x", 10)
    gradient = ca.Function("g", [x], [ca.gradient(f(x), x)])
    g = np.array(gradient(working_posture())).ravel()
    assert np.all(np.isfinite(g)) and np.linalg.norm(g) > 0
    step = 1e-6
    e = np.zeros(10)
    e[4] = step  # shoulder flexion
    numeric = (float(f(working_posture() + e)) - float(f(working_posture() - e))) / (2 * step)
    assert g[4] == pytest.approx(numeric, rel=1e-5, abs=1e-8)
