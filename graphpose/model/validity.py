"""Posture validity v_p: the joint-limit network of Jiang & Liu (ICRA 2018) on the right arm.

The paper weights particles by the probability that the shoulder and elbow posture is one a
person can take, from the network of Y. Jiang and C. K. Liu, "Data-Driven Approach to
Simulating Realistic Human Joint Constraints", ICRA 2018 (arXiv:1709.08685), trained on the
pose prior of Akhter & Black (CVPR 2015). Its weights are DART's ``net-larm`` (BSD-2-Clause,
see ``graphpose/data/jiang2018/SOURCES.md``): a 6 -> 128 tanh -> 128 tanh -> 128 tanh -> 1
sigmoid MLP on ``x = [cos qz, sin qz, cos qx, sin qx, cos(qy + 2 pi/3), cos qe]``, valid iff
the output exceeds 0.5 (``dart/constraint/HumanArmJointLimitConstraint.cpp``).

**DART's angles.** For the LEFT arm of DART's kima skeleton, the humerus on the thorax is
``Rz(qz) Rx(-qx) Ry(qy)`` in thorax axes ``x`` from the agent's left to its right, ``y`` up,
``z`` posterior (+qz adduction, +qx extension, +qy external rotation); the elbow is
``Rx(qe)``, +qe flexion; all zero = arm hanging, elbow straight. DART feeds its right arm
through the mirror qz -> -qz, qy -> -qy.

**Our angles -> DART's** (joints.py: thorax ``x`` anterior, ``y`` up, ``z`` right). The
humerus on the thorax is ``R = Rx(-q4) Rz(q5) Ry(q6)`` and the elbow ``Rz(q7)``. DART's axes
are ``P v`` with ``P = [[0,0,1],[0,1,0],[-1,0,0]]`` (x_D = z, y_D = y, z_D = -x); mirroring
the right arm onto the left is ``M = diag(-1,1,1)`` in DART's axes. With ``Q = M P``
(symmetric, improper) the equivalent left-arm rotation is ``Q R Q``; conjugation by an
improper ``Q`` maps ``Rot(a, t)`` to ``Rot(Q a, -t)``, and ``Q e_x = -e_z``, ``Q e_y = e_y``,
``Q e_z = -e_x``, so::

    Q R Q = Rz(-q4) Rx(q5) Ry(-q6) = Rz(qz) Rx(-qx) Ry(qy),   Q Rz(q7) Q = Rx(q7)
    =>  qz = -q4,  qx = -q5,  qy = -q6,  qe = q7

(+q4 abduction = -qz, +q5 flexion = -qx, +q6 internal rotation = -qy, as the two tables
say). The two Euler sequences match axis for axis, so the extraction is exact and adds no
singularity (both are singular with the arm horizontal, where our angles keep their split).
:func:`dart_angles_from_rotation` extracts the angles of any rotation; the tests check that
it agrees with this closed form and that :func:`humerus_rotation` is the chain's.

**Branch.** ``(qz, qx, qy)`` and ``(qz + pi, pi - qx, qy + pi)`` are one rotation. The
network was trained on qy in [-2pi/3, pi/3], a half turn (qz, qx over the whole circle), so
exactly one of the two is in its domain, and that is the one evaluated. v_p is therefore a
function of the humerus orientation and the elbow angle only, never of how q winds round.
The branch changes at external rotation 60 deg (q6 = -60 deg, inside our box), where both
representations sit on the edge of the training domain and the network's answers differ
(at the seam, over the box, the label flips for 9 % of postures and log v_p jumps by 1.9 on
average). So that -log v_p stays a continuous, differentiable prior for the smoothers, the
two logits are blended over :data:`SEAM_BLEND` either side of the seam (a smoothstep in
``sin(qy + 2pi/3)``); elsewhere v_p is the network's output at the in-domain angles. (The
other seam, internal rotation 120 deg, is outside the box.)

**One definition.** The map to the network's inputs is written once on scalars
(:func:`arm_feature_values`, :mod:`graphpose.model.ops`); the layers are ``h @ W + b`` for numpy
arrays and CasADi rows alike, with ``tanh`` passed in (numpy's or CasADi's), since the ops
namespace has neither tanh nor exp. The logit is bounded (:attr:`PostureValidity.logit_bound`),
so the plain ``1 / (1 + exp(-z))`` and ``-log1p(exp(-z))`` never overflow.

**Blind spots** (larm_mlp.json): ``cos qe`` cannot tell flexion from hyperextension, the
labels ignore the humeral twist when the elbow is straight, and the network says nothing of
the forearm and wrist. :meth:`PostureValidity.is_valid` therefore also requires the box of
:mod:`graphpose.model.joints`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from graphpose.model.geometry import rotation_about
from graphpose.model.joints import JOINTS, check_posture, within_limits
from graphpose.model.ops import NUMPY, Ops, Scalar, casadi_ops

SHOULDER = (3, 4, 5)
"""Indices of the shoulder joints in ``q`` (abduction, flexion, rotation)."""
ELBOW = 6
"""Index of elbow flexion in ``q``."""

TWIST_RANGE = (-2.0 * np.pi / 3.0, np.pi / 3.0)
"""DART's left-arm twist qy that the network was trained on, rad (larm_mlp.json)."""

