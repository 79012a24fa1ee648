"""The particle filter's settings (:class:`ParticleFilterConfig`): the paper's filter by default,
the remedies for its degeneracy in 20 dimensions as options (see :mod:`solvers.pf.filter`).

How the defaults of :meth:`ParticleFilterConfig.recommended` were chosen
is in docs/particle_filter.md (the reasons and the commands that measure them).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from solvers.numerics.resampling import SCHEMES, Resampling
from solvers.protocol import check_fields

Proposal = Literal["bootstrap", "manifold"]
Precision = Literal["float64", "float32"]


@dataclass(frozen=True)
class ParticleFilterConfig:
    """Settings of the particle filter (defaults: the paper's filter)."""

    n_particles: int = 500
    """N (the paper: 500)."""
    proposal: Proposal = "bootstrap"
    """``bootstrap`` (the paper) or ``manifold`` (robot-informed, see :mod:`solvers.pf.filter`)."""
    likelihood_inflation: float = 1.0
    """Deviations in the weights are multiplied by this (1: the paper's likelihood)."""
    resampling: Resampling = "systematic"
    ess_threshold: float = 1.0
    """Resample when the effective sample size falls below this fraction of N (1: after every
    update, as the paper does)."""
    roughening: float = 0.0
    """Gordon's K; 0 turns roughening off."""
    roughening_unobserved: float = 1.0
    """Fraction of the roughening given to a joint (and its rate) whose nearest keypoint down
    the chain was not detected in the latest camera frame with detections (the shoulder's
    three joints: the elbow; elbow flexion and pronation: the wrist; the trunk's: Neck and
    RShoulder). The wrist's two joints move no keypoint (the stylus fixes them) and are always
    roughened in full. 1 roughens every joint alike (Gordon's); 0 leaves such joints to the
    motion model while their keypoint is hidden, so that the arm's swivel, which only the
    elbow shows, is not re-spread at every resampling."""
    unobserved_kernel: Literal["scaled", "preserve"] = "scaled"
    """What the joints of ``roughening_unobserved`` get instead of Gordon's jitter: ``scaled``
    (that fraction of it) or ``preserve``: Liu & West's (2001) shrinkage kernel, which keeps the
    weighted mean and spread those coordinates had before resampling (``x <- m + a (x - m) +
    h sd eps``, ``h = roughening``, ``a = sqrt(1 - h^2)``): the cloud neither grows along the
    unobserved swivel, as ptp-scaled roughening makes it, nor collapses by resampling alone.
    With ``preserve`` the fraction ``roughening_unobserved`` is not used."""
    decouple_unseen: bool = False
    """Camera alone, resampling leaves the joints no keypoint moves (forearm pronation, the
    wrist's two) and their rates as they were: no weight depends on them (the prior and the
    motion model are independent per joint), so their posterior is their prior, and resampling
    them with the observed joints' weights only collapsed them onto a few ancestors (a spread of
    a degree where nothing is known). Off with ``use_validity`` (v_p couples the joints)."""
    manifold_iterations: int = 1
    """Gauss-Newton steps of the manifold proposal per robot sample."""
    reset_fraction: float = 0.0
    """Sensor resetting (:mod:`solvers.pf.reset`, manifold proposal only): at every camera frame
    with detections, this fraction of the particles is drawn around the best per-frame inverse
    kinematics of the stylus pose and the keypoints instead of by the motion model, with weights
    corrected for that mixture proposal. It lets a cloud that collapsed on a wrong branch of the
    arm's redundancy (under occlusion) come back. Camera alone (no stylus to project onto, so
    the prediction is the bootstrap one) the inverse kinematics fits the keypoints alone and the
    draws set the joints a keypoint observes: the filter's only proposal informed by the data. 0 turns it off;
    :meth:`recommended` uses 0.1."""
    reset_gate_nats: float = 0.0
    """The reset's gate, nats (0: no gate, a draw at every camera frame). With a margin ``m`` > 0
    a camera frame draws only when its best inverse-kinematics hypothesis explains the keypoints
    better than the predicted cloud by more than ``m`` in the filter's own (inflated)
    log-likelihood, ``log L(q*) - log sum_i w_i L_i > m`` (:func:`solvers.pf.reset.evidence_gap`):
    when the frame's keypoints contradict the cloud. The decision is taken before drawing, so
    the mixture fraction is ``reset_fraction`` or 0 at each frame and the weights stay those of
    the mixture proposal; gated-off frames are counted in the diagnostics (``reset_gated``)."""
    reset_probability: float = 1e-3
    """The reset's model: the prior probability, per camera frame, that the posture is redrawn
    from the initial prior (uniform over the limits, on the stylus manifold). The reset
    particles' weights are about this small unless the keypoints favour them over the cloud."""
    reset_hypotheses: int = 8
    """Inverse-kinematics hypotheses tracked from frame to frame (the worst and any duplicate
    restarted from a uniform draw at each frame, one from the filter's estimate)."""
    reset_iterations: int = 1
    """Gauss-Newton steps of each hypothesis per camera frame (they carry over from frame to frame)."""
    reset_widening: float = 1.5
    """The reset proposal's deviations are this multiple of the Laplace approximation's."""
    use_validity: bool = False
    """Multiply the weights by the posture validity v_p (Jiang & Liu 2018)."""
    compiled: bool = True
    """Evaluate the likelihoods and the manifold step with the compiled C of the same model
    (:mod:`solvers.pf.compiled`) when CasADi and a C compiler are present; False (or neither
    present) uses numpy. Both give the same filter to round-off (tests/test_pf_compiled_matches_numpy.py)."""
    precision: Precision = "float64"
    """``float32``: the process and roughening noise are drawn by Box-Muller from float32
    uniforms (:class:`solvers.numerics.normals.Float32Normals`) instead of numpy's float64 ziggurat,
    and the compiled path takes the joint angles' cosines and sines computed in float32 (the
    likelihood itself stays float64): faster at large N, a different random stream and a
    slightly perturbed log-weight, so not the default."""

    @classmethod
    def paper(cls) -> ParticleFilterConfig:
        """The paper's filter: bootstrap proposal, its likelihood, N = 500, resampling every update."""
        return cls()

    @classmethod
    def recommended(cls, n_particles: int = 500) -> ParticleFilterConfig:
        """graphpose's default: the manifold proposal, deviations x30 in the weights, roughening
        0.2 (with the spread-preserving kernel for the joints whose keypoint is hidden),
        resampling below half the particles and sensor resetting of 10 % of the particles at
        each camera frame (ungated), chosen on the simulated study (bench/study_particle_filter.py,
        docs/particle_filter.md)."""
        return cls(n_particles=n_particles, proposal="manifold", likelihood_inflation=30.0,
                   roughening=0.2, ess_threshold=0.5, unobserved_kernel="preserve", reset_fraction=0.1,
                   decouple_unseen=True)

    @classmethod
    def warm_start(cls, n_particles: int = 500) -> ParticleFilterConfig:
        """The smoothers' warm start (factor graph, fixed-lag warm-up, NLP): :meth:`recommended`
        without sensor resetting. The smoothers run it on their own problem, whose keypoint
        deviation is OpenPose-level (10 px, x30 in the weights), where the keypoints say too
        little to choose the reset's draws, and resetting there made the filter and the smoother
        started from it worse (docs/particle_filter.md)."""
        return replace(cls.recommended(n_particles), reset_fraction=0.0)

    @classmethod
    def camera_warm_start(cls, n_particles: int = 500) -> ParticleFilterConfig:
        """The smoothers' warm start camera alone (the fixed-lag warm-up, and through it the
        smoother's and the NLP's start): :meth:`recommended`, sensor resetting included (the
        only proposal the keypoints inform without a stylus), with the inflation 0.5 that
        weighs the smoothers' 10 px keypoints at the deviation the pf backend's filter gives
        the paper's (0.17 px x 30): at 10 px x 30 the keypoints hardly weigh, and the
        warm-up followed its prior instead of the images (docs/particle_filter.md)."""
        return replace(cls.recommended(n_particles), likelihood_inflation=0.5)

    def __post_init__(self) -> None:
        check_fields(self, positive=("likelihood_inflation",), non_negative=("roughening",),
                     at_least={"n_particles": 2, "manifold_iterations": 1},
                     within={"ess_threshold": "(0, 1]", "roughening_unobserved": "[0, 1]", "reset_fraction": "[0, 1)"},
                     choices={"precision": ("float64", "float32"), "proposal": ("bootstrap", "manifold"),
                              "resampling": tuple(SCHEMES), "unobserved_kernel": ("scaled", "preserve")})
        if self.unobserved_kernel == "preserve" and not self.roughening < 1.0:
            raise ValueError(f"the preserving kernel needs roughening below 1, got {self.roughening}")
        if self.reset_fraction > 0:
            if self.proposal != "manifold":
                raise ValueError("sensor resetting (reset_fraction > 0) needs the manifold proposal")
            check_fields(self, positive=("reset_widening",), at_least={"reset_hypotheses": 2, "reset_iterations": 1},
                         within={"reset_probability": "(0, 1)"})
        check_fields(self, finite_non_negative=("reset_gate_nats",))
