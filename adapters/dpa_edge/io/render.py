"""Skeleton animations, frame strips and the paper's plots (weights over steps, control energy), with matplotlib.

Skeletons are drawn as 2D line collections through an orthographic camera (`Camera`) rather than with
matplotlib's 3D axes, which is several times faster. Every panel uses the same camera (angle and scale); it
follows the panel's own root on the ground plane, and the ground grid moves underneath so travel shows.
Bones are coloured by the frame's mixing weight, from the source colour (w = 0) to the target colour (w = 1).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import LinearSegmentedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from tqdm.auto import tqdm

from dpa_edge.io.export import atomic_output
from dpa_edge.model.representation import FPS
from dpa_edge.model.skeleton import SMPL_JOINT_NAMES, SMPL_PARENTS

__all__ = [
    "WEIGHT_COLORMAP",
    "Camera",
    "Panel",
    "plot_energy",
    "plot_weights",
    "render_frames",
    "save_frame_strip",
]

WEIGHT_COLORMAP = LinearSegmentedColormap.from_list("source_to_target", ["#1f5fa8", "#7b3f98", "#d1461e"])
"""Bone colour by mixing weight: blue at the source (w = 0), purple half-way, orange-red at the target (w = 1)."""

PANEL_PIXELS = 320  # panel width and height; a multiple of 16, as H.264 wants
DPI = 80
GRID_SPACING = 0.5  # metres between ground-grid lines
FOLLOW_SECONDS = 0.5  # the camera follows a moving average of the root over this window
_RIGHT_LIGHTEN = 0.4  # right-side bones are blended this much toward white, to tell the sides apart


@dataclass(frozen=True)
class Camera:
    """An orthographic camera on a Z-up scene: azimuth and elevation in degrees, `half_width` metres of view."""

    azimuth: float = -60.0
    elevation: float = 12.0
    half_width: float = 1.4
    height: float = 0.9  # metres above the ground of the view's centre

    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """The screen's right and up unit vectors in world coordinates."""
        az, el = np.radians(self.azimuth), np.radians(self.elevation)
        view = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        right = np.array([-np.sin(az), np.cos(az), 0.0])
        return right, np.cross(view, right)

    def project(self, points: np.ndarray, center: np.ndarray) -> np.ndarray:
        """Screen coordinates (..., 2) of world points (..., 3) for a view centred on `center` (3,)."""
        right, up = self.basis()
        relative = points - center
        return np.stack((relative @ right, relative @ up), axis=-1)


@dataclass(frozen=True)
class Panel:
    """One motion to draw: a title, Z-up joint positions (T, J, 3) and, optionally, per-frame annotations.

    Attributes:
        title: shown above the panel.
        joints: (T, J, 3) SMPL joint positions, Z-up, metres.
        frame_weights: (T,) mixing weight of each frame (colours the bones, shown as ``w``).
        frame_segments: (T,) 0-based segment of each frame, shown as ``segment k/K`` with `num_segments`.
        num_segments: K.
    """

    title: str
    joints: np.ndarray
    frame_weights: np.ndarray | None = None
    frame_segments: np.ndarray | None = None
    num_segments: int | None = None

    def caption(self, frame: int) -> str:
        """The per-frame annotation: segment and mixing weight, where known."""
        parts = []
        if self.frame_segments is not None and self.num_segments:
            parts.append(f"segment {int(self.frame_segments[frame]) + 1}/{self.num_segments}")
        if self.frame_weights is not None:
            parts.append(f"w = {float(self.frame_weights[frame]):.2f}")
        return "   ".join(parts)

    def color(self, frame: int) -> np.ndarray:
        """The RGBA colour of the body at `frame`."""
        weight = 0.5 if self.frame_weights is None else float(self.frame_weights[frame])
        return np.asarray(WEIGHT_COLORMAP(np.clip(weight, 0.0, 1.0)))


def _bones(num_joints: int) -> tuple[np.ndarray, np.ndarray]:
    """(child, parent) index arrays of the bones and whether each is on the right side of the body."""
    children = np.arange(1, num_joints)
    parents = np.asarray(SMPL_PARENTS[1:num_joints])
    right = np.array([SMPL_JOINT_NAMES[j].startswith("r") and SMPL_JOINT_NAMES[j] != "root" for j in children])
    return np.stack((children, parents), axis=1), right


def _follow(root: np.ndarray, fps: float) -> np.ndarray:
    """A moving average (T, 2) of the root's ground-plane position, for a camera that follows smoothly."""
    width = max(1, int(round(FOLLOW_SECONDS * fps)))
    padded = np.pad(root[:, :2], ((width, width), (0, 0)), mode="edge")
    kernel = np.ones(2 * width + 1) / (2 * width + 1)
    return np.stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)], axis=1)


