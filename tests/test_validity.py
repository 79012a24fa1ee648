"""Posture validity v_p (graphpose.model.validity): the shipped network is DART's net-larm, it gives the
outputs recorded with it, our right-arm angles reach it through the right mirror and Euler
convention, and the joint box catches what it cannot see."""

from __future__ import annotations

import hashlib
import json
import struct
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from graphpose.model.geometry import Transform
from graphpose.model.joints import JOINTS, LOWER, N_JOINTS, UPPER, sample_uniform, within_limits
from graphpose.model.kinematics import LANDMARKS, BodyModel, forward_kinematics
from graphpose.model.validity import (
    TWIST_RANGE,
    PostureValidity,
    dart_angles_from_rotation,
    dart_left_arm_angles,
    dart_rotation,
    features_from_dart_angles,
    humerus_rotation,
    left_arm_rotation,
)

DATA = resources.files("graphpose") / "data" / "jiang2018"
META = json.loads((DATA / "larm_mlp.json").read_text(encoding="utf-8"))
NET = PostureValidity.from_package()
GENERAL = BodyModel(T_world_pelvis=Transform(Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix(),
                                             np.array([0.4, -0.3, 0.6])))


def posture(q4=0.0, q5=0.0, q6=0.0, q7=0.0, **others) -> np.ndarray:
    """A posture from shoulder/elbow angles in degrees (the rest zero unless given, degrees)."""
    q = np.zeros(N_JOINTS)
    q[3:7] = np.deg2rad([q4, q5, q6, q7])
    for name, value in others.items():
        q[[j.name for j in JOINTS].index(name)] = np.deg2rad(value)
    return q


def dart_deg(qz, qx, qy, qe) -> np.ndarray:
    return np.deg2rad([qz, qx, qy, qe])


def in_box(rng, n):
    return sample_uniform(rng, n)


def around_circle(rng, n):
    """Postures with every angle anywhere on the circle, windings included."""
    return rng.uniform(-3 * np.pi, 3 * np.pi, size=(n, N_JOINTS))


# The data: shipped, identical to DART's bytes, loaded from the package.