SEAM_BLEND = float(np.deg2rad(10.0))
"""Half-width of the blend across the branch seam (external rotation 60 deg), rad."""

FEATURES = ("cos qz", "sin qz", "cos qx", "sin qx", "cos(qy + 2pi/3)", "cos qe")
"""The network's inputs, in order."""

DART_FROM_THORAX = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
"""``P``: our thorax coordinates (x anterior, y up, z right) -> DART's (x left-to-right, y up,
z posterior)."""
MIRROR = np.diag([-1.0, 1.0, 1.0])
"""DART's right arm -> its left arm (reflection of DART's x, the left-right axis)."""
LEFT_FROM_RIGHT = MIRROR @ DART_FROM_THORAX
"""``Q = M P``: our right-arm thorax coordinates -> DART's left-arm ones."""
for _a in (DART_FROM_THORAX, MIRROR, LEFT_FROM_RIGHT):
    _a.setflags(write=False)

_GIMBAL = 1e-9
_BLOCK_BYTES = 1 << 20  # rows per block so that one hidden layer stays near 1 MB (cache)


# The map from our joint angles to DART's, on scalars of any namespace (numpy or CasADi).


def arm_feature_values(ops: Ops, q4: Scalar, q5: Scalar, q6: Scalar, q7: Scalar, sign: Scalar) -> tuple:
    """The network's 6 inputs for our right-arm angles (module docstring) in the representation
    ``sign``: +1 is ``qz, qx, qy = -q4, -q5, -q6``, -1 is ``(qz + pi, pi - qx, qy + pi)``."""
    t = 2.0 * np.pi / 3.0 - q6  # qy + 2pi/3 with qy = -q6
    return (sign * ops.cos(q4), -sign * ops.sin(q4), sign * ops.cos(q5), -ops.sin(q5), sign * ops.cos(t),
            ops.cos(q7))


def branch_weight(ops: Ops, q6: Scalar) -> Scalar:
    """Weight of the ``sign = +1`` representation: 1 where its twist is in :data:`TWIST_RANGE`
    (``sin(qy + 2pi/3) > 0``), 0 where the other's is, a smoothstep across :data:`SEAM_BLEND`."""
    u = 0.5 + ops.sin(2.0 * np.pi / 3.0 - q6) / (2.0 * np.sin(SEAM_BLEND))
    u = ops.fmax(0.0, -ops.fmax(-u, -1.0))  # clip to [0, 1]
    return u * u * (3.0 - 2.0 * u)


