"""A motion-capture clip as motion to replay (:class:`graphpose.sim.replay.RecordedMotion`).

The clip is re-targeted onto the model (:func:`~graphpose.calibrate.retarget.retarget`) with its
pelvis followed in every frame where it has hips (standing subjects turn and step; the replay
puts the pelvis on the chair) and fitted once where it has none; its own landmarks, expressed in
that pelvis frame, are kept as the truth the camera sees.

**The frame rate is checked against the data.** A header's rate can be wrong (conversions of
public databases are known to restamp clips), and every speed the estimators meet scales with it.
:func:`frame_rate_check` computes the hand's speed at the header's rate and keeps that rate when
the speed is one a person's hand has in manual work: the 99th percentile of the wrist's speed
between :data:`HAND_SPEED_P99_M_S` bounds. Outside them, the rate is rescaled by the power of two
nearest 1 (the usual restamping, 60 / 120 / 240 Hz) that brings the speed inside, and the note says so.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from graphpose.calibrate.retarget.retargeting import retarget
from graphpose.io.mocap import ModelLandmarks, model_landmarks, read_mocap
from graphpose.model.kinematics import LANDMARKS
from graphpose.sim.replay import RecordedMotion

HAND_SPEED_P99_M_S = (0.2, 10.0)
"""Plausible 99th percentile of the wrist's speed, m/s. Upper: above the peak hand speeds of
manual work (hammering, sawing: 2-4 m/s) and of wheelchair propulsion (up to about 8 m/s), below
throwing's and striking's; lower: a hand that works moves faster than this 1 % of the time."""

WRIST = LANDMARKS.index("RWrist")


@dataclass(frozen=True)
class FrameRateCheck:
    """What the data say of a clip's frame rate."""

    header_hz: float
    chosen_hz: float
    wrist_speed_p50_m_s: float
    """At the chosen rate."""
    wrist_speed_p99_m_s: float
    """At the chosen rate."""
    stroke_hz: float | None
    """Dominant frequency of the wrist's motion relative to the shoulder above 0.5 Hz (the work's
    cadence), at the chosen rate; None for a clip too short to tell."""
    note: str


def frame_rate_check(points: ModelLandmarks, header_hz: float) -> FrameRateCheck:
    """Keep ``header_hz`` where the wrist's speed is plausible (module docstring), else rescale."""
    if not (np.isfinite(header_hz) and header_hz > 0):
        raise ValueError(f"{points.source}: the clip's frame rate {header_hz!r} is not a positive number of Hz")
    wrist = points.points[:, WRIST]
    step = np.linalg.norm(np.diff(wrist, axis=0), axis=1)
    step = step[np.isfinite(step)]
    if len(step) < 10:
        raise ValueError(f"{points.source}: fewer than 10 frames with the right wrist; cannot check the frame rate")
    p50, p99 = np.percentile(step, [50, 99]) * header_hz
    low, high = HAND_SPEED_P99_M_S
    factor, note = 1.0, (f"header rate {header_hz:g} Hz kept: wrist speed p99 {p99:.2f} m/s is within "
                         f"{low:g}-{high:g} m/s")
    if not low <= p99 <= high:
        factor = 2.0 ** (np.ceil(np.log2(low / p99)) if p99 < low else -np.ceil(np.log2(p99 / high))) \
            if p99 > 0 else 1.0
        note = (f"header rate {header_hz:g} Hz gives a wrist speed p99 of {p99:.2f} m/s, outside {low:g}-{high:g} "
                f"m/s: rate taken as {header_hz * factor:g} Hz")
    rate = header_hz * factor
    return FrameRateCheck(header_hz, rate, float(p50 * factor), float(p99 * factor),
                          _stroke_hz(points, rate), note)


def _stroke_hz(points: ModelLandmarks, rate: float) -> float | None:
    relative = points.points[:, WRIST] - points.points[:, LANDMARKS.index("RShoulder")]
    ok = np.all(np.isfinite(relative), axis=1)
    n = int(ok.sum())
    if n < 4 * rate or n < 64:          # under 4 s: no cadence to speak of
        return None
    x = relative[ok] - relative[ok].mean(axis=0)
    power = (np.abs(np.fft.rfft(x * np.hanning(n)[:, None], axis=0)) ** 2).sum(axis=1)
    freq = np.fft.rfftfreq(n, 1.0 / rate)
    power[freq < 0.5] = 0.0
    return float(freq[int(np.argmax(power))])


def recorded_motion(path: str | Path, *, format: str | None = None, up: str | None = None,
                    units: float | str | None = None, frame_rate_hz: float | None = None,
                    name: str | None = None) -> tuple[RecordedMotion, FrameRateCheck]:
    """Read, check the rate of and re-target a clip; the longest run of fitted frames is kept.

    ``frame_rate_hz`` overrides the header and the check (the user knows better).
    """
    path = Path(path)
    trajectories = read_mocap(path, format, up=up, scale=units)  # type: ignore[arg-type]
    points = model_landmarks(trajectories)
    header = trajectories.rate if trajectories.rate else (
        1.0 / float(np.median(np.diff(points.t))) if len(points.t) > 1 else float("nan"))
    check = frame_rate_check(points, header)
    if frame_rate_hz is not None:
        check = replace(check, chosen_hz=float(frame_rate_hz), note=f"rate given as {frame_rate_hz:g} Hz "
                        f"(header {header:g} Hz; the data's check said: {check.note})")
    factor = header / check.chosen_hz
    points = replace(points, t=(points.t - points.t[0]) * factor, rate=check.chosen_hz)
    has_hips = bool(points.sources.get("RHip")) and bool(points.sources.get("LHip"))
    result = retarget(points, pelvis="per-frame" if has_hips else "fit")

    start, stop = _longest_run(result.valid)
    keep = slice(start, stop)
    R, p = result.pelvis.rotation[keep], result.pelvis.translation[keep]
    own = np.einsum("tji,tlj->tli", R, points.points[keep] - p[:, None, :])   # R^T (x - p)
    label = name or path.stem
    motion = RecordedMotion(
        label, result.t[keep], result.q[keep], result.lengths, None, own,
        f"{path.name} ({trajectories.format}), frames {int(result.frame[start])}-{int(result.frame[stop - 1])}, "
        f"re-targeted with the pelvis {result.pelvis.mode}; {check.note}")
    return motion, check


def _longest_run(valid: np.ndarray) -> tuple[int, int]:
    """[start, stop) of the longest run of True."""
    best, start = (0, 0), None
    for i, v in enumerate(np.append(valid, False)):
        if v and start is None:
            start = i
        elif not v and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    if best[1] == best[0]:
        raise ValueError("no frame could be re-targeted")
    return best
