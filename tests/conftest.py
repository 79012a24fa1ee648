"""Suite-wide rules: a run in which no test passed, or in which a test was skipped, fails.

`make test` installs every extra, so a skip there means a dependency or a data file is
missing: that is a broken set-up, not a pass. Set GRAPHPOSE_ALLOW_SKIPS=1 to relax the skip
rule on a partial local install.

Tests of the generated C (``@pytest.mark.needs_compiler``) need CasADi and a C compiler; without
them they are skipped with the reason (a skip, which the rule above turns into a failure), never
passed without testing.

Property tests (Hypothesis) draw the same examples on every run (``derandomize``), so that a
CI run is reproducible; ``HYPOTHESIS_PROFILE=explore`` draws new ones, to hunt for bugs.

The model cases several test modules share (``from conftest import model_session``) are at the
end: a session drawn from the model's own noise, a linear-Gaussian case with its exact
Kalman/RTS solution, a session whose detections carry constant offsets, and postures by joint
name; then the fixtures that several test modules of one subject share (the NLP's fused
session, the particle filter's session, session folders). Larger shared helpers are modules
of their own (session_cases.py).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from graphpose.app.cli.check import inspect_session
from graphpose.app.cli.demo import WORKING_POSTURE_DEG
from graphpose.app.cli.main import main
from graphpose.io.session_folder import read_session, write_session
from graphpose.model.geometry import rotation_from_rotvec
from graphpose.model.joints import JOINT_NAMES, N_JOINTS
from graphpose.model.keypoint_offsets import pixels_per_metre
from graphpose.model.kinematics import BodyModel, forward_kinematics, stylus_twist
from graphpose.model.motion import STATE_SIZE, MotionModel
from graphpose.model.observations import KeypointSensor, StylusMeasurement, StylusSensor
from graphpose.model.problem import Problem, problem_for_session
from graphpose.model.smoothing import (
    LinearObservations,
    SmoothingConfig,
    SmoothingProblem,
    attach,
    initial_trajectory,
)
from graphpose.sim.simulate import SimulationSettings, default_camera, robot_base, simulate_session
from session_cases import make_session

settings.register_profile("ci", derandomize=True, deadline=None, database=None)
settings.register_profile("explore", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

DATA = Path(__file__).parent / "data"

_counts = {"passed": 0, "skipped": 0}


def cli_process(*args: str, preexec_fn=None, **kwargs) -> subprocess.Popen:
    """``graphpose ARGS`` in a subprocess of its own (this checkout's code), text pipes for its
    output, and SIGINT at its default whatever this run inherited (a shell that starts the tests
    in the background ignores SIGINT, and so would the CLI, never seeing a test's Ctrl-C);
    ``preexec_fn`` runs in the child after that."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    code = "import sys; from graphpose.app.cli.main import main; sys.exit(main(sys.argv[1:]))"

    def child_setup() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if preexec_fn is not None:
            preexec_fn()

    return subprocess.Popen([sys.executable, "-c", code, *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=child_setup, **kwargs)


def compiled_path_missing() -> str | None:
    """Why the generated C cannot be built here (None when it can): it needs CasADi and a C
    compiler (``CC``, gcc or cc on the PATH)."""
    if importlib.util.find_spec("casadi") is None:
        return "CasADi is not installed (the casadi extra)"
    if not any(shutil.which(name) for name in (os.environ.get("CC"), "gcc", "cc") if name):
        return "no C compiler (CC, gcc or cc) on the PATH"
    return None


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "needs_compiler: tests the generated C; needs CasADi and a C compiler")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = compiled_path_missing()
    if missing is None:
        return
    skip = pytest.mark.skip(reason=f"the generated C cannot be built: {missing}")
    for item in items:
        if item.get_closest_marker("needs_compiler") is not None:
            item.add_marker(skip)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.when == "call" and report.passed:
        _counts["passed"] += 1
    if report.skipped:
        _counts["skipped"] += 1


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if exitstatus != 0:
        return
    allow_skips = os.environ.get("GRAPHPOSE_ALLOW_SKIPS") == "1"
    if _counts["passed"] == 0:
        print("\nFAILED: no test passed (empty or skipped-only suite).")
        session.exitstatus = 1
    elif _counts["skipped"] and not allow_skips:
        print(f"\nFAILED: {_counts['skipped']} test(s) skipped; every extra is installed by"
              " `make test`, so a skip is a broken set-up (GRAPHPOSE_ALLOW_SKIPS=1 relaxes this).")
        session.exitstatus = 1


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(20221213)


# Shared model cases (tests import them from here).

Q_WORK = np.deg2rad([5, 0, 0, 20, 35, 10, 80, 0, 5, -5])
"""A working posture near the middle of the joint ranges."""
OFFSET_SIGMA = 0.009
"""The detector's constant keypoint offsets' deviation (m) the offset tests draw from."""


def rts(knots, motion, obs: LinearObservations, m0, P0):
    """Kalman filter + RTS on the knot grid (observations at the knots): means and covariances."""
    T = len(knots)
    by_knot = {int(np.argmin(np.abs(knots - t))): i for i, t in enumerate(obs.t)}
    R = np.diag(obs.std**2)
    mf, Pf, mp, Pp = [], [], [], []
    m, P = m0, P0
    for k in range(T):
        if k:
            dt = knots[k] - knots[k - 1]
            F, Q = motion.transition(dt), motion.covariance(dt)
            m, P = F @ m, F @ P @ F.T + Q
        mp.append(m)
        Pp.append(P)
        if k in by_knot:
            H, y = obs.H, obs.y[by_knot[k]]
            S = H @ P @ H.T + R
            K = P @ H.T @ np.linalg.inv(S)
            m, P = m + K @ (y - H @ m), (np.eye(STATE_SIZE) - K @ H) @ P
        mf.append(m)
        Pf.append(P)
    ms, Ps = [mf[-1]], [Pf[-1]]
    for k in range(T - 2, -1, -1):
        F = motion.transition(knots[k + 1] - knots[k])
        G = Pf[k] @ F.T @ np.linalg.inv(Pp[k + 1])
        ms.insert(0, mf[k] + G @ (ms[0] - mp[k + 1]))
        Ps.insert(0, Pf[k] + G @ (Ps[0] - Pp[k + 1]) @ G.T)
    return np.array(ms), np.array(Ps), np.array(mf), np.array(Pf)


def linear_case(rng, T=40, irregular=True):
    motion = MotionModel(tuple(rng.uniform(0.05, 0.5, N_JOINTS)))
    dts = rng.uniform(0.02, 0.06, T - 1) if irregular else np.full(T - 1, 1 / 30)
    knots = np.concatenate([[0.0], np.cumsum(dts)])
    H = np.zeros((N_JOINTS, STATE_SIZE))
    H[:, :N_JOINTS] = np.eye(N_JOINTS)
    std = rng.uniform(0.01, 0.05, N_JOINTS)
    x = np.zeros((T, STATE_SIZE))
    x[0, N_JOINTS:] = 0.3
    for k in range(1, T):
        x[k] = motion.transition(dts[k - 1]) @ x[k - 1] + rng.multivariate_normal(
            np.zeros(STATE_SIZE), motion.covariance(dts[k - 1]))
    observed = np.sort(rng.choice(T, size=int(0.8 * T), replace=False))
    y = x[observed] @ H.T + rng.normal(0, std, (len(observed), N_JOINTS))
    obs = LinearObservations(knots[observed], y, H, std)
    m0, P0 = np.zeros(STATE_SIZE), np.diag(np.r_[np.full(N_JOINTS, 0.3**2), np.full(N_JOINTS, 1.0)])
    return knots, motion, obs, m0, P0


def model_session(rng, duration=2.0, qc=0.005, stylus_std=None, keypoint_std=10.0):
    """States drawn from the motion model, robot samples at 200 Hz and keypoints at 30 Hz with
    exactly the sensors' Gaussian noise; returns the smoothing problem and the true knot states."""
    body = BodyModel()
    motion = MotionModel(tuple(np.full(N_JOINTS, qc)))
    camera = default_camera(body, Q_WORK, SimulationSettings())
    stylus = StylusSensor(robot_base(body, Q_WORK)) if stylus_std is None else \
        StylusSensor(robot_base(body, Q_WORK), stylus_std)
    keypoints = KeypointSensor(camera, std_px=(keypoint_std,) * 5, confidence_threshold=0.3)
    problem = Problem(body, motion, stylus, keypoints, "fused")
    t_cam = np.arange(0.0, duration, 1 / 30)
    t_rob = np.arange(0.0, t_cam[-1] + 1e-9, 1 / 200)
    t_all = np.unique(np.r_[t_cam, t_rob])
    x = np.zeros((len(t_all), STATE_SIZE))
    x[0, :N_JOINTS] = Q_WORK
    x[0, N_JOINTS:] = rng.normal(0, 0.1, N_JOINTS)
    for i in range(1, len(t_all)):
        dt = t_all[i] - t_all[i - 1]
        x[i] = motion.sample(rng, x[i - 1], dt)
    idx_r, idx_c = np.searchsorted(t_all, t_rob), np.searchsorted(t_all, t_cam)
    kin = forward_kinematics(body, x[idx_r, :N_JOINTS], jacobians=True)
    twist = stylus_twist(kin, x[idx_r, N_JOINTS:])
    T_rw = stylus.T_world_robot.inverse()
    s = np.asarray(stylus.std)
    n = len(t_rob)
    meas = StylusMeasurement(
        T_rw.apply(kin.stylus_position) + rng.normal(0, s[:3], (n, 3)),
        T_rw.rotation @ kin.stylus_rotation @ rotation_from_rotvec(rng.normal(0, s[3:6], (n, 3))),
        twist[:, :3] @ T_rw.rotation.T + rng.normal(0, s[6:9], (n, 3)),
        twist[:, 3:] @ T_rw.rotation.T + rng.normal(0, s[9:], (n, 3)))
    kc = forward_kinematics(body, x[idx_c, :N_JOINTS])
    uv, _ = camera.project(kc.landmarks[:, list(keypoints.landmark_indices)])
    pixels = uv + rng.normal(0, keypoint_std, uv.shape)
    sp = SmoothingProblem(problem, t_cam, meas, attach(t_cam, t_rob), pixels, np.ones(pixels.shape[:2]),
                          attach(t_cam, t_cam), SmoothingConfig(robust="none"))
    return sp, x[idx_c]


def session_with_offsets(rng, duration=3.0):
    """A session on the model's own noise (states from the motion prior) whose detections carry
    constant offsets drawn from their prior; the problem, the true knots and the offsets."""
    sp, X_true = model_session(rng, duration=duration)
    assert sp.pixels is not None
    b_true = rng.normal(0.0, OFFSET_SIGMA, 2 * sp.pixels.shape[1])
    shifted = sp.pixels + b_true.reshape(-1, 2)[None] * pixels_per_metre(sp, X_true)[..., None]
    return replace(sp, pixels=shifted).with_prior(X_true[0]), X_true, b_true


# Postures by joint name (the RULA tests): the default body, a posture from degrees by joint
# name (the others 0), and the demo's working posture.

BODY = BodyModel()


def posture(**degrees) -> np.ndarray:
    q = np.zeros(10)
    for name, value in degrees.items():
        q[JOINT_NAMES.index(name)] = np.deg2rad(value)
    return q


def working_posture() -> np.ndarray:
    return posture(**WORKING_POSTURE_DEG)


# The NLP tests' fused session (test_nlp.py, test_nlp_hessian.py; test_mapped_factors.py has a
# fused fixture of its own): the keypoints' deviation, the smoothing problem as run_nlp builds
# it, and the 3 s session with its problem, smoothing problem and warm start.

KEYPOINT_STD = (10.0,) * 5


def problem_and_start(session, problem, truth, config: SmoothingConfig = SmoothingConfig()):
    """The smoothing problem as run_nlp builds it (prior on the first knot at the warm start) and the warm start."""
    sp = SmoothingProblem.from_session(session, problem, config)
    X0 = initial_trajectory(sp.knots, truth.t, truth.q)
    return sp.with_prior(X0[0]), X0


@pytest.fixture(scope="module")
def fused():
    """A 3 s fused session: the simulation, its problem, the smoothing problem and the warm start."""
    sim = simulate_session(2, "b", 4, SimulationSettings(duration=3.0))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=KEYPOINT_STD)
    sp, X0 = problem_and_start(sim.session, problem, sim.truth)
    return sim, problem, sp, X0


# The particle filter tests' simulated session (test_particle_filter.py, test_pf_reset.py,
# test_pf_compiled_matches_numpy.py; test_api.py, test_examples.py and test_registry.py have a
# session fixture of their own).


@pytest.fixture(scope="module")
def session():
    return simulate_session(2, "c", 21, SimulationSettings(duration=6.0)).session


# Session folders (test_session_io.py, test_session_checks.py): session_cases.py's tiny valid
# session written once per module, and a copy of it for one test to break.


@pytest.fixture(scope="module")
def valid_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("valid") / "session"
    write_session(folder, make_session())
    return folder


@pytest.fixture
def copy_of(valid_folder, tmp_path):
    def copy(name: str = "session") -> Path:
        target = tmp_path / name
        shutil.copytree(valid_folder, target)
        return target
    return copy


def read_table(path: Path) -> tuple[list[str], np.ndarray]:
    """A session CSV table's header and its rows as numbers."""
    lines = path.read_text().splitlines()
    return lines[0].split(","), np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def write_table(path: Path, header: list[str], data: np.ndarray, integer_columns: int = 0) -> None:
    """A session CSV table, its first ``integer_columns`` written as integers."""
    rows = [",".join([str(int(v)) for v in row[:integer_columns]] + [repr(float(v)) for v in row[integer_columns:]])
            for row in data]
    path.write_text(",".join(header) + "\n" + "\n".join(rows) + "\n")


def edit_table(path: Path, edit, integer_columns: int = 0) -> None:
    """Rewrite a session CSV table with ``edit(header, data)``'s rows (the header kept)."""
    header, data = read_table(path)
    write_table(path, header, edit(header, data.copy()), integer_columns)


def session_problems(folder: Path, sensors: str = "fused") -> tuple[list[str], list[str]]:
    """``graphpose check``'s errors and warnings of a session folder."""
    report = inspect_session(folder, sensors=sensors)
    return report["errors"], report["warnings"]


def only_message(messages: list[str], *parts: str) -> str:
    """The one message holding every one of ``parts`` (a failed assertion if none or several do)."""
    found = [m for m in messages if all(p in m for p in parts)]
    assert len(found) == 1, (parts, messages)
    return found[0]


POSE2SIM = DATA / "openpose" / "pose2sim_balancing_body25b"
"""The real Pose2Sim trial (BODY_25B JSON and its OpenCV camera): a standing, walking participant."""


@pytest.fixture(scope="session")
def real_camera_session(tmp_path_factory):
    """The Pose2Sim trial made a camera-only session by ``graphpose init`` (stature 1.72 m, no chair
    given), read back."""
    folder = tmp_path_factory.mktemp("pose2sim") / "session"
    assert main(["init", str(folder), "--keypoints", str(POSE2SIM / "cam01_json"), "--fps", "60",
                 "--camera", str(POSE2SIM / "cam01_opencv.yml"), "--subject-stature", "1.72"]) == 0
    return read_session(folder)