def _arm_feature_jacobian(q4, q5, q6, q7, sign) -> np.ndarray:
    """(n, 6, 4) derivatives of :func:`arm_feature_values` with respect to (q4, q5, q6, q7)."""
    t = 2.0 * np.pi / 3.0 - q6
    J = np.zeros(np.shape(q4) + (6, 4))
    J[..., 0, 0] = -sign * np.sin(q4)
    J[..., 1, 0] = -sign * np.cos(q4)
    J[..., 2, 1] = -sign * np.sin(q5)
    J[..., 3, 1] = -np.cos(q5)
    J[..., 4, 2] = sign * np.sin(t)
    J[..., 5, 3] = -np.sin(q7)
    return J


def _branch_weight_derivative(q6: np.ndarray) -> np.ndarray:
    """d :func:`branch_weight` / d q6 (0 outside the seam, where the weight is clipped)."""
    t = 2.0 * np.pi / 3.0 - q6
    u = 0.5 + np.sin(t) / (2.0 * np.sin(SEAM_BLEND))
    inside = (u > 0.0) & (u < 1.0)
    return np.where(inside, 6.0 * u * (1.0 - u) * -np.cos(t) / (2.0 * np.sin(SEAM_BLEND)), 0.0)


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles in [-pi, pi)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _training_branch(qz: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    """(..., 3) wrapped angles of the representation whose qy is in :data:`TWIST_RANGE`."""
    qz, qx, qy = _wrap(qz), _wrap(qx), _wrap(qy)
    other = (qy < TWIST_RANGE[0]) | (qy >= TWIST_RANGE[1])
    return np.stack([np.where(other, _wrap(qz + np.pi), qz),
                     np.where(other, _wrap(np.pi - qx), qx),
                     np.where(other, _wrap(qy + np.pi), qy)], axis=-1)


def dart_left_arm_angles(q: object) -> np.ndarray:
    """DART left-arm angles (qz, qx, qy, qe) (..., 4), rad, equivalent to the right-arm postures
    ``q`` (..., 10): qz, qx wrapped to [-pi, pi), qy in :data:`TWIST_RANGE`, qe = elbow flexion."""
    q = check_posture(q)
    angles = _training_branch(-q[..., 3], -q[..., 4], -q[..., 5])
    return np.concatenate([angles, q[..., ELBOW:ELBOW + 1]], axis=-1)


def features_from_dart_angles(angles: object) -> np.ndarray:
    """The network's inputs (..., 6) for DART left-arm angles (qz, qx, qy, qe) (..., 4), rad."""
    a = np.asarray(angles, dtype=float)
    if a.ndim == 0 or a.shape[-1] != 4 or not np.all(np.isfinite(a)):
        raise ValueError(f"expected finite DART arm angles (qz, qx, qy, qe) of shape (..., 4), got shape {a.shape}")
    qz, qx, qy, qe = np.moveaxis(a, -1, 0)
    return np.stack([np.cos(qz), np.sin(qz), np.cos(qx), np.sin(qx), np.cos(qy + 2.0 * np.pi / 3.0), np.cos(qe)], -1)


# Rotations (numpy, batched), for checking the closed form and for rotations from elsewhere.


def humerus_rotation(q: object) -> np.ndarray:
    """``R_thorax_humerus`` (..., 3, 3) of postures ``q`` (..., 10): the shoulder joints of
    :data:`graphpose.model.joints.JOINTS` in order, each about ``sign * axis`` (= Rx(-q4) Rz(q5) Ry(q6))."""
    q = check_posture(q)
    R = np.broadcast_to(np.eye(3), q.shape[:-1] + (3, 3))
    for j in SHOULDER:
        joint = JOINTS[j]
        R = R @ rotation_about(joint.axis, joint.sign * q[..., j])
    return R


def left_arm_rotation(q: object) -> np.ndarray:
    """The humerus rotation of postures ``q`` mirrored onto DART's left arm, DART axes (..., 3, 3)."""
    return LEFT_FROM_RIGHT @ humerus_rotation(q) @ LEFT_FROM_RIGHT.T


def dart_rotation(angles: object) -> np.ndarray:
    """DART's shoulder rotation ``Rz(qz) Rx(-qx) Ry(qy)`` (..., 3, 3) of angles (..., 3), rad."""
    a = np.asarray(angles, dtype=float)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"expected DART shoulder angles (qz, qx, qy) of shape (..., 3), got shape {a.shape}")
    return rotation_about("z", a[..., 0]) @ rotation_about("x", -a[..., 1]) @ rotation_about("y", a[..., 2])


