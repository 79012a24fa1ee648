"""OpenPose JSON: the real files (BODY_25 with 1 and 3 people, BODY_25B), errors, fuzzing, tracking."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graphpose.io.openpose import (
    FramePeople,
    frame_number,
    landmark_pixels,
    openpose_json_text,
    parse_openpose_json,
    read_openpose_folder,
    read_openpose_json,
    track_operator,
    write_openpose_json,
)
from graphpose.model.keypoints import BODY_25, BODY_25B, COCO_18

DATA = Path(__file__).parent / "data" / "openpose"
RAGA_1 = DATA / "raga_1person"
RAGA_3 = DATA / "raga_3people"
POSE2SIM = DATA / "pose2sim_balancing_body25b" / "cam01_json"
FIRST_RAGA = RAGA_1 / "video_000000000000_keypoints.json"
# The balancing participant's MidHip (mean of the TRC's RHip and LHip at frame 1, see SOURCES.md)
# projected into cam01: where a "chair" under them would be.
POSE2SIM_MIDHIP_PX = (410.3, 722.4)


# The real files.


def test_raga_1person_folder_matches_the_json():
    folder = read_openpose_folder(RAGA_1, "BODY_25", image_size=(1920, 1080))
    assert len(folder) == 125 and not folder.rejected and not folder.ignored
    np.testing.assert_array_equal(folder.frames, np.arange(125))
    assert folder.files[7] == "video_000000000007_keypoints.json"
    assert all(p.shape == (1, 25, 3) for p in folder.people)
    for k in (0, 63, 124):
        raw = json.loads((RAGA_1 / folder.files[k]).read_text())["people"][0]["pose_keypoints_2d"]
        np.testing.assert_array_equal(folder.people[k][0].ravel(), raw)
    # SOURCES.md: the right arm (2-4) is always detected, RAnkle (11) and 22-24 never.
    c = np.stack([p[0, :, 2] for p in folder.people])
    assert np.all(c[:, [2, 3, 4]] >= 0.3)
    assert np.all(c[:, [11, 22, 23, 24]] == 0)
    assert np.sum(c[:, 7] == 0) == 1  # LWrist missing in one frame


def test_raga_3people_and_pose2sim_people_counts():
    three = read_openpose_folder(RAGA_3, BODY_25, image_size=(768, 576))
    assert len(three) == 125 and set(three.people_counts) == {3}
    body25b = read_openpose_folder(POSE2SIM, BODY_25B, image_size=(1088, 1920))
    np.testing.assert_array_equal(body25b.frames, np.arange(100))  # cam01.0000.json ... cam01.0099.json
    assert np.bincount(body25b.people_counts).tolist() == [0, 0, 99, 1]


def test_read_openpose_json_one_file():
    frame = read_openpose_json(FIRST_RAGA, "BODY_25")
    assert frame.frame == 0 and frame.people.shape == (1, 25, 3)
    assert frame.people[0, 1].tolist() == [930.463, 412.515, 0.818249]  # Neck


def test_frame_numbers_from_file_names():
    assert frame_number("video_000000000042_keypoints.json") == 42
    assert frame_number("cam01.0099.json") == 99
    assert frame_number("/a/b3/take2_clip7_000000000005_keypoints.json") == 5
    with pytest.raises(ValueError, match=r"notes_keypoints.json: no frame number in the file name"):
        frame_number("notes_keypoints.json")
    with pytest.raises(ValueError, match="too large"):
        frame_number("v_" + "9" * 30 + "_keypoints.json")


def test_body25b_landmarks_are_taken_by_name():
    folder = read_openpose_folder(POSE2SIM, BODY_25B)
    person = folder.people[0][0]
    pixels, confidence = landmark_pixels(person, BODY_25B)
    np.testing.assert_array_equal(pixels[0], person[17, :2])  # Neck is keypoint 17 in BODY_25B
    np.testing.assert_array_equal(pixels[1], person[6, :2])  # RShoulder 6
    np.testing.assert_array_equal(pixels[3], person[10, :2])  # RWrist 10
    np.testing.assert_allclose(pixels[4], (person[11, :2] + person[12, :2]) / 2)  # MidHip = mean of the hips
    assert confidence[4] == min(person[11, 2], person[12, 2])


def test_derived_landmark_needs_all_its_sources():
    people = np.zeros((2, COCO_18.size, 3))
    people[:, 8] = (100.0, 200.0, 0.9)  # RHip
    people[0, 11] = (120.0, 210.0, 0.5)  # LHip in the first only
    pixels, confidence = landmark_pixels(people, COCO_18, ("MidHip", "Neck"))
    np.testing.assert_array_equal(pixels[0, 0], [110.0, 205.0])
    assert confidence[0, 0] == 0.5
    assert np.all(np.isnan(pixels[1, 0])) and confidence[1, 0] == 0.0
    assert np.all(np.isnan(pixels[:, 1])) and np.all(confidence[:, 1] == 0)  # Neck never found


# Tracking the operator.


def _neck_or_hip(people: np.ndarray) -> np.ndarray:
    pixels, _ = landmark_pixels(people, BODY_25, ("Neck", "MidHip"))
    return np.where(np.isnan(pixels[..., 0, :]), pixels[..., 1, :], pixels[..., 0, :])


def test_tracking_three_people_follows_each_without_jumps():
    folder = read_openpose_folder(RAGA_3, BODY_25)
    tracks = []
    for person in (0, 1):  # the two with a Neck; anchor on each in turn
        anchor = landmark_pixels(folder.people[0][person], BODY_25, ("MidHip",))[0][0]
        track = track_operator(folder.people, BODY_25, anchor)
        assert np.all(track.index >= 0) and not track.ambiguous.any()
        chosen = np.stack([folder.people[f][track.index[f]] for f in range(len(folder))])
        neck = landmark_pixels(chosen, BODY_25, ("Neck",))[0][:, 0]
        assert np.nanmax(np.linalg.norm(np.diff(neck, axis=0), axis=1)) < 10.0  # px per frame: one person
        tracks.append(track.index)
    assert np.all(tracks[0] != tracks[1])  # never the same person
    # OpenPose does not keep the order of people: the tracker does not rely on it.
    assert len(set(tracks[1].tolist())) > 1


def test_tracking_body25b_ignores_the_bystander():
    folder = read_openpose_folder(POSE2SIM, BODY_25B)
    track = track_operator(folder.people, BODY_25B, POSE2SIM_MIDHIP_PX)
    chosen = np.stack([folder.people[f][track.index[f]] for f in range(len(folder))])
    pixels, confidence = landmark_pixels(chosen, BODY_25B, ("RShoulder",))
    assert np.all(confidence[:, 0] > 0) and np.all(pixels[:, 0, 0] > 250)  # the bystander is at u < 120
    assert not track.ambiguous.any()


def test_tracking_says_which_frames_are_ambiguous():
    person = np.zeros((BODY_25.size, 3))
    person[[1, 8], :] = [[300.0, 100.0, 0.9], [300.0, 300.0, 0.9]]
    other = person.copy()
    other[:, 0] += 200.0
    left, right, twin = person.copy(), person.copy(), person.copy()
    left[:, 0] -= 5.0
    right[:, 0] += 6.0
    twin[:, 0] -= 10.0
    frames = [np.stack([person, other]), np.stack([other, person]), person[None], np.zeros((0, 25, 3)),
              np.stack([left, right])]
    track = track_operator(frames, BODY_25, (305.0, 300.0))
    assert track.index.tolist() == [0, 1, 0, -1, 0]
    assert track.ambiguous.tolist() == [False, False, False, False, True]
    # Equally close to the chair in the first frame: ambiguous.
    track = track_operator([np.stack([person, twin])], BODY_25, (295.0, 300.0))
    assert track.ambiguous.tolist() == [True]
    # Nothing to compare with (no MidHip, no Neck): the most confident, flagged.
    arms = np.zeros((2, BODY_25.size, 3))
    arms[:, 3] = [[10.0, 10.0, 0.2], [50.0, 50.0, 0.7]]
    track = track_operator([arms], BODY_25, (0.0, 0.0))
    assert track.index.tolist() == [1] and track.ambiguous.tolist() == [True]


def test_tracking_reanchors_on_the_chair_after_a_jump():
    operator = np.zeros((BODY_25.size, 3))
    operator[[1, 8], :] = [[300.0, 100.0, 0.9], [300.0, 300.0, 0.9]]
    bystander = operator.copy()
    bystander[:, 0] += 600.0
    # Frame 0: only the bystander is seen (taken: the only person). Frame 1: both; continuity keeps
    # the bystander. Frame 2: the bystander is 400 px away from where it was (more than the gate):
    # continuity is lost and the chair decides.
    far = bystander.copy()
    far[:, 1] += 400.0
    track = track_operator([bystander[None], np.stack([bystander, operator]), np.stack([far, operator])],
                           BODY_25, (300.0, 300.0))
    assert track.index.tolist() == [0, 0, 1]


# Writing.


def test_json_text_round_trip_is_exact(rng, tmp_path):
    people = np.zeros((3, 25, 3))
    people[..., :2] = rng.uniform(0, 1920, (3, 25, 2))
    people[..., 2] = rng.uniform(0, 1, (3, 25))
    people[1, 4] = 0.0  # undetected
    path = tmp_path / "video_000000000003_keypoints.json"
    write_openpose_json(path, people)
    back = read_openpose_json(path, BODY_25)
    assert back.frame == 3
    np.testing.assert_array_equal(back.people, people)
    document = json.loads(path.read_text())
    assert document["version"] == 1.3 and len(document["people"]) == 3
    assert document["people"][1]["pose_keypoints_2d"][12:15] == [0, 0, 0]  # as OpenPose writes it
    assert parse_openpose_json(openpose_json_text(np.zeros((0, 25, 3))), BODY_25).shape == (0, 25, 3)


# Errors: each names the file, the frame and the place.

VALID = FIRST_RAGA.read_bytes()
PERSON = json.loads(VALID)["people"][0]


def _doc(**person_changes) -> str:
    person = dict(PERSON, **person_changes)
    return json.dumps({"version": 1.3, "people": [PERSON, person]})


ERRORS = [
    ("truncated", VALID[:1000], r"line 1 column \d+: truncated JSON"),
    ("malformed", VALID.replace(b",", b";", 1), r"line 1 column 15: invalid JSON: Expecting ','"),
    ("empty", b"", r"empty file"),
    ("not utf-8", b'{"people": [\xff\xfe]}', r"not UTF-8 text"),
    ("deep", b"[" * 100000 + b"]" * 100000, r"nested too deeply"),
    ("huge int", b'{"people": [{"pose_keypoints_2d": [' + b"9" * 5000 + b"]}]}", r"invalid JSON"),
    ("array", b"[1, 2, 3]", r"expected a JSON object with a 'people' list, got list"),
    ("no people", b'{"version": 1.3}', r"no 'people' list"),
    ("person not object", b'{"people": [3]}', r"people\[0\] is int, expected an object"),
    ("no keypoints", b'{"people": [{"face_keypoints_2d": []}]}', r"people\[0\] has no 'pose_keypoints_2d' list"),
    ("coco count", _doc(pose_keypoints_2d=[0.5] * 54).encode(),
     r"people\[1\]\.pose_keypoints_2d has 54 numbers, expected 75 \(BODY_25: 25 keypoints x \(x, y, c\)\); "
     r"18 keypoints is COCO_18"),
    ("odd count", _doc(pose_keypoints_2d=[0.5] * 74).encode(), r"has 74 numbers, expected 75"),
    ("nan", _doc(pose_keypoints_2d=[float("nan")] + PERSON["pose_keypoints_2d"][1:]).encode(),
     r"people\[1\]\.pose_keypoints_2d\[0\] \(keypoint 0 Nose, x\) is nan, expected a finite number"),
    ("infinity",
     _doc(pose_keypoints_2d=PERSON["pose_keypoints_2d"][:4] + [1e999] + PERSON["pose_keypoints_2d"][5:]).encode(),
     r"pose_keypoints_2d\[4\] \(keypoint 1 Neck, y\) is inf"),
    ("string",
     _doc(pose_keypoints_2d=PERSON["pose_keypoints_2d"][:5] + ["0.8"] + PERSON["pose_keypoints_2d"][6:]).encode(),
     r"pose_keypoints_2d\[5\] \(keypoint 1 Neck, c\) is \"0.8\", expected a number"),
    ("null", _doc(pose_keypoints_2d=[None] + PERSON["pose_keypoints_2d"][1:]).encode(), r"\[0\] .* is null"),
    ("bool", _doc(pose_keypoints_2d=[True] + PERSON["pose_keypoints_2d"][1:]).encode(), r"\[0\] .* is true"),
    ("confidence",
     _doc(pose_keypoints_2d=PERSON["pose_keypoints_2d"][:5] + [1.5] + PERSON["pose_keypoints_2d"][6:]).encode(),
     r"people\[1\] keypoint 1 Neck: confidence 1.5 is outside \[0, 1\]"),
    ("huge pixel", _doc(pose_keypoints_2d=[1e300] + PERSON["pose_keypoints_2d"][1:]).encode(),
     r"people\[1\] keypoint 0 Nose: x = 1e\+300 px is far outside"),
]


@pytest.mark.parametrize("name, data, message", ERRORS, ids=[e[0] for e in ERRORS])
def test_errors_name_file_frame_and_place(tmp_path, name, data, message):
    path = tmp_path / "video_000000000012_keypoints.json"
    path.write_bytes(data)
    with pytest.raises(ValueError) as info:
        read_openpose_json(path, BODY_25)
    text = str(info.value)
    assert text.startswith(f"{path} (frame 12): "), text
    assert re.search(message, text), text


def test_pixel_far_outside_a_known_image(tmp_path):
    path = tmp_path / "video_000000000001_keypoints.json"
    shutil.copy(FIRST_RAGA, path)
    read_openpose_json(path, BODY_25, image_size=(1920, 1080))
    with pytest.raises(ValueError, match=r"\(frame 1\): people\[0\] keypoint 0 Nose: x = 939.367 px is far outside "
                                         r"the 320x240 image"):
        read_openpose_json(path, BODY_25, image_size=(320, 240))


def test_layout_mismatch_says_which_layout_fits(tmp_path):
    with pytest.raises(ValueError, match=r"75 numbers, expected 54 \(COCO_18.*25 keypoints is BODY_25 or BODY_25B"):
        read_openpose_json(FIRST_RAGA, COCO_18)


def test_folder_errors(tmp_path):
    with pytest.raises(ValueError, match=r"keypoint folder not found"):
        read_openpose_folder(tmp_path / "nope", BODY_25)
    (tmp_path / "video.mp4").write_bytes(b"\0")
    with pytest.raises(ValueError, match=r"no OpenPose JSON files"):
        read_openpose_folder(tmp_path, BODY_25)
    shutil.copy(FIRST_RAGA, tmp_path / "a_000000000001_keypoints.json")
    shutil.copy(FIRST_RAGA, tmp_path / "b_1_keypoints.json")
    with pytest.raises(ValueError, match=r"a_000000000001_keypoints.json and b_1_keypoints.json both hold frame 1"):
        read_openpose_folder(tmp_path, BODY_25)
    with pytest.raises(ValueError, match="on_error"):
        read_openpose_folder(tmp_path, BODY_25, on_error="ignore")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown keypoint layout 'BODY_21'"):
        read_openpose_folder(tmp_path, "BODY_21")


def test_folder_skip_collects_the_unusable_files(tmp_path):
    for k in range(5):
        shutil.copy(RAGA_1 / f"video_{k:012d}_keypoints.json", tmp_path)
    (tmp_path / "video_000000000002_keypoints.json").write_bytes(VALID[:500])
    (tmp_path / "video_000000000004_keypoints.json").write_text(_doc(pose_keypoints_2d=[2.0] * 75))
    (tmp_path / "calibration.json").write_text("{}")
    with pytest.raises(ValueError,
                       match=r"video_000000000002_keypoints.json \(frame 2\): line 1 column 501: truncated"):
        read_openpose_folder(tmp_path, BODY_25)
    folder = read_openpose_folder(tmp_path, BODY_25, on_error="skip")
    assert folder.frames.tolist() == [0, 1, 3]
    assert [(name, frame) for name, frame, _ in folder.rejected] == [
        ("video_000000000002_keypoints.json", 2), ("video_000000000004_keypoints.json", 4)]
    assert "confidence 2.0 is outside [0, 1]" in folder.rejected[1][2]
    assert folder.ignored == ("calibration.json",)


def test_frame_people_are_views_of_one_packed_array():
    packed = np.arange(6 * 2 * 3, dtype=float).reshape(6, 2, 3)
    people = FramePeople(packed, np.array([2, 0, 3, 1]))
    assert len(people) == 4 and [len(p) for p in people] == [2, 0, 3, 1]
    np.testing.assert_array_equal(people[2], packed[2:5])
    np.testing.assert_array_equal(people[-1], packed[5:])
    assert np.shares_memory(people[0], packed)
    assert [len(p) for p in people[1:3]] == [0, 3]
    with pytest.raises(IndexError):
        people[4]
    taken = people.take(np.array([3, 0]))     # another order, frames dropped
    assert [len(p) for p in taken] == [1, 2]
    np.testing.assert_array_equal(taken[0], packed[5:])
    np.testing.assert_array_equal(taken[1], packed[0:2])
    assert people.take(np.arange(4)) is people
    np.testing.assert_array_equal(people.row(np.array([0, 2, 3]), np.array([1, 2, 0])), [1, 4, 5])
    with pytest.raises(ValueError, match="6 people, but counts"):
        FramePeople(packed, np.array([2, 2]))


def test_a_folder_with_several_people_and_a_rejected_frame_keeps_each_frames_people(tmp_path, rng):
    """The packed reader: each kept frame's people as written, a frame rejected for its numbers
    dropped with the people of the others in place."""
    written = []
    for k, n in enumerate([2, 0, 3, 1, 2]):
        people = np.zeros((n, 25, 3))
        people[..., :2] = rng.uniform(10, 500, (n, 25, 2))
        people[..., 2] = rng.uniform(0.1, 1.0, (n, 25))
        if k == 2:
            people[1, 4, 2] = 0.0      # an undetected keypoint keeps 0, 0, 0
            people[1, 4, :2] = 0.0
        write_openpose_json(tmp_path / f"video_{k:012d}_keypoints.json", people)
        written.append(people)
    folder = read_openpose_folder(tmp_path, BODY_25, image_size=(640, 480))
    assert folder.people_counts.tolist() == [2, 0, 3, 1, 2]
    for k, people in enumerate(written):
        np.testing.assert_array_equal(folder.people[k], people)
    bad = written[3].copy()
    bad[0, 7, 0] = 5000.0      # far outside the 640x480 image
    write_openpose_json(tmp_path / "video_000000000003_keypoints.json", bad)
    folder = read_openpose_folder(tmp_path, BODY_25, image_size=(640, 480), on_error="skip")
    assert folder.frames.tolist() == [0, 1, 2, 4]
    assert folder.rejected[0][:2] == ("video_000000000003_keypoints.json", 3)
    assert "far outside the 640x480 image" in folder.rejected[0][2]
    for k, f in enumerate([0, 1, 2, 4]):
        np.testing.assert_array_equal(folder.people[k], written[f])


# Fuzzing: every failure is the documented ValueError with its location, never another exception,
# and whatever is accepted is finite, with confidences in [0, 1].

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _parse_or_located_error(data: bytes, image_size=None) -> None:
    try:
        people = parse_openpose_json(data, BODY_25, path="f.json", frame=9, image_size=image_size)
    except ValueError as exc:
        assert str(exc).startswith("f.json (frame 9): "), str(exc)
        return
    assert people.ndim == 3 and people.shape[1:] == (25, 3)
    assert np.all(np.isfinite(people))
    assert np.all((people[..., 2] >= 0) & (people[..., 2] <= 1))


@FUZZ
@given(st.binary(max_size=300))
def test_fuzz_random_bytes(data):
    _parse_or_located_error(data)


@FUZZ
@given(st.integers(0, len(VALID)))
def test_fuzz_truncated(n):
    _parse_or_located_error(VALID[:n])


@FUZZ
@given(st.lists(st.tuples(st.integers(0, len(VALID) - 1), st.integers(0, 255)), min_size=1, max_size=5))
def test_fuzz_random_byte_changes(changes):
    data = bytearray(VALID)
    for position, value in changes:
        data[position] = value
    _parse_or_located_error(bytes(data), image_size=(1920, 1080))


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True, allow_infinity=True) | st.integers()
    | st.sampled_from([1e308, -1e308, 1e-320, 2**70]) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=5), children, max_size=4),
    max_leaves=30,
)


@FUZZ
@given(st.lists(st.one_of(st.lists(JSON_VALUES | st.floats(0, 1), min_size=75, max_size=75), JSON_VALUES),
                max_size=3), st.booleans())
def test_fuzz_structures_and_values(keypoint_lists, as_people):
    people = [{"pose_keypoints_2d": k} if as_people else k for k in keypoint_lists]
    _parse_or_located_error(json.dumps({"people": people}).encode())


@FUZZ
@given(st.permutations(list(range(75))))
def test_fuzz_reordered_keypoints(order):
    values = np.array(PERSON["pose_keypoints_2d"])[list(order)].tolist()
    _parse_or_located_error(json.dumps({"people": [{"pose_keypoints_2d": values}]}).encode(), image_size=(1920, 1080))