def parse_tiny_dnn(blob: bytes) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (W, b) of a tiny-dnn sequential network saved as cereal binary (larm_mlp.json)."""
    pos = 0

    def take(fmt):
        nonlocal pos
        values = struct.unpack_from("<" + fmt, blob, pos)
        pos += struct.calcsize("<" + fmt)
        return values

    def string():
        nonlocal pos
        (n,) = take("Q")
        pos += n
        return blob[pos - n:pos].decode("ascii")

    (n_layers,) = take("Q")
    headers = []
    for _ in range(n_layers):
        kind = string()
        headers.append((kind, take("QQB") if kind == "fully_connected" else take("QQQ")))
    layers = []
    for kind, shape in headers:
        assert string() == kind
        if kind == "fully_connected":
            n_in, n_out, has_bias = shape
            (count,) = take("Q")
            W = np.array(take(f"{count}f"), dtype=np.float32).reshape(n_in, n_out)
            (count,) = take("Q") if has_bias else (0,)
            layers.append((W, np.array(take(f"{count}f"), dtype=np.float32)))
    assert pos == len(blob), "trailing bytes"
    assert [k for k, _ in headers] == ["fully_connected", "tanh"] * 3 + ["fully_connected", "sigmoid"]
    return layers


def test_shipped_files_are_the_recorded_ones():
    for name, key in (("net-larm", "original_sha256"), ("larm_mlp.npz", "converted_sha256")):
        assert hashlib.sha256((DATA / name).read_bytes()).hexdigest() == META["files"][key], name
    assert "BSD 2-Clause" in (DATA / "SOURCES.md").read_text(encoding="utf-8")
    # the network is the package's own copy, not a file elsewhere on the machine
    assert Path(NET.source).resolve() == Path(str(DATA / "larm_mlp.npz")).resolve()


def test_npz_holds_the_numbers_of_dart_net_larm():
    original = parse_tiny_dnn((DATA / "net-larm").read_bytes())
    assert len(original) == len(NET.weights) == 4
    for (W, b), W_npz, b_npz in zip(original, NET.weights, NET.biases):
        np.testing.assert_array_equal(W, W_npz)
        np.testing.assert_array_equal(b, b_npz)


# The network reproduces the outputs recorded with the conversion (DART left-arm angles, deg).

SANITY = {
    "hanging_elbow_10deg": (0, 0, 0, 10),
    "hanging_elbow_30deg": (0, 0, 0, 30),
    "hanging_elbow_90deg": (0, 0, 0, 90),
    "elbow_175deg": (0, 0, 0, 175),
    "shoulder_extension_90deg(qx=+90)": (0, 90, 0, 10),
    "flexion_90(qx=-90)": (0, -90, 0, 10),
    "abduction_90(qz=-90)": (-90, 0, 0, 10),
    "adduction_30(qz=+30)": (30, 0, 0, 10),
    "internal_rot_-120_elbow90": (0, 0, -120, 90),
    "external_rot_+60_elbow90": (0, 0, 60, 90),
    "abduction_170_no_rotation": (-170, 0, 0, 10),
    "abduction_170_with_ext_rot_60": (-170, 0, 60, 10),
}
"""Unless the name says otherwise the elbow is at 10 deg, as in the first check (the recorded
values are the same to 3 decimals with the elbow straight)."""


def test_sanity_checks_recorded_with_the_weights():
    recorded = META["sanity_check_this_conversion"]
    assert set(recorded) == set(SANITY) | {"uniform_training_box_fraction_valid"}
    for name, angles in SANITY.items():
        assert NET.of_dart_angles(dart_deg(*angles)) == pytest.approx(recorded[name], abs=5e-4 + 1e-12), name


def test_fraction_valid_over_the_training_box(rng):
    n = 200_000
    angles = np.stack([rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n),
                       rng.uniform(*TWIST_RANGE, n), rng.uniform(0, np.pi, n)], axis=-1)
    fraction = np.mean(NET.of_dart_angles(angles) > 0.5)
    # binomial standard deviation 0.0009; the record has 3 decimals
    recorded = META["sanity_check_this_conversion"]["uniform_training_box_fraction_valid"]
    assert fraction == pytest.approx(recorded, abs=0.004)


def test_sanity_checks_through_our_right_arm_angles():
    """The same anatomical postures named in our joints (abduction = +q4, flexion = +q5, internal
    rotation = +q6, elbow flexion = +q7) give the recorded values. The checks at external
    rotation 60 and internal rotation 120 sit exactly on the seams between DART's two Euler
    representations, where v_p blends both (graphpose.model.validity), and are left out."""
    recorded = META["sanity_check_this_conversion"]
    ours = {
        "hanging_elbow_10deg": posture(q7=10),
        "hanging_elbow_90deg": posture(q7=90),
        "elbow_175deg": posture(q7=175),
        "shoulder_extension_90deg(qx=+90)": posture(q5=-90, q7=10),
        "flexion_90(qx=-90)": posture(q5=90, q7=10),
        "abduction_90(qz=-90)": posture(q4=90, q7=10),
        "adduction_30(qz=+30)": posture(q4=-30, q7=10),
        "abduction_170_no_rotation": posture(q4=170, q7=10),
    }
    for name, q in ours.items():
        assert NET(q) == pytest.approx(recorded[name], abs=5e-4 + 1e-12), name


# Anatomy: what is valid and what is not.

POSSIBLE = {
    "zero posture (arm hanging, elbow straight)": posture(),
    "holding a stylus: abducted 20, flexed 40, internal rotation 30, elbow 90": posture(20, 40, 30, 90),
    "reaching forward: flexed 80, elbow 60": posture(0, 80, 20, 60),
    "arm overhead: flexion 180": posture(0, 180),
    "throwing: abducted 90, external rotation 90, elbow 90": posture(90, 0, -90, 90),
    "hand across the chest: adducted 30 at flexion 90": posture(-30, 90),
}

IMPOSSIBLE_IN_BOX = {
    # the arm would pass through the trunk (the JSON's adduction check, on the right side)
    "hanging arm adducted 30": posture(-30, 0, 0, 0),
    "hanging arm adducted 30, elbow 90": posture(-30, 0, 0, 90),
    # full elevation needs external rotation of the humerus (the JSON's abduction 170 check)
    "abducted 170 without external rotation": posture(170, 0, 0, 10),
    # horizontal extension well beyond the usual ~45 deg: the arm swung far behind the frontal plane
    "abducted 90, swung back 60": posture(90, -60, 0, 0),
    "abducted 90, swung back 60, elbow 90": posture(90, -60, 0, 90),
}

IMPOSSIBLE_OUTSIDE_BOX = {
    "arm raised far behind the back (extension 90) with full internal rotation, elbow 90": posture(0, -90, 70, 90),
    "extension 90 (the JSON's check)": posture(0, -90, 0, 10),
    "internal rotation 120 with the elbow at 90: forearm through the trunk": posture(0, 0, 120, 90),
    "hanging arm twisted 170 internally, elbow 90": posture(0, 0, 170, 90),
    "elbow flexed 175 with the arm hanging": posture(0, 0, 0, 175),
}


@pytest.mark.parametrize("name", POSSIBLE)
def test_possible_postures_are_valid(name):
    q = POSSIBLE[name]
    assert NET(q) > 0.5 and NET.is_valid(q), f"{name}: v_p = {NET(q):.3f}"


@pytest.mark.parametrize("name", IMPOSSIBLE_IN_BOX)
def test_the_network_rejects_impossible_postures_the_box_admits(name):
    q = IMPOSSIBLE_IN_BOX[name]
    assert within_limits(q)
    assert NET(q) < 0.5 and not NET.is_valid(q), f"{name}: v_p = {NET(q):.3f}"


@pytest.mark.parametrize("name", IMPOSSIBLE_OUTSIDE_BOX)
def test_the_network_rejects_impossible_postures_outside_the_box(name):
    q = IMPOSSIBLE_OUTSIDE_BOX[name]
    assert NET(q) < 0.5 and not NET.is_valid(q), f"{name}: v_p = {NET(q):.3f}"


def test_blind_spots_are_caught_by_the_box():
    # cos(qe): hyperextension looks like flexion to the network
    for q in (posture(q7=-30), posture(0, 90, 0, -30)):
        flexed = q.copy()
        flexed[6] = -q[6]
        assert NET(q) == pytest.approx(NET(flexed), abs=1e-12) and NET(q) > 0.5
        assert not NET.is_valid(q) and NET.is_valid(flexed)
    # a full turn of any joint is the same rotation to the network
    stylus = posture(20, 40, 30, 90)
    for j in (3, 4, 5, 6):
        wound = stylus.copy()
        wound[j] += 2 * np.pi
        assert NET(wound) == pytest.approx(NET(stylus), abs=1e-9) and not NET.is_valid(wound)
    # twist beyond the box that the network accepts: at 90 deg abduction, external rotation 120
    # (forearm past vertical, behind the head); with a straight elbow, where its labels ignore
    # the twist, internal rotation 90
    for q in (posture(90, 0, -120, 90), posture(0, 0, 90, 0)):
        assert NET(q) > 0.5 and not within_limits(q) and not NET.is_valid(q)
    # the wrist and forearm are invisible to the network: only the box limits them
    beyond = posture(20, 40, 30, 90, wrist_flexion=120.0)
    assert NET(beyond) == pytest.approx(NET(stylus), abs=1e-12) and not NET.is_valid(beyond)


# The map from our angles to DART's.


def thorax_and_humerus(kin) -> tuple[np.ndarray, np.ndarray]:
    """R_world_thorax and R_world_humerus from the chain's joint axes: q4 turns about
    sign * thorax x and q3 about sign * thorax y; q6 about sign * humerus y, q7 about sign * humerus z."""
    axis = lambda i: JOINTS[i].sign * kin.joint_axes[..., i, :]  # noqa: E731
    frames = []
    for x, y in ((axis(3), axis(2)), (np.cross(axis(5), axis(6)), axis(5))):
        frames.append(np.stack([x, y, np.cross(x, y)], axis=-1))
    return frames[0], frames[1]


def test_humerus_rotation_is_the_chains(rng):
    q = around_circle(rng, 500)
    kin = forward_kinematics(GENERAL, q)
    R_world_thorax, R_world_humerus = thorax_and_humerus(kin)
    expected = np.swapaxes(R_world_thorax, -1, -2) @ R_world_humerus
    np.testing.assert_allclose(humerus_rotation(q), expected, atol=1e-12)
    # and the documented formula Rx(-q4) Rz(q5) Ry(q6), via scipy (intrinsic X-Z-Y)
    reference = Rotation.from_euler("XZY", np.stack([-q[:, 3], q[:, 4], q[:, 5]], -1)).as_matrix()
    np.testing.assert_allclose(humerus_rotation(q), reference, atol=1e-12)


def test_mirrored_bones_have_dart_left_arm_directions(rng):
    """The right arm's bones from forward kinematics, mirrored through the sagittal plane and
    written in DART's axes (x: the left arm's medial side = our -z; y up; z posterior = our -x),
    point where the JSON's left-arm bone formulas put them at our DART angles."""
    q = around_circle(rng, 500)
    kin = forward_kinematics(GENERAL, q)
    R_world_thorax, _ = thorax_and_humerus(kin)
    points = np.swapaxes(R_world_thorax, -1, -2) @ np.swapaxes(kin.landmarks, -1, -2)  # (n, 3, 6), thorax axes
    shoulder, elbow, wrist = (points[..., LANDMARKS.index(name)] for name in ("RShoulder", "RElbow", "RWrist"))

    def to_dart_left(v):
        return np.stack([-v[..., 2], v[..., 1], -v[..., 0]], axis=-1)

    upper = to_dart_left((elbow - shoulder) / np.linalg.norm(elbow - shoulder, axis=-1, keepdims=True))
    fore = to_dart_left((wrist - elbow) / np.linalg.norm(wrist - elbow, axis=-1, keepdims=True))
    qz, qx, qy, qe = np.moveaxis(dart_left_arm_angles(q), -1, 0)
    expected_upper = np.stack([np.sin(qz) * np.cos(qx), -np.cos(qz) * np.cos(qx), np.sin(qx)], axis=-1)
    R_upper = Rotation.from_euler("ZXY", np.stack([qz, -qx, qy], -1)).as_matrix()
    expected_fore = R_upper @ Rotation.from_euler("X", qe[:, None]).as_matrix() @ np.array([0.0, -1.0, 0.0])
    np.testing.assert_allclose(upper, expected_upper, atol=1e-12)
    np.testing.assert_allclose(fore, expected_fore, atol=1e-12)