class _PanelArtist:
    """The matplotlib artists of one panel and how to update them for a frame."""

    def __init__(self, ax: Axes, panel: Panel, camera: Camera, ground: float, fps: float, strip: bool = False) -> None:
        self.panel, self.camera, self.ground = panel, camera, ground
        self.bones, self.right = _bones(panel.joints.shape[1])
        self.centers = _follow(panel.joints[:, 0], fps)
        limit = camera.half_width
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-limit, limit)
        ax.set_aspect("equal")
        ax.set_axis_off()  # titles are plain texts too: an axes title re-lays out the ticks on every draw
        if not strip:  # a strip cell shows its time as the title and the caption at the bottom
            ax.text(0.5, 0.97, panel.title, transform=ax.transAxes, ha="center", va="top", fontsize=11)
        self.grid = LineCollection([], colors="#d4d4d4", linewidths=0.8, zorder=0)
        self.body = LineCollection([], linewidths=2.4, capstyle="round", zorder=2)
        self.caption = ax.text(0.5, 0.02 if strip else 0.89, "", transform=ax.transAxes, ha="center",
                               va="bottom" if strip else "top", fontsize=8, color="#333333")  # fmt: skip
        ax.add_collection(self.grid)
        ax.add_collection(self.body)

    def center(self, frame: int) -> np.ndarray:
        """The camera's look-at point at `frame`."""
        x, y = self.centers[frame]
        return np.array([x, y, self.ground + self.camera.height])

    def grid_segments(self, center: np.ndarray) -> np.ndarray:
        """Projected ground-grid lines (N, 2, 2) around `center`, on world-fixed grid positions."""
        reach = 2.5 * self.camera.half_width
        lines = []
        for axis in (0, 1):
            start = np.floor((center[axis] - reach) / GRID_SPACING) * GRID_SPACING
            for value in np.arange(start, center[axis] + reach, GRID_SPACING):
                a, b = np.empty(3), np.empty(3)
                a[axis] = b[axis] = value
                a[1 - axis], b[1 - axis] = center[1 - axis] - reach, center[1 - axis] + reach
                a[2] = b[2] = self.ground
                lines.append((a, b))
        return self.camera.project(np.asarray(lines), center)

    def skeleton_segments(self, frame: int, center: np.ndarray) -> np.ndarray:
        """Projected bones (B, 2, 2) of `frame`."""
        points = self.camera.project(self.panel.joints[frame], center)
        return np.stack((points[self.bones[:, 0]], points[self.bones[:, 1]]), axis=1)

    def bone_colors(self, frame: int) -> np.ndarray:
        """(B, 4) colours: the frame's colour, lightened on the right side."""
        color = self.panel.color(frame)
        colors = np.repeat(color[None], len(self.bones), axis=0)
        colors[self.right, :3] += _RIGHT_LIGHTEN * (1.0 - colors[self.right, :3])
        return colors

    def update(self, frame: int) -> None:
        """Move the camera and the body to `frame`."""
        center = self.center(frame)
        self.grid.set_segments(self.grid_segments(center))
        self.body.set_segments(self.skeleton_segments(frame, center))
        self.body.set_color(self.bone_colors(frame))
        self.caption.set_text(self.panel.caption(frame))


def _check_panels(panels: Sequence[Panel]) -> int:
    """The common frame count of `panels` (a ValueError if they differ or are empty)."""
    if not panels:
        raise ValueError("`panels` must hold at least one panel")
    frames = {panel.joints.shape[0] for panel in panels}
    if len(frames) != 1 or any(panel.joints.ndim != 3 or panel.joints.shape[-1] != 3 for panel in panels):
        shapes = [tuple(panel.joints.shape) for panel in panels]
        raise ValueError(f"every panel's `joints` must be (T, J, 3) with the same T, got {shapes}")
    return frames.pop()


def _ground(panels: Sequence[Panel]) -> float:
    """The ground height shared by all panels: the lowest joint over every frame."""
    return float(min(panel.joints[..., 2].min() for panel in panels))


