"""The paper's four tasks as hand (stylus) trajectories over a table.

(a) repetitive motion along a straight line in X (the operator's forward direction), (b) along
a straight line in Y (side to side), (c) a circular path, (d) moving between random sides of
two blocks at different heights, with a large range of hand rotation (the paper's Fig. 5).
Paths are laid around the subject's comfortable hand position ``p0``, in the world frame; the
hand's rotation is asked of the forearm and wrist joints (a person turns the hand with them).
Speeds and sizes are drawn per trial within ranges typical of a person following a printed
guide (line length 16-24 cm at 0.08-0.2 m/s; moves between blocks in 0.8-1.4 s with
minimum-jerk profiles, Flash & Hogan 1985); the hand also strays from the guide by a smooth
1-2 cm (participants "were not required to follow the path accurately").
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Task = Literal["a", "b", "c", "d"]
TASKS: tuple[Task, ...] = ("a", "b", "c", "d")
TASK_DESCRIPTIONS = {
    "a": "repetitive motion along a straight line in X",
    "b": "repetitive motion along a straight line in Y",
    "c": "a circular path",
    "d": "moving between random sides of two blocks at different heights, large hand rotation",
}


def smooth_noise(rng: np.random.Generator, t: np.ndarray, dims: int, scale: float, time_scale: float) -> np.ndarray:
    """Band-limited random signal (len(t), dims): a sum of sinusoids below ``1 / time_scale`` Hz,
    with standard deviation ``scale``."""
    n = 6
    frequencies = rng.uniform(0.2, 1.0, size=(n, dims)) / time_scale
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(n, dims))
    signal = np.sin(2.0 * np.pi * t[:, None, None] * frequencies + phases).sum(axis=1)
    return signal * (scale / np.sqrt(n / 2.0))


def _minimum_jerk(s: np.ndarray) -> np.ndarray:
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _via_points(t: np.ndarray, times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Minimum-jerk moves between consecutive via points held from ``times[i]`` to the next move."""
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    s = np.clip((t - times[k]) / (times[k + 1] - times[k]), 0.0, 1.0)
    w = _minimum_jerk(s)[:, None]
    return values[k] * (1.0 - w) + values[k + 1] * w


HAND_JOINTS = ("forearm_pronation", "wrist_flexion", "wrist_deviation")
"""The joints that turn the hand; the tasks ask for their changes, not for a hand orientation."""


def hand_trajectory(task: Task, t: np.ndarray, p0: np.ndarray,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Stylus positions (T, 3), world frame, and the hand's turn (T, 3): changes of
    :data:`HAND_JOINTS` (rad) the subject makes on top of the working posture."""
    t = np.asarray(t, dtype=float)
    if task not in TASKS:
        raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
    stray = smooth_noise(rng, t, 3, rng.uniform(0.01, 0.02), 1.5)
    wobble = smooth_noise(rng, t, 3, np.deg2rad(rng.uniform(2.0, 5.0)), 1.0)
    if task in ("a", "b"):
        half_length = rng.uniform(0.08, 0.12)
        speed = rng.uniform(0.08, 0.2)
        period = 4.0 * half_length / speed
        s = np.sin(2.0 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
        axis = np.array([1.0, 0.0, 0.0]) if task == "a" else np.array([0.0, 1.0, 0.0])
        offset = half_length * s[:, None] * axis
        turn = wobble + np.deg2rad(6.0) * s[:, None] * np.array([0.0, 1.0, 0.0])  # the wrist follows the line
    elif task == "c":
        radius = rng.uniform(0.06, 0.1)
        period = rng.uniform(3.0, 5.0)
        angle = 2.0 * np.pi * t / period * rng.choice([-1.0, 1.0]) + rng.uniform(0, 2 * np.pi)
        offset = radius * np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=1)
        turn = wobble
    else:
        offset, turn = _blocks(t, rng)
        turn = turn + wobble
    return p0 + offset + stray, turn


def _blocks(t: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Task (d): two blocks, left and right, at different heights; each visit goes to a random side
    face of a block with the hand turned towards it (pronation/supination up to 35 deg, wrist
    flexion/extension up to 30 deg, deviation up to 12 deg)."""
    heights = rng.permutation([rng.uniform(0.03, 0.08), rng.uniform(-0.05, 0.0)])
    centres = np.array([[0.04, 0.13, heights[0]], [0.04, -0.13, heights[1]]])
    sides = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])  # +x, -x, +y, -y faces
    times, points, turns = [t[0] - 1.0], [np.zeros(3)], [np.zeros(3)]
    block = int(rng.integers(2))
    clock = t[0]
    while clock <= t[-1] + 2.0:
        side = sides[rng.integers(4)]
        point = centres[block] + 0.045 * np.array([side[0], side[1], 0.0])
        facing = side[1] if side[1] else rng.choice([-1.0, 1.0])
        turn = np.deg2rad([facing * rng.uniform(15.0, 35.0), facing * rng.uniform(10.0, 30.0),
                           rng.uniform(-12.0, 12.0)])
        for pause in (rng.uniform(0.8, 1.4), rng.uniform(0.2, 0.5)):   # the move, then the touch
            clock += pause
            times.append(clock)
            points.append(point)
            turns.append(turn)
        block = 1 - block
    times = np.array(times)
    return _via_points(t, times, np.array(points)), _via_points(t, times, np.array(turns))