def dart_angles_from_rotation(R: object) -> np.ndarray:
    """DART shoulder angles (qz, qx, qy) (..., 3) of rotations ``R = Rz(qz) Rx(-qx) Ry(qy)``
    (..., 3, 3): the representation with qy in :data:`TWIST_RANGE`, qz and qx in [-pi, pi).

    With the arm horizontal (cos qx = 0) only qz +- qy is defined; there qy = 0 is returned.

    Raises:
        ValueError: not (..., 3, 3), not finite, or not a rotation (to 1e-6).
    """
    R = np.asarray(R, dtype=float)
    if R.ndim < 2 or R.shape[-2:] != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"expected finite rotation matrices of shape (..., 3, 3), got shape {R.shape}")
    error = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(initial=0.0)
    if error > 1e-6 or np.any(np.linalg.det(R) < 0.0):
        raise ValueError(f"not rotation matrices (|R^T R - I| up to {error:.2g}, or det < 0)")
    # R[2,1] = sin(-qx); the second column is cos(qx) (-sin qz, cos qz, .)
    # and the third row cos(qx) (-sin qy, ., cos qy) (see larm_mlp.json, bone directions).
    cos_x = np.hypot(R[..., 0, 1], R[..., 1, 1])
    lock = cos_x < _GIMBAL
    qx = -np.arctan2(R[..., 2, 1], cos_x)
    qz = np.where(lock, np.arctan2(R[..., 1, 0], R[..., 0, 0]), np.arctan2(-R[..., 0, 1], R[..., 1, 1]))
    qy = np.where(lock, 0.0, np.arctan2(-R[..., 2, 0], R[..., 2, 2]))
    return _training_branch(qz, qx, qy)


# The network.


def _network(h, layers: Sequence[tuple], tanh: Callable):
    """Logit of the MLP: tanh on every hidden layer, none on the last (``h @ W + b`` serves
    numpy arrays (..., n) and CasADi row vectors alike)."""
    for W, b in layers[:-1]:
        h = tanh(h @ W + b)
    W, b = layers[-1]
    return h @ W + b


