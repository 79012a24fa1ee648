"""Rigid transforms, rotation checks, the SO(3) exponential/logarithm and its Jacobian.

scipy's ``Rotation`` is the outside reference for every rotation formula.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from graphpose.model.geometry import (
    Transform,
    check_rotation_matrix,
    rotation_about,
    rotation_from_quaternion,
    rotation_from_rotvec,
    rotvec_from_rotation,
    so3_log,
    so3_right_jacobian_inverse,
)
from graphpose.model.ops import NUMPY, Mat3, casadi_ops, columns_from_array, mat3, vec_from_array

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)


def random_unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    # scipy takes random_state through a decorator: its signature shows only rng
    return Rotation.random(n, random_state=rng).as_matrix()  # pyright: ignore[reportCallIssue]


def same_rotation_vector(a: np.ndarray, b: np.ndarray, atol: float) -> bool:
    """Equal, or (for a half turn, where phi and -phi are the same rotation) opposite."""
    a, b = np.asarray(a), np.asarray(b)
    if np.allclose(a, b, rtol=0, atol=atol):
        return True
    return bool(np.linalg.norm(a) > np.pi - 1e-3 and np.allclose(a, -b, rtol=0, atol=atol))


def log_numpy(R: np.ndarray) -> np.ndarray:
    return np.array(so3_log(NUMPY, columns_from_array(R)), dtype=float)


def casadi_columns(M) -> Mat3:
    """The columns of a (3, 3) CasADi matrix, as the ops functions take a matrix."""
    return mat3(lambda i, j: M[i, j])


def jr_inv_numpy(phi: np.ndarray) -> np.ndarray:
    columns = so3_right_jacobian_inverse(NUMPY, vec_from_array(phi))
    return np.array(columns, dtype=float).T


# check_rotation_matrix


def test_check_rotation_matrix_accepts_a_rotation_and_returns_floats():
    R = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    out = check_rotation_matrix(R.tolist())
    assert out.dtype == float and out.shape == (3, 3)
    np.testing.assert_array_equal(out, R)


@pytest.mark.parametrize("bad", [np.eye(2), np.eye(4), np.ones(9), np.eye(3)[None]])
def test_check_rotation_matrix_rejects_wrong_shape(bad):
    with pytest.raises(ValueError, match=r"my_R: expected a rotation matrix of shape \(3, 3\), got shape"):
        check_rotation_matrix(bad, "my_R")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_check_rotation_matrix_rejects_non_finite_entries(value):
    R = np.eye(3)
    R[1, 2] = value
    with pytest.raises(ValueError, match="my_R: rotation matrix has non-finite entries"):
        check_rotation_matrix(R, "my_R")


def test_check_rotation_matrix_rejects_non_orthonormal():
    with pytest.raises(ValueError, match=r"my_R is not a rotation matrix: max \|R\^T R - I\|"):
        check_rotation_matrix(np.diag([1.0, 1.0, 1.01]), "my_R")
    sheared = np.eye(3)
    sheared[0, 1] = 1e-3
    with pytest.raises(ValueError, match="not a rotation matrix"):
        check_rotation_matrix(sheared, "my_R")


@pytest.mark.parametrize("reflection", [np.diag([1.0, 1.0, -1.0]), -np.eye(3),
                                        np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, 1]])])
def test_check_rotation_matrix_rejects_reflections(reflection):
    with pytest.raises(ValueError, match=r"my_R is not a rotation matrix: determinant -1 \(a reflection"):
        check_rotation_matrix(reflection, "my_R")


def test_check_rotation_matrix_tolerates_round_off_only():
    R = Rotation.from_rotvec([1.0, 2.0, -0.5]).as_matrix()
    check_rotation_matrix(R + 1e-9)
    with pytest.raises(ValueError, match="not a rotation matrix"):
        check_rotation_matrix(R + 1e-4)


# Transform


def random_transform(rng: np.random.Generator) -> Transform:
    return Transform(random_rotations(rng, 1)[0], rng.normal(size=3))


@settings(max_examples=30, deadline=None)
@given(seed=SEEDS)
def test_transform_compose_inverse_apply_identities(seed):
    rng = np.random.default_rng(seed)
    A, B, C = (random_transform(rng) for _ in range(3))
    points = rng.normal(size=(5, 3))
    # (A B) x = A (B x)
    np.testing.assert_allclose((A @ B).apply(points), A.apply(B.apply(points)), atol=1e-12)
    # associativity
    np.testing.assert_allclose(((A @ B) @ C).matrix, (A @ (B @ C)).matrix, atol=1e-12)
    # inverses
    np.testing.assert_allclose((A @ A.inverse()).matrix, np.eye(4), atol=1e-12)
    np.testing.assert_allclose((A.inverse() @ A).matrix, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(A.inverse().apply(A.apply(points)), points, atol=1e-12)
    np.testing.assert_allclose(A.inverse().matrix, np.linalg.inv(A.matrix), atol=1e-12)
    np.testing.assert_allclose((A @ B).inverse().matrix, (B.inverse() @ A.inverse()).matrix, atol=1e-12)
    # the homogeneous matrix acts as the transform
    homogeneous = np.c_[points, np.ones(5)] @ A.matrix.T
    np.testing.assert_allclose(homogeneous[:, :3], A.apply(points), atol=1e-12)
    # identity
    identity = Transform.identity()
    np.testing.assert_allclose((identity @ A).matrix, A.matrix, atol=0)
    np.testing.assert_allclose(identity.apply(points), points, atol=0)


def test_transform_apply_keeps_batch_shape():
    rng = np.random.default_rng(1)
    T = random_transform(rng)
    points = rng.normal(size=(2, 4, 3))
    out = T.apply(points)
    assert out.shape == (2, 4, 3)
    np.testing.assert_allclose(out[1, 2], T.rotation @ points[1, 2] + T.translation, atol=1e-12)


def test_transform_round_trips_through_matrix_and_rvec_tvec():
    rng = np.random.default_rng(2)
    T = random_transform(rng)
    np.testing.assert_allclose(Transform.from_matrix(T.matrix).matrix, T.matrix, atol=0)
    back = Transform.from_rvec_tvec(T.rvec.reshape(3, 1), T.translation.reshape(3, 1))
    np.testing.assert_allclose(back.matrix, T.matrix, atol=1e-12)


def test_transform_is_read_only():
    T = Transform(np.eye(3), np.zeros(3))
    with pytest.raises(ValueError):
        T.rotation[0, 0] = 2.0
    with pytest.raises(ValueError):
        T.translation[0] = 2.0


def test_transform_from_matrix_rejects_wrong_shape():
    with pytest.raises(ValueError, match=r"pose: expected a 4x4 homogeneous matrix, got shape \(3, 4\)"):
        Transform.from_matrix(np.eye(4)[:3], "pose")


def test_transform_from_matrix_rejects_a_bad_last_row():
    T = np.eye(4)
    T[3, 0] = 0.5
    with pytest.raises(ValueError, match=r"pose: last row must be \(0, 0, 0, 1\)"):
        Transform.from_matrix(T, "pose")


def test_transform_from_matrix_rejects_a_non_rotation():
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match="pose rotation is not a rotation matrix: determinant"):
        Transform.from_matrix(T, "pose")
    T = np.eye(4)
    T[:3, :3] *= 2.0
    with pytest.raises(ValueError, match="pose rotation is not a rotation matrix"):
        Transform.from_matrix(T, "pose")


def test_transform_from_matrix_rejects_non_finite_translation():
    T = np.eye(4)
    T[1, 3] = np.nan
    with pytest.raises(ValueError, match="pose translation: non-finite value"):
        Transform.from_matrix(T, "pose")


def test_transform_constructor_names_what_is_wrong():
    with pytest.raises(ValueError, match="Transform.rotation is not a rotation matrix"):
        Transform(np.diag([1.0, -1.0, 1.0]), np.zeros(3))
    with pytest.raises(ValueError, match=r"Transform.translation: expected shape \(3,\), got shape \(2,\)"):
        Transform(np.eye(3), np.zeros(2))
    with pytest.raises(ValueError, match="Transform.translation: non-finite value"):
        Transform(np.eye(3), np.array([0.0, np.inf, 0.0]))


def test_rotation_about_matches_scipy_and_rejects_unknown_axes():
    for axis in "xyz":
        np.testing.assert_allclose(rotation_about(axis, 0.7),
                                   Rotation.from_euler(axis, 0.7).as_matrix(), atol=1e-15)
    with pytest.raises(ValueError, match="axis must be 'x', 'y' or 'z'"):
        rotation_about("w", 0.1)


# Exponential and logarithm against scipy

ANGLES = [0.0, 1e-12, 1e-9, 1e-7, 1e-5, 1e-3, 0.1, 1.0, 2.0, 2.7, 3.0,
          np.pi - 1e-3, np.pi - 1e-5, np.pi - 1e-6, np.pi - 1e-8, np.pi]


@pytest.mark.parametrize("angle", ANGLES)
def test_rotation_from_rotvec_matches_scipy(angle):
    rng = np.random.default_rng(3)
    rotvecs = random_unit_vectors(rng, 50) * angle
    np.testing.assert_allclose(rotation_from_rotvec(rotvecs),
                               Rotation.from_rotvec(rotvecs).as_matrix(), rtol=0, atol=1e-14)


def test_rotation_from_rotvec_at_zero_is_the_identity():
    np.testing.assert_array_equal(rotation_from_rotvec(np.zeros(3)), np.eye(3))
    assert rotation_from_rotvec(np.zeros((2, 5, 3))).shape == (2, 5, 3, 3)


@settings(max_examples=30, deadline=None)
@given(seed=SEEDS)
def test_rotation_from_rotvec_matches_scipy_on_random_rotations(seed):
    rng = np.random.default_rng(seed)
    # scipy takes random_state through a decorator: its signature shows only rng
    rotvecs = Rotation.random(20, random_state=rng).as_rotvec()  # pyright: ignore[reportCallIssue]
    np.testing.assert_allclose(rotation_from_rotvec(rotvecs),
                               Rotation.from_rotvec(rotvecs).as_matrix(), rtol=0, atol=1e-14)


@settings(max_examples=30, deadline=None)
@given(seed=SEEDS)
def test_rotvec_from_rotation_matches_scipy_on_random_rotations(seed):
    rng = np.random.default_rng(seed)
    R = random_rotations(rng, 20)
    got = rotvec_from_rotation(R)
    expected = Rotation.from_matrix(R).as_rotvec()
    for g, e in zip(got, expected):
        assert same_rotation_vector(g, e, atol=1e-12), (g, e)


@pytest.mark.parametrize("angle", ANGLES)
def test_rotvec_from_rotation_matches_scipy_at_small_and_half_turn_angles(angle):
    """Angles 0, ~1e-7 and up to (and at) a half turn: same rotation vector as scipy, to round-off.

    Near pi the angle is still well conditioned (the axis comes from the symmetric part), so
    nothing larger than round-off is allowed."""
    rng = np.random.default_rng(4)
    rotvecs = random_unit_vectors(rng, 30) * angle
    R = Rotation.from_rotvec(rotvecs).as_matrix()
    got = rotvec_from_rotation(R)
    expected = Rotation.from_matrix(R).as_rotvec()
    for g, e in zip(got, expected):
        assert same_rotation_vector(g, e, atol=1e-9), (angle, g, e)
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), angle, rtol=0, atol=1e-9)


@pytest.mark.parametrize("R, axis", [(np.diag([1.0, -1.0, -1.0]), 0), (np.diag([-1.0, 1.0, -1.0]), 1),
                                     (np.diag([-1.0, -1.0, 1.0]), 2)])
def test_rotvec_from_rotation_of_an_exact_half_turn_has_magnitude_pi(R, axis):
    got = rotvec_from_rotation(R)
    expected = np.zeros(3)
    expected[axis] = np.pi
    assert same_rotation_vector(got, expected, atol=1e-12), got


def test_rotvec_from_rotation_of_the_identity_is_exactly_zero():
    np.testing.assert_array_equal(rotvec_from_rotation(np.eye(3)), np.zeros(3))


def test_rotvec_from_rotation_is_batched():
    rng = np.random.default_rng(5)
    R = random_rotations(rng, 12).reshape(3, 4, 3, 3)
    got = rotvec_from_rotation(R)
    assert got.shape == (3, 4, 3)
    np.testing.assert_allclose(got[2, 1], rotvec_from_rotation(R[2, 1]), atol=0)


@settings(max_examples=30, deadline=None)
@given(seed=SEEDS, scale=st.sampled_from([1e-9, 1e-6, 1e-3, 1.0, 3.0, np.pi - 1e-4]))
def test_so3_log_round_trips_with_the_exponential(seed, scale):
    rng = np.random.default_rng(seed)
    phi = random_unit_vectors(rng, 1)[0] * scale * rng.uniform(0.5, 1.0)
    R = rotation_from_rotvec(phi)
    back = log_numpy(R)
    np.testing.assert_allclose(back, phi, rtol=0, atol=1e-11)
    np.testing.assert_allclose(rotation_from_rotvec(back), R, rtol=0, atol=1e-14)


# Right Jacobian inverse


def log_scipy(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


@pytest.mark.parametrize("magnitude", [0.0, 1e-9, 1e-5, 1e-4, 1.0001e-4, 1e-2, 0.5, 1.5, 2.5, 3.0])
def test_so3_right_jacobian_inverse_matches_finite_differences(magnitude):
    """Log(Exp(phi) Exp(d)) ~ phi + Jr^-1(phi) d: central differences of the left side in d."""
    rng = np.random.default_rng(6)
    for axis in random_unit_vectors(rng, 5):
        phi = axis * magnitude
        R = Rotation.from_rotvec(phi).as_matrix()
        h = 1e-6
        numeric = np.empty((3, 3))
        for j in range(3):
            d = np.zeros(3)
            d[j] = h
            plus = log_scipy(R @ Rotation.from_rotvec(d).as_matrix())
            minus = log_scipy(R @ Rotation.from_rotvec(-d).as_matrix())
            numeric[:, j] = (plus - minus) / (2 * h)
        np.testing.assert_allclose(jr_inv_numpy(phi), numeric, rtol=0, atol=1e-7)


def test_so3_right_jacobian_inverse_first_order_step():
    rng = np.random.default_rng(7)
    phi = np.array([0.4, -1.1, 0.7])
    d = 1e-5 * random_unit_vectors(rng, 1)[0]
    lhs = log_scipy(Rotation.from_rotvec(phi).as_matrix() @ Rotation.from_rotvec(d).as_matrix())
    rhs = phi + jr_inv_numpy(phi) @ d
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-9)


def test_so3_right_jacobian_inverse_is_the_inverse_of_the_right_jacobian():
    phi = np.array([0.9, 0.3, -0.8])
    theta = np.linalg.norm(phi)
    K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    Jr = np.eye(3) - (1 - np.cos(theta)) / theta**2 * K + (theta - np.sin(theta)) / theta**3 * K @ K
    np.testing.assert_allclose(jr_inv_numpy(phi) @ Jr, np.eye(3), atol=1e-13)


def test_so3_right_jacobian_inverse_at_zero_is_the_identity():
    np.testing.assert_array_equal(jr_inv_numpy(np.zeros(3)), np.eye(3))


# Quaternions


@settings(max_examples=30, deadline=None)
@given(seed=SEEDS)
def test_rotation_from_quaternion_matches_scipy_in_both_orders(seed):
    rng = np.random.default_rng(seed)
    # scipy takes random_state through a decorator: its signature shows only rng
    rotations = Rotation.random(10, random_state=rng)  # pyright: ignore[reportCallIssue]
    xyzw = rotations.as_quat()
    wxyz = np.roll(xyzw, 1, axis=-1)
    expected = rotations.as_matrix()
    np.testing.assert_allclose(rotation_from_quaternion(wxyz), expected, atol=1e-14)
    np.testing.assert_allclose(rotation_from_quaternion(wxyz, scalar_first=True), expected, atol=1e-14)
    np.testing.assert_allclose(rotation_from_quaternion(xyzw, scalar_first=False), expected, atol=1e-14)
    # q and -q are the same rotation
    np.testing.assert_allclose(rotation_from_quaternion(-wxyz), expected, atol=1e-14)


def test_rotation_from_quaternion_normalises_within_tolerance():
    q = np.array([1.0, 0.0, 0.0, 0.0]) * (1 + 5e-4)
    np.testing.assert_allclose(rotation_from_quaternion(q), np.eye(3), atol=1e-15)
    q = Rotation.from_rotvec([0.2, 0.3, 0.1]).as_quat(scalar_first=True) * 0.9995
    np.testing.assert_allclose(rotation_from_quaternion(q),
                               Rotation.from_rotvec([0.2, 0.3, 0.1]).as_matrix(), atol=1e-14)


def test_rotation_from_quaternion_rejects_a_non_unit_quaternion():
    with pytest.raises(ValueError, match=r"quaternion: not a unit quaternion at index \(0,\): norm 2"):
        rotation_from_quaternion([2.0, 0.0, 0.0, 0.0])
    batch = np.tile([1.0, 0.0, 0.0, 0.0], (3, 4, 1))
    batch[1, 2] = [0.5, 0.5, 0.5, 0.0]
    with pytest.raises(ValueError, match=r"stylus: not a unit quaternion at index \(1, 2\): norm 0.866"):
        rotation_from_quaternion(batch, name="stylus")


def test_rotation_from_quaternion_rejects_bad_shape_and_non_finite():
    with pytest.raises(ValueError, match=r"quaternion: expected shape \(\.\.\., 4\), got \(3,\)"):
        rotation_from_quaternion([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="quaternion: non-finite entries"):
        rotation_from_quaternion([np.nan, 0.0, 0.0, 1.0])


# CasADi


def test_casadi_so3_log_gradient_at_the_identity_is_finite():
    import casadi as ca

    ops = casadi_ops()
    d = ca.SX.sym("d", 3)
    # Exp(d) written out on CasADi scalars; at d = 0 the Jacobian of Log(R0 Exp(d)) with respect
    # to d is Jr^-1(Log R0): finite, and the identity for R0 = I.
    theta2 = ca.dot(d, d)
    K = ca.skew(d)
    a = ca.if_else(theta2 > 1e-12, ca.sin(ca.sqrt(theta2)) / ca.sqrt(theta2 + 1e-300), 1 - theta2 / 6)
    b = ca.if_else(theta2 > 1e-12, (1 - ca.cos(ca.sqrt(theta2))) / (theta2 + 1e-300), 0.5 - theta2 / 24)
    exp_d = ca.SX.eye(3) + a * K + b * ca.mtimes(K, K)
    # also in the half-turn branch (cos(theta) < -0.9), where Jr^-1 stays finite
    for phi0 in ([0.0, 0.0, 0.0], [1e-9, -2e-9, 0.5e-9], [0.3, -0.2, 0.1], [0.3, 2.9, 0.1],
                 [0.0, np.pi - 1e-3, 0.0]):
        R = ca.mtimes(ca.DM(rotation_from_rotvec(np.array(phi0))), exp_d)
        columns = casadi_columns(R)
        log = ca.vertcat(*so3_log(ops, columns))
        jac = ca.Function("log_jacobian", [d], [ca.jacobian(log, d)])
        J = np.array(jac([0.0, 0.0, 0.0]))
        assert np.all(np.isfinite(J)), J
        np.testing.assert_allclose(J, jr_inv_numpy(np.array(phi0)), atol=1e-8)

    # The gradient of a scalar of the log with respect to the matrix entries, at R = I.
    M = ca.SX.sym("M", 3, 3)
    cols = casadi_columns(M)
    out = ca.vertcat(*so3_log(ops, cols))
    grad = ca.Function("log_gradient", [M], [ca.jacobian(out, ca.vec(M))])
    G = np.array(grad(np.eye(3)))
    assert np.all(np.isfinite(G)), G
    # d phi / d R at the identity is vee of the antisymmetric part: phi_x = (R21 - R12) / 2 ...
    expected = np.zeros((3, 9))
    index = lambda i, j: i + 3 * j  # noqa: E731 - column-major vec
    expected[0, index(2, 1)], expected[0, index(1, 2)] = 0.5, -0.5
    expected[1, index(0, 2)], expected[1, index(2, 0)] = 0.5, -0.5
    expected[2, index(1, 0)], expected[2, index(0, 1)] = 0.5, -0.5
    np.testing.assert_allclose(G, expected, atol=1e-12)


@pytest.mark.parametrize("R", [np.diag([1.0, -1.0, -1.0]), Rotation.from_rotvec([0, np.pi - 1e-7, 0]).as_matrix()],
                         ids=["half-turn", "near-half-turn"])
def test_casadi_so3_log_derivative_is_finite_at_a_half_turn(R):
    import casadi as ca

    M = ca.SX.sym("M", 3, 3)
    cols = casadi_columns(M)
    out = ca.vertcat(*so3_log(casadi_ops(), cols))
    value, J = (np.array(x) for x in ca.Function("log_at_pi", [M], [out, ca.jacobian(out, ca.vec(M))])(R))
    assert np.all(np.isfinite(J)), J
    np.testing.assert_allclose(np.linalg.norm(value), np.linalg.norm(Rotation.from_matrix(R).as_rotvec()), atol=1e-12)


def test_casadi_so3_log_matches_numpy_at_half_turn_and_random_rotations():
    import casadi as ca

    ops = casadi_ops()
    M = ca.SX.sym("M", 3, 3)
    cols = casadi_columns(M)
    f = ca.Function("log", [M], [ca.vertcat(*so3_log(ops, cols))])
    rng = np.random.default_rng(8)
    for R in list(random_rotations(rng, 10)) + [np.diag([1.0, -1.0, -1.0]),
                                                 Rotation.from_rotvec([0, 0, 3.0]).as_matrix()]:
        np.testing.assert_allclose(np.array(f(R)).ravel(), rotvec_from_rotation(R), rtol=0, atol=1e-14)


def test_the_upright_pelvis_facing_a_direction_and_its_heading():
    from graphpose.model.kinematics import default_pelvis, pelvis_facing, pelvis_heading

    np.testing.assert_array_equal(default_pelvis().rotation, [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(default_pelvis().translation, [0.0, 0.0, 0.55])
    for heading in (0.3, -2.0, 3.0):
        T = pelvis_facing([1.0, 2.0, 0.5], [np.cos(heading), np.sin(heading), 0.0])
        np.testing.assert_allclose(T.rotation.T @ T.rotation, np.eye(3), atol=1e-15)
        assert np.linalg.det(T.rotation) == pytest.approx(1.0)
        np.testing.assert_array_equal(T.rotation[:, 1], [0.0, 0.0, 1.0])        # y up
        assert pelvis_heading(T) == pytest.approx(heading)