def render_frames(
    panels: Sequence[Panel],
    camera: Camera | None = None,
    fps: float = FPS,
    render_fps: float = 15.0,
    progress: bool = True,
) -> tuple[list[np.ndarray], float]:
    """Draw the panels side by side, frame by frame.

    Args:
        panels: the motions, all with the same number of frames.
        camera: the shared camera (default `Camera()`).
        fps: frame rate of the motions.
        render_fps: frame rate of the animation (every ``round(fps / render_fps)``-th frame is drawn).
        progress: show a tqdm bar.

    Returns:
        ``(frames, frame_rate)``: RGB uint8 images (H, W, 3) and the animation's actual frame rate.
    """
    num_frames = _check_panels(panels)
    camera = Camera() if camera is None else camera
    step = max(1, int(round(fps / render_fps)))
    fig = _figure((PANEL_PIXELS * len(panels) / DPI, PANEL_PIXELS / DPI), DPI)
    axes = fig.subplots(1, len(panels), squeeze=False)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=1.0, wspace=0.0)
    ground = _ground(panels)
    artists = [_PanelArtist(ax, panel, camera, ground, fps) for ax, panel in zip(axes[0], panels)]
    for i in range(1, len(panels)):
        fig.add_artist(Line2D([i / len(panels)] * 2, [0.0, 1.0], color="#bbbbbb", linewidth=1.0))
    counter = fig.text(0.5, 0.005, "", ha="center", va="bottom", fontsize=8, color="#333333")
    moving = [counter] + [item for artist in artists for item in (artist.grid, artist.body, artist.caption)]
    for item in moving:
        item.set_animated(True)  # blitting: the static parts are drawn once, the moving ones per frame
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    images = []
    for frame in tqdm(range(0, num_frames, step), desc="rendering", disable=not progress):
        for artist in artists:
            artist.update(frame)
        counter.set_text(f"frame {frame + 1}/{num_frames}   {frame / fps:.1f} s")
        fig.canvas.restore_region(background)
        for item in moving:
            fig.draw_artist(item)
        images.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    return images, fps / step


def save_frame_strip(
    path: str | Path, panels: Sequence[Panel], num_frames: int = 8, camera: Camera | None = None, fps: float = FPS
) -> Path:
    """A static PNG: one row per panel, `num_frames` evenly spaced frames per row, each with time and weight."""
    total = _check_panels(panels)
    camera = Camera() if camera is None else camera
    picks = np.linspace(0, total - 1, num_frames).round().astype(int)
    cell = 1.7
    fig = _figure((cell * num_frames, cell * len(panels) + 0.3), 100)
    axes = fig.subplots(len(panels), num_frames, squeeze=False)
    fig.subplots_adjust(left=0.06, right=1.0, bottom=0.0, top=0.93, wspace=0.0, hspace=0.12)
    ground = _ground(panels)
    for row, panel in zip(axes, panels):
        for ax, frame in zip(row, picks):
            artist = _PanelArtist(ax, panel, camera, ground, fps, strip=True)
            artist.update(int(frame))
            ax.text(0.5, 1.0, f"{frame / fps:.1f} s", transform=ax.transAxes, ha="center", va="bottom", fontsize=8)
            artist.caption.set_text("" if panel.frame_weights is None else f"w = {panel.frame_weights[frame]:.2f}")
        row[0].text(-0.08, 0.5, panel.title, transform=row[0].transAxes, rotation=90, ha="center", va="center",
                    fontsize=10)  # fmt: skip
    return _save(fig, path)


def _figure(size: tuple[float, float], dpi: int) -> Figure:
    """A figure on its own Agg canvas (no pyplot state, no global backend switch)."""
    fig = Figure(figsize=size, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    """Save a figure atomically, in the format of the path's extension."""
    with atomic_output(path) as temporary:
        fig.savefig(temporary, format=Path(path).suffix.lstrip(".") or "png")
    return Path(path)


def plot_weights(path: str | Path, weights: Mapping[str, np.ndarray]) -> Path:
    """Mixing weight of every segment over the denoising steps (paper Fig. 4), one panel per method.

    Args:
        path: the image file (PNG).
        weights: method name -> (steps, K) weights.
    """
    fig = _figure((4.2 * len(weights) + 1.0, 3.2), 100)
    axes = fig.subplots(1, len(weights), squeeze=False, sharey=True)
    for ax, (name, values) in zip(axes[0], weights.items()):
        values = np.asarray(values)
        colors = WEIGHT_COLORMAP(np.linspace(0.0, 1.0, values.shape[1]))
        for k in range(values.shape[1]):
            ax.plot(np.arange(1, len(values) + 1), values[:, k], color=colors[k], label=f"segment {k + 1}")
        ax.set_title(name)
        ax.set_xlabel("denoising step")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("mixing weight w (0 source, 1 target)")
    axes[0, -1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    return _save(fig, path)


def plot_energy(path: str | Path, energy: Mapping[str, np.ndarray]) -> Path:
    """Raw control energy ``sum_k mean(u_k^2)`` per denoising step (paper Fig. 5), one line per method."""
    fig = _figure((5.0, 3.2), 100)
    ax = fig.subplots()
    positive = True
    for name, values in energy.items():
        values = np.asarray(values)
        positive &= bool((values > 0).all())
        ax.plot(np.arange(1, len(values) + 1), values, label=name)
    if positive:
        ax.set_yscale("log")
    ax.set_xlabel("denoising step")
    ax.set_ylabel("control energy")
    ax.set_title("control energy per step")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return _save(fig, path)