MIRRORED = [
    # (what, our right-arm q4, q5, q6, q7 in deg, DART left-arm qz, qx, qy, qe in deg, from its conventions)
    ("abduction 40", (40, 0, 0, 10), (-40, 0, 0, 10)),
    ("adduction 20", (-20, 0, 0, 10), (20, 0, 0, 10)),
    ("flexion 70, elbow 45", (0, 70, 0, 45), (0, -70, 0, 45)),
    ("extension 30", (0, -30, 0, 20), (0, 30, 0, 20)),
    ("internal rotation 50, elbow 90", (0, 0, 50, 90), (0, 0, -50, 90)),
    ("external rotation 40, elbow 90", (0, 0, -40, 90), (0, 0, 40, 90)),
    ("stylus work", (20, 40, 30, 90), (-20, -40, -30, 90)),
    ("overhead, internal rotation 20, elbow 120", (150, 10, 20, 120), (-150, -10, -20, 120)),
]


@pytest.mark.parametrize("what, ours, dart", MIRRORED, ids=[m[0] for m in MIRRORED])
def test_right_arm_and_its_mirrored_left_arm_agree(what, ours, dart):
    q = posture(*ours, torso_flexion=20.0, torso_axial_rotation=-15.0, forearm_pronation=40.0)
    np.testing.assert_allclose(dart_left_arm_angles(q), dart_deg(*dart), atol=1e-12)
    assert NET(q) == pytest.approx(NET.of_dart_angles(dart_deg(*dart)), abs=1e-12)


