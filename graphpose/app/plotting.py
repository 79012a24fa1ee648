"""Figures drawn from the model itself: the joint conventions, and postures seen by the camera.

Uses matplotlib's object API with the Agg canvas (no pyplot, no global state).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from graphpose.io.files import atomic_path
from graphpose.model.camera import Camera
from graphpose.model.geometry import Transform
from graphpose.model.joints import JOINTS, N_JOINTS
from graphpose.model.kinematics import LANDMARKS, BodyModel, forward_kinematics

BONES = (("MidHip", "Neck"), ("Neck", "RShoulder"), ("RShoulder", "RElbow"), ("RElbow", "RWrist"),
         ("RWrist", "Grasp"))
_B = [(LANDMARKS.index(a), LANDMARKS.index(b)) for a, b in BONES]

# Orthographic views of the pelvis frame: (horizontal axis, vertical axis, title, labels).
_VIEWS = {
    "side": (0, 1, "side view (from the subject's right)", "anterior x (m)", "up y (m)"),
    "front": (2, 1, "front view (from behind)", "right z (m)", "up y (m)"),
    "top": (2, 0, "top view", "right z (m)", "anterior x (m)"),
}
_LIMITS = {0: (-0.35, 0.65), 1: (-0.3, 0.6), 2: (-0.15, 0.75)}  # per pelvis axis, metres
# For each joint: the view that shows its positive movement, and the posture it moves from.
_ELBOW_BENT = {"elbow_flexion": 90.0}
_DEMONSTRATION = {
    "torso_flexion": ("side", {}), "torso_lateral_bending": ("front", {}), "torso_axial_rotation": ("top", {}),
    "shoulder_abduction": ("front", {}), "shoulder_flexion": ("side", {}),
    "shoulder_rotation": ("top", _ELBOW_BENT), "elbow_flexion": ("side", {}),
    "forearm_pronation": ("front", _ELBOW_BENT), "wrist_flexion": ("front", {}), "wrist_deviation": ("side", {}),
}
DEMO_ANGLE_DEG = 40.0


def _posture(degrees: dict[str, float]) -> np.ndarray:
    q = np.zeros(N_JOINTS)
    for joint in JOINTS:
        q[joint.index] = np.deg2rad(degrees.get(joint.name, 0.0))
    return q


def _pelvis_frame(body: BodyModel) -> BodyModel:
    """The same body with the pelvis at the world origin and the stylus frame = hand frame."""
    return BodyModel(body.lengths, Transform.identity(), Transform.identity())


def _draw_view(ax, points: np.ndarray, view: str, **style) -> None:
    h, v = _VIEWS[view][0], _VIEWS[view][1]
    for a, b in _B:
        ax.plot(points[[a, b], h], points[[a, b], v], **style)
    ax.set_xlim(*_LIMITS[h])
    ax.set_ylim(*_LIMITS[v])


def save_figure(figure: Figure, path: str | Path, dpi: int = 120) -> None:
    """Render a figure to PNG atomically."""
    FigureCanvasAgg(figure)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, dpi=dpi, format="png")


def body_model_figure(body: BodyModel) -> Figure:
    """The zero posture from three sides, and each joint moved by +40 deg from it.

    Grey: the starting posture; colour: the joint at +40 deg; the arrow on the hand is its
    x axis (the thumb side at the zero posture)."""
    body = _pelvis_frame(body)
    figure = Figure(figsize=(15, 9), layout="constrained")
    grid = figure.add_gridspec(3, 6)
    zero = forward_kinematics(body, np.zeros(N_JOINTS))
    for col, view in enumerate(("side", "front", "top")):
        ax = figure.add_subplot(grid[0, 2 * col: 2 * col + 2])
        _draw_view(ax, zero.landmarks, view, color="k", marker="o", lw=2)
        h, v, title, xlabel, ylabel = _VIEWS[view]
        for k, name in enumerate(LANDMARKS):
            ax.annotate(name, (zero.landmarks[k, h], zero.landmarks[k, v]), textcoords="offset points",
                        xytext=(4, 2), fontsize=7)
        ax.set(title=f"zero posture, {title}", xlabel=xlabel, ylabel=ylabel, aspect="equal")
        ax.grid(alpha=0.3)
    for n, joint in enumerate(JOINTS):
        view, start = _DEMONSTRATION[joint.name]
        ax = figure.add_subplot(grid[1 + n // 5, n % 5])
        base = _posture(start)
        moved = _posture({**start, joint.name: start.get(joint.name, 0.0) + DEMO_ANGLE_DEG})
        for q, colour, width in ((base, "0.7", 3), (moved, "tab:red", 2)):
            kin = forward_kinematics(body, q)
            _draw_view(ax, kin.landmarks, view, color=colour, lw=width, marker="o", ms=3)
            h, v = _VIEWS[view][0], _VIEWS[view][1]
            hand, thumb = kin.landmarks[LANDMARKS.index("RWrist")], kin.stylus_rotation[:, 0] * 0.08
            ax.annotate("", hand[[h, v]] + thumb[[h, v]], hand[[h, v]],
                        arrowprops={"arrowstyle": "->", "color": colour})
        ax.set_title(f"{joint.paper_symbol} {joint.name} +{DEMO_ANGLE_DEG:.0f}\u00b0\n= {joint.positive}", fontsize=8)
        ax.set(xlabel=_VIEWS[view][3], ylabel=_VIEWS[view][4], aspect="equal")
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.3)
    figure.add_subplot(grid[1:, 5]).axis("off")
    figure.axes[-1].text(0.0, 1.0, _legend_text(), va="top", fontsize=7, family="monospace")
    return figure


def _legend_text() -> str:
    lines = ["joint          axis  range (deg)"]
    for j in JOINTS:
        sign = "+" if j.sign > 0 else "-"
        lines.append(f"{j.paper_symbol:>3} {j.name[:20]:<20}\n    {sign}{j.axis}  [{j.lower_deg:g}, {j.upper_deg:g}]")
    lines.append("\nframes: x anterior, y up,\nz subject's right (ISB);\nrotation order = q order")
    return "\n".join(lines)


def posture_figure(body: BodyModel, camera: Camera, q: np.ndarray, times: np.ndarray,
                   observed: tuple[str, ...]) -> Figure:
    """A posture trajectory in 3D (world frame) and as the camera sees it (pixels)."""
    q = np.asarray(q)
    kin = forward_kinematics(body, q)
    figure = Figure(figsize=(13, 5.5), layout="constrained")
    ax3 = figure.add_subplot(1, 2, 1, projection="3d")
    every = max(1, len(times) // 8)
    for k in range(0, len(times), every):
        points = kin.landmarks[k]
        alpha = 0.25 + 0.75 * k / max(1, len(times) - 1)
        for a, b in _B:
            ax3.plot(*points[[a, b]].T, color="tab:blue", alpha=alpha)
    grasp = kin.landmarks[:, LANDMARKS.index("Grasp")]
    ax3.plot(*grasp.T, color="tab:red", lw=1, label="grasp point path")
    T_world_camera = camera.require_extrinsics().inverse()
    ax3.scatter(*T_world_camera.translation, color="k", marker="^", label="camera")
    ax3.quiver(*T_world_camera.translation, *(T_world_camera.rotation[:, 2] * 0.3), color="k")
    ax3.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title="posture over time (world frame)")
    ax3.set_aspect("equal")
    ax3.legend(loc="upper left", fontsize=8)

    ax = figure.add_subplot(1, 2, 2)
    uv, in_front = camera.project(kin.landmarks)
    for k in range(0, len(times), every):
        for a, b in _B:
            ax.plot(uv[k, [a, b], 0], uv[k, [a, b], 1], color="tab:blue", alpha=0.4)
    for name in observed:
        i = LANDMARKS.index(name)
        ax.plot(uv[:, i, 0], uv[:, i, 1], lw=1, label=name)
    if camera.image_size is not None:
        w, h = camera.image_size
        ax.add_patch(Rectangle((0, 0), w, h, fill=False, color="k"))
        ax.set(xlim=(-0.05 * w, 1.05 * w), ylim=(1.05 * h, -0.05 * h))
    else:
        ax.invert_yaxis()
    ax.set(aspect="equal", xlabel="u (px)", ylabel="v (px)",
           title="keypoints the camera would see (OpenCV projection with distortion)")
    ax.legend(fontsize=8)
    return figure