def _network_with_gradient(h: np.ndarray, layers: Sequence[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """The logit (n,) of :func:`_network` on rows ``h`` (n, n_in) and its gradient (n, n_in)
    by back-propagation through the tanh layers."""
    slopes = []
    for W, b in layers[:-1]:
        h = np.tanh(h @ W + b)
        slopes.append(1.0 - h * h)
    W, b = layers[-1]
    z = (h @ W + b)[:, 0]
    g = W[:, 0]
    for (W, _), slope in zip(reversed(layers[:-1]), reversed(slopes)):
        g = (g * slope) @ W.T
    return z, g


def _casadi():
    casadi_ops()  # raises the ImportError that names the extra
    import casadi

    return casadi


@dataclass(frozen=True, eq=False)
class PostureValidity:
    """The Jiang & Liu (2018) arm network, evaluated on our right-arm postures.

    ``weights[k]`` is (n_in, n_out) and ``biases[k]`` (n_out,), in evaluation order; every
    layer but the last is tanh, the last a sigmoid with one output. ``dtype`` is the numpy
    evaluation's (float32 is about 2.4x faster and agrees to ~3e-6; CasADi is always float64).
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    dtype: str = "float64"
    source: str = ""
    """Where the weights were read from (for messages)."""

    def __post_init__(self) -> None:
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")
        if len(self.weights) != len(self.biases) or len(self.weights) < 2:
            raise ValueError(f"need as many bias vectors as weight matrices, at least 2 layers; got "
                             f"{len(self.weights)} and {len(self.biases)}")
        weights, biases, n_in = [], [], len(FEATURES)
        for k, (W, b) in enumerate(zip(self.weights, self.biases)):
            W, b = np.array(W, dtype=self.dtype), np.array(b, dtype=self.dtype)
            if W.ndim != 2 or W.shape[0] != n_in or b.shape != (W.shape[1],):
                raise ValueError(f"layer {k}: expected W of shape ({n_in}, n) and b of shape (n,), got "
                                 f"{W.shape} and {b.shape}")
            if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
                raise ValueError(f"layer {k}: non-finite weights")
            W.setflags(write=False)
            b.setflags(write=False)
            weights.append(W)
            biases.append(b)
            n_in = W.shape[1]
        if n_in != 1:
            raise ValueError(f"the last layer must have 1 output, got {n_in}")
        object.__setattr__(self, "weights", tuple(weights))
        object.__setattr__(self, "biases", tuple(biases))
        if self.logit_bound > 700.0:  # then exp(-logit) could overflow in float64
            raise ValueError(f"the logit can reach {self.logit_bound:.0f}; the sigmoid needs |logit| <= 700")

    @classmethod
    def from_npz(cls, path: str | Path, dtype: str = "float64") -> PostureValidity:
        """Read ``W0, b0, ..., activations`` as written in ``larm_mlp.npz``.

        Raises:
            ValueError: unreadable file, missing keys, other activations or bad shapes.
        """
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: cannot read the network: {exc}") from exc
        n = sum(1 for key in arrays if key.startswith("W"))
        missing = [key for k in range(n) for key in (f"W{k}", f"b{k}") if key not in arrays]
        if n == 0 or missing or "activations" not in arrays:
            raise ValueError(f"{path}: expected keys W0, b0, ..., activations; missing {missing or 'W0/activations'}")
        expected = ("tanh",) * (n - 1) + ("sigmoid",)
        if tuple(str(a) for a in arrays["activations"]) != expected:
            raise ValueError(f"{path}: activations must be {expected}, got {tuple(arrays['activations'])}")
        try:
            return cls(tuple(arrays[f"W{k}"] for k in range(n)), tuple(arrays[f"b{k}"] for k in range(n)),
                       dtype, str(path))
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from exc

    @classmethod
    def from_package(cls, dtype: str = "float64") -> PostureValidity:
        """DART's ``net-larm`` as shipped in ``graphpose/data/jiang2018/larm_mlp.npz``."""
        resource = resources.files("graphpose") / "data" / "jiang2018" / "larm_mlp.npz"
        with resources.as_file(resource) as path:
            return cls.from_npz(path, dtype)

    def astype(self, dtype: str) -> PostureValidity:
        """The same network evaluated in another numpy dtype."""
        return PostureValidity(self.weights, self.biases, dtype, self.source)

    @property
    def logit_bound(self) -> float:
        """``sum |W_last| + |b_last|``: no input can push the logit further (tanh is in [-1, 1]),
        so v_p is in [sigmoid(-bound), sigmoid(bound)] and -log v_p <= bound (67.5 for net-larm)."""
        return float(np.abs(self.weights[-1].astype(float)).sum() + np.abs(self.biases[-1].astype(float)).sum())

    # numpy evaluation

    def logit_of_features(self, x: object) -> np.ndarray:
        """The network before its sigmoid, for inputs (..., 6) in :data:`FEATURES` order."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 0 or x.shape[-1] != len(FEATURES):
            raise ValueError(f"expected network inputs of shape (..., {len(FEATURES)}), got shape {x.shape}")
        rows = x.reshape(-1, len(FEATURES)).astype(self.dtype)
        layers = list(zip(self.weights, self.biases))
        out = np.empty(rows.shape[0])
        block = max(256, _BLOCK_BYTES // (self.weights[0].shape[1] * rows.itemsize))
        for start in range(0, rows.shape[0], block):  # blocks of rows, not a loop over postures
            out[start:start + block] = _network(rows[start:start + block], layers, np.tanh)[:, 0]
        return out.reshape(x.shape[:-1])

    def features(self, q: object) -> np.ndarray:
        """The network's inputs (..., 6) for postures ``q`` (..., 10), rad, at the in-domain angles
        (:func:`dart_left_arm_angles`)."""
        q = check_posture(q)
        q4, q5, q6, q7 = (q[..., j] for j in (3, 4, 5, ELBOW))
        sign = np.where(branch_weight(NUMPY, q6) >= 0.5, 1.0, -1.0)
        return np.stack(arm_feature_values(NUMPY, q4, q5, q6, q7, sign), axis=-1)

    def logit(self, q: object) -> np.ndarray:
        """``log(v_p / (1 - v_p))`` (...,) for postures ``q`` (..., 10), rad."""
        q = check_posture(q)
        z = self.logit_of_features(self.features(q))
        q4, q5, q6, q7 = (q[..., j] for j in (3, 4, 5, ELBOW))
        w = branch_weight(NUMPY, q6)
        seam = (w > 0.0) & (w < 1.0)
        if np.any(seam):  # near the seam only: blend with the other representation
            w_other = np.where(w >= 0.5, 1.0 - w, w)[seam]
            sign = np.where(w >= 0.5, -1.0, 1.0)[seam]
            other = np.stack(arm_feature_values(NUMPY, q4[seam], q5[seam], q6[seam], q7[seam], sign), axis=-1)
            z[seam] = (1.0 - w_other) * z[seam] + w_other * self.logit_of_features(other)
        return z

    def __call__(self, q: object) -> np.ndarray:
        """v_p in (0, 1), shape (...,), for postures ``q`` (..., 10), rad.

        Raises:
            ValueError: ``q`` is not (..., 10) or has a non-finite angle.
        """
        return 1.0 / (1.0 + np.exp(-self.logit(q)))

    def log_validity(self, q: object) -> np.ndarray:
        """``log v_p`` (...,) without rounding to -inf (``-log1p(exp(-logit))``), for a soft
        prior ``-log v_p``, which is at most :attr:`logit_bound`."""
        return -np.log1p(np.exp(-self.logit(q)))

    def log_validity_and_gradient(self, q: object) -> tuple[np.ndarray, np.ndarray]:
        """``log v_p`` (...,) of postures ``q`` (..., 10), rad, and its exact gradient (..., 10)
        with respect to ``q`` (back-propagation through the network and the feature map, the
        seam blend included; zero outside the shoulder and elbow): for the smoothers' soft
        prior ``-log v_p``."""
        q = check_posture(q)
        flat = q.reshape(-1, len(JOINTS))
        q4, q5, q6, q7 = (flat[:, j] for j in (3, 4, 5, ELBOW))
        w = branch_weight(NUMPY, q6)
        sign = np.where(w >= 0.5, 1.0, -1.0)
        z, dz = self._logit_and_gradient(q4, q5, q6, q7, sign)
        seam = (w > 0.0) & (w < 1.0)
        if np.any(seam):  # z = w z(+1) + (1 - w) z(-1) there, as in :meth:`logit`
            z_o, dz_o = self._logit_and_gradient(q4[seam], q5[seam], q6[seam], q7[seam], -sign[seam])
            own = w[seam] >= 0.5
            z_p, z_m = np.where(own, z[seam], z_o), np.where(own, z_o, z[seam])
            dz_p, dz_m = np.where(own[:, None], dz[seam], dz_o), np.where(own[:, None], dz_o, dz[seam])
            ws = w[seam][:, None]
            dz[seam] = ws * dz_p + (1.0 - ws) * dz_m
            dz[seam, 2] += _branch_weight_derivative(q6[seam]) * (z_p - z_m)
            z[seam] = w[seam] * z_p + (1.0 - w[seam]) * z_m
        gradient = np.zeros_like(flat)
        gradient[:, [3, 4, 5, ELBOW]] = dz / (1.0 + np.exp(z))[:, None]  # d log v / dz = sigmoid(-z)
        return -np.log1p(np.exp(-z)).reshape(q.shape[:-1]), gradient.reshape(q.shape)

    def _logit_and_gradient(self, q4, q5, q6, q7, sign) -> tuple[np.ndarray, np.ndarray]:
        """The logit (n,) in representation ``sign`` and its derivatives (n, 4) on (q4, q5, q6, q7)."""
        x = np.stack(arm_feature_values(NUMPY, q4, q5, q6, q7, sign), axis=-1).astype(self.dtype)
        layers = list(zip(self.weights, self.biases))
        z, g = np.empty(len(x)), np.empty(x.shape)
        block = max(256, _BLOCK_BYTES // (self.weights[0].shape[1] * x.itemsize))
        for start in range(0, len(x), block):  # blocks of rows, not a loop over postures
            z[start:start + block], g[start:start + block] = _network_with_gradient(x[start:start + block], layers)
        return z, np.einsum("nf,nfj->nj", g, _arm_feature_jacobian(q4, q5, q6, q7, sign))

    def of_dart_angles(self, angles: object) -> np.ndarray:
        """The network's output for DART left-arm angles (qz, qx, qy, qe) (..., 4), rad, as DART
        evaluates it (no branch choice, no limits)."""
        z = self.logit_of_features(features_from_dart_angles(angles))
        return 1.0 / (1.0 + np.exp(-z))

    def is_valid(self, q: object) -> np.ndarray:
        """Boolean (...,): v_p > 0.5 (DART's rule) AND every joint within the box of
        :mod:`graphpose.model.joints`, which catches what the network cannot see (elbow
        hyperextension, twist with a straight elbow, the forearm and wrist)."""
        q = check_posture(q)
        return (self(q) > 0.5) & within_limits(q)

    # CasADi evaluation (the same feature map; the same layers as DM constants)

    def casadi_expressions(self, q) -> tuple:
        """``(v_p, log v_p)`` as CasADi expressions of a symbolic posture ``q`` (10 entries, SX or MX)."""
        ca = _casadi()
        if q.numel() != len(JOINTS):
            raise ValueError(f"expected a symbolic posture with {len(JOINTS)} entries, got {q.numel()}")
        ops = casadi_ops()
        layers = [(ca.DM(W.astype(float)), ca.DM(b.astype(float)).T) for W, b in zip(self.weights, self.biases)]
        x = ca.MX.sym("x", 1, len(FEATURES))  # MX keeps the layers matrix products
        network = ca.Function("jiang2018_logit", [x], [_network(x, layers, ca.tanh)])
        z_plus, z_minus = (network(ca.horzcat(*arm_feature_values(ops, q[3], q[4], q[5], q[ELBOW], sign)))
                           for sign in (1.0, -1.0))
        w = branch_weight(ops, q[5])
        # short-circuit (MX): away from the seam only one representation is evaluated
        z = ca.if_else(w >= 1.0, z_plus, ca.if_else(w <= 0.0, z_minus, w * z_plus + (1.0 - w) * z_minus, True), True)
        return 1.0 / (1.0 + ca.exp(-z)), -ca.log1p(ca.exp(-z))

    def casadi_function(self):
        """``q[10] -> (validity, log_validity)`` as a CasADi ``Function`` (MX: 3-6x faster than SX
        here, since the layers stay matrix products and the seam branches short-circuit)."""
        ca = _casadi()
        q = ca.MX.sym("q", len(JOINTS))
        v, log_v = self.casadi_expressions(q)
        return ca.Function("posture_validity", [q], [v, log_v], ["q"], ["validity", "log_validity"])


__all__ = [
    "SHOULDER", "ELBOW", "TWIST_RANGE", "SEAM_BLEND", "FEATURES", "DART_FROM_THORAX", "MIRROR", "LEFT_FROM_RIGHT",
    "arm_feature_values", "branch_weight", "dart_left_arm_angles", "features_from_dart_angles", "humerus_rotation",
    "left_arm_rotation", "dart_rotation", "dart_angles_from_rotation", "PostureValidity",
]