def test_v_p_is_a_function_of_the_humerus_orientation(rng):
    """(q4, q5, q6) and (q4 + pi, pi - q5, q6 + pi) are the same rotation: same v_p, although
    only one of them has DART's twist in the training range."""
    q = around_circle(rng, 2000)
    twin = q.copy()
    twin[:, 3] += np.pi
    twin[:, 4] = np.pi - q[:, 4]
    twin[:, 5] += np.pi
    np.testing.assert_allclose(humerus_rotation(twin), humerus_rotation(q), atol=1e-12)
    np.testing.assert_allclose(NET(twin), NET(q), atol=1e-9)


def test_v_p_is_continuous_across_the_branch_seam(rng):
    """At external rotation 60 deg the in-domain representation changes; without the blend v_p
    jumps there (the label flips for ~9 % of the box)."""
    q = in_box(rng, 20_000)
    q[:, 5] = np.deg2rad(-60.0)
    for side in (1e-7, -1e-7):
        moved = q.copy()
        moved[:, 5] += side
        np.testing.assert_allclose(NET.log_validity(moved), NET.log_validity(q), atol=1e-4)
    # and its slope is continuous where the blend starts and ends (q6 = -60 +- 10 deg)
    h = 1e-7  # one-sided slopes differ by h * (second derivative, which the smoothstep leaves discontinuous)
    for edge in (-50.0, -70.0):
        at = q[:2000].copy()
        at[:, 5] = np.deg2rad(edge)
        slopes = []
        for direction in (1.0, -1.0):
            moved = at.copy()
            moved[:, 5] += direction * h
            slopes.append(direction * (NET.log_validity(moved) - NET.log_validity(at)) / h)
        np.testing.assert_allclose(slopes[0], slopes[1], atol=1e-3)
    # outside the blend the value is the network's at the in-domain angles
    far = in_box(rng, 2000)
    far[:, 5] = rng.uniform(np.deg2rad(-45.0), np.deg2rad(70.0), len(far))
    np.testing.assert_allclose(NET(far), NET.of_dart_angles(dart_left_arm_angles(far)), atol=1e-14)


