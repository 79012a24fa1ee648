"""The backends' shared config checks (solvers.protocol.check_fields): each rule refuses a bad
field with a message naming it, and the backends' configs refuse through it."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from solvers.fixed_lag.config import FixedLagConfig
from solvers.nlp.config import NlpConfig
from solvers.pf.config import ParticleFilterConfig
from solvers.protocol import check_fields


@dataclass
class _Settings:
    rate: float | None = 1.0
    count: int = 3
    share: float = 0.5
    mode: str = "a"


@pytest.mark.parametrize("settings, rules, message", [
    (_Settings(rate=0.0), dict(positive=("rate",)), "rate must be positive, got 0.0"),
    (_Settings(rate=-1.0), dict(non_negative=("rate",)), "rate must be non-negative, got -1.0"),
    (_Settings(rate=float("inf")), dict(finite_non_negative=("rate",)),
     "rate must be finite and non-negative, got inf"),
    (_Settings(count=1), dict(at_least={"count": 2}), "count must be at least 2, got 1"),
    (_Settings(share=1.0), dict(within={"share": "[0, 1)"}), r"share must be in \[0, 1\), got 1.0"),
    (_Settings(share=0.0), dict(within={"share": "(0, 1]"}), r"share must be in \(0, 1\], got 0.0"),
    (_Settings(mode="c"), dict(choices={"mode": ("a", "b")}), "mode must be 'a' or 'b', got 'c'"),
    (_Settings(mode="d"), dict(choices={"mode": ("a", "b", "c")}), "mode must be 'a', 'b' or 'c', got 'd'"),
    (_Settings(rate=0.0), dict(positive=("rate",), optional=("rate",)), "rate must be positive or None, got 0.0"),
])
def test_each_rule_names_the_field_and_the_value(settings, rules, message):
    with pytest.raises(ValueError, match=message):
        check_fields(settings, **rules)


def test_good_fields_and_optional_nones_pass():
    check_fields(_Settings(), positive=("rate",), at_least={"count": 3}, within={"share": "[0.5, 0.5]"},
                 choices={"mode": ("a",)})
    check_fields(_Settings(rate=None), positive=("rate",), optional=("rate",))


@pytest.mark.parametrize("make, message", [
    (lambda: ParticleFilterConfig(ess_threshold=0.0), r"ess_threshold must be in \(0, 1\]"),
    (lambda: ParticleFilterConfig(resampling="bogus"), "resampling must be 'systematic'"),  # type: ignore[arg-type]
    (lambda: ParticleFilterConfig(proposal="manifold", reset_fraction=0.1, reset_hypotheses=1),
     "reset_hypotheses must be at least 2"),
    (lambda: ParticleFilterConfig(reset_gate_nats=float("nan")), "reset_gate_nats must be finite and non-negative"),
    (lambda: FixedLagConfig(relinearize_threshold_velocity=0.0), "relinearize_threshold_velocity must be positive"),
    (lambda: FixedLagConfig(relinearize_band=-1), "relinearize_band must be non-negative or None"),
    (lambda: FixedLagConfig(offsets_motion_psd_scale=float("inf")), "offsets_motion_psd_scale must be positive"),
    (lambda: NlpConfig(overlap_s=-1.0), "overlap_s must be non-negative"),
    (lambda: NlpConfig(acceptable_tolerance=1e-12), "acceptable_tolerance must be at least tolerance"),
])
def test_the_backends_configs_refuse_through_the_shared_checks(make, message):
    with pytest.raises(ValueError, match=message):
        make()