def test_euler_extraction_round_trips(rng):
    n = 5000
    angles = np.stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n),
                       rng.uniform(*TWIST_RANGE, n)], axis=-1)
    R = dart_rotation(angles)
    np.testing.assert_allclose(R, Rotation.from_euler("ZXY", angles * [1, -1, 1]).as_matrix(), atol=1e-12)
    back = dart_angles_from_rotation(R)
    assert np.all((back[:, 2] >= TWIST_RANGE[0]) & (back[:, 2] < TWIST_RANGE[1]))
    difference = (back - angles + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(difference, 0.0, atol=1e-9)
    # the other representation of each rotation comes back as the one in the training range
    other = angles + [np.pi, 0.0, np.pi]
    other[:, 1] = np.pi - angles[:, 1]
    np.testing.assert_allclose(dart_rotation(dart_angles_from_rotation(dart_rotation(other))), R, atol=1e-12)


def test_euler_extraction_at_and_near_the_singularity():
    qz, qy = np.meshgrid(np.linspace(-3, 3, 7), np.linspace(-2, 1, 5))
    for qx in (np.pi / 2, -np.pi / 2, np.pi / 2 + 1e-10, -np.pi / 2 + 3e-7):
        angles = np.stack([qz, np.full_like(qz, qx), qy], axis=-1)
        # scipy builds the matrix from a quaternion: the entries that vanish carry rounding noise
        for R in (dart_rotation(angles), Rotation.from_euler("ZXY", angles.reshape(-1, 3) * [1, -1, 1]).as_matrix()):
            back = dart_angles_from_rotation(R)
            assert np.all(np.isfinite(back))
            np.testing.assert_allclose(dart_rotation(back), R, atol=1e-8)
            assert np.all((back[..., 2] >= TWIST_RANGE[0]) & (back[..., 2] < TWIST_RANGE[1]))
    # exactly singular: arm horizontal forward (qx = -90 deg), only qz + qy = phi is defined
    phi = 1.1
    R = np.array([[np.cos(phi), 0.0, np.sin(phi)], [np.sin(phi), 0.0, -np.cos(phi)], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(dart_rotation(dart_angles_from_rotation(R)), R, atol=1e-12)


def test_closed_form_equals_extraction_from_the_rotation(rng):
    q = around_circle(rng, 3000)
    angles = dart_left_arm_angles(q)
    np.testing.assert_allclose(dart_rotation(angles[:, :3]), left_arm_rotation(q), atol=1e-12)
    extracted = dart_angles_from_rotation(left_arm_rotation(q))
    np.testing.assert_allclose(features_from_dart_angles(np.concatenate([extracted, angles[:, 3:]], -1)),
                               NET.features(q), atol=1e-9)
    np.testing.assert_allclose(features_from_dart_angles(angles), NET.features(q), atol=1e-12)


def test_extraction_rejects_non_rotations():
    with pytest.raises(ValueError, match="rotation"):
        dart_angles_from_rotation(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="rotation"):
        dart_angles_from_rotation(2 * np.eye(3))
    with pytest.raises(ValueError, match="shape"):
        dart_angles_from_rotation(np.eye(2))


# Evaluation: shapes, log, dtypes, CasADi.


def test_batch_shapes_and_agreement_with_one_posture_at_a_time(rng):
    q = in_box(rng, (3, 4))
    assert NET(q).shape == (3, 4) and NET.is_valid(q).shape == (3, 4) and NET.log_validity(q).shape == (3, 4)
    assert NET(q[0, 0]).shape == () and NET(np.zeros((0, N_JOINTS))).shape == (0,)
    many = in_box(rng, 5000)  # more rows than one evaluation block
    batch = NET(many)
    for i in rng.choice(len(many), 20, replace=False):
        assert batch[i] == pytest.approx(float(NET(many[i])), abs=1e-14)
    assert np.all((batch > 0) & (batch < 1))


def test_bad_postures_are_refused():
    with pytest.raises(ValueError, match="shape"):
        NET(np.zeros(7))
    q = np.zeros(N_JOINTS)
    q[5] = np.nan
    with pytest.raises(ValueError, match="shoulder_rotation"):
        NET.is_valid(q)


def test_log_validity_is_the_log_without_underflow(rng):
    q = around_circle(rng, 5000)
    v, log_v = NET(q), NET.log_validity(q)
    np.testing.assert_allclose(np.exp(log_v), v, rtol=1e-12)
    assert np.all(np.isfinite(log_v)) and np.all(-log_v <= NET.logit_bound)
    assert np.min(log_v) < -10  # the range is exercised
    assert NET.logit_bound == pytest.approx(67.51, abs=0.01)


def test_float32_evaluation_agrees(rng):
    q = in_box(rng, 3000)
    fast = NET.astype("float32")
    assert fast.weights[0].dtype == np.float32
    np.testing.assert_allclose(fast(q), NET(q), atol=2e-5)


def test_loading_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        PostureValidity.from_npz(tmp_path / "missing.npz")
    arrays: dict[str, Any] = ({f"W{k}": W for k, W in enumerate(NET.weights)}
                              | {f"b{k}": b for k, b in enumerate(NET.biases)})
    np.savez(tmp_path / "relu.npz", **arrays, activations=np.array(["relu", "tanh", "tanh", "sigmoid"]))
    with pytest.raises(ValueError, match="activations"):
        PostureValidity.from_npz(tmp_path / "relu.npz")
    activations = np.array(["tanh", "tanh", "tanh", "sigmoid"])
    np.savez(tmp_path / "short.npz", **{k: v for k, v in arrays.items() if k != "b2"}, activations=activations)
    with pytest.raises(ValueError, match="b2"):
        PostureValidity.from_npz(tmp_path / "short.npz")
    spoilt: dict[str, Any] = arrays | {"W1": NET.weights[1][:5]}
    np.savez(tmp_path / "shape.npz", **spoilt, activations=activations)
    with pytest.raises(ValueError, match="layer 1"):
        PostureValidity.from_npz(tmp_path / "shape.npz")
    with pytest.raises(ValueError, match="dtype"):
        NET.astype("float16")


def test_casadi_evaluation_equals_numpy(rng):
    import casadi as ca

    function = NET.casadi_function()
    q = np.concatenate([in_box(rng, 300), around_circle(rng, 300), [posture(0, 90, 0, 10), posture(90, 90, 30, 90)]])
    v, log_v = (np.asarray(out).ravel() for out in function.map(len(q))(q.T))
    np.testing.assert_allclose(v, NET(q), atol=1e-12)
    np.testing.assert_allclose(log_v, NET.log_validity(q), rtol=1e-10, atol=1e-12)
    # the gradient the smoothers get equals central differences of the numpy evaluation,
    # at the arm-horizontal singularity too (q5 = 90 deg)
    symbol = ca.SX.sym("q", N_JOINTS)
    gradient = ca.Function("g", [symbol], [ca.gradient(NET.casadi_expressions(symbol)[1], symbol)])
    step = 1e-6
    # and within the blend across the seam (q6 = -60 +- 10 deg)
    for qi in q[:20].tolist() + [posture(0, 90, 0, 10), posture(30, 90, 40, 80), posture(40, 30, -55, 90),
                                 posture(100, 20, -66, 60), posture(20, 60, -60, 120)]:
        qi = np.asarray(qi)
        numeric = [(NET.log_validity(qi + step * e) - NET.log_validity(qi - step * e)) / (2 * step)
                   for e in np.eye(N_JOINTS)]
        np.testing.assert_allclose(np.asarray(gradient(qi)).ravel(), numeric, atol=1e-6)


def test_is_valid_needs_both_the_network_and_the_box(rng):
    q = sample_uniform(rng, 20_000)
    q[: len(q) // 2] += rng.normal(0.0, 0.3, size=(len(q) // 2, N_JOINTS))  # half may leave the box
    expected = (NET(q) > 0.5) & np.all((q >= LOWER) & (q <= UPPER), axis=-1)
    np.testing.assert_array_equal(NET.is_valid(q), expected)
    assert 0 < expected.sum() < len(q)
