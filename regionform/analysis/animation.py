"""Animations of a run: the swarm following its region, as a GIF (Pillow) or an MP4 (ffmpeg).

Frames are taken at the playback speed: at ``speed`` simulated seconds per second of video
and ``fps`` frames per second, one frame every ``speed / fps`` simulated seconds (the output
nearest that time). Only the moving artists are redrawn for each frame (matplotlib's
blitting): the axes, grid, path trace and legend are drawn once. GIF frames share one
palette, made from the first frame, so each frame is quantised by a table lookup.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..errors import RegionformError
from .plots import _pyplot, _write_replacing, region_outline

DEFAULT_FPS = 20
DEFAULT_SPEED = 1.0  # simulated seconds per second of video
FIGURE_WIDTH, DPI = 7.0, 90  # 630 pixels wide


def frame_indices(time, fps: float, speed: float) -> np.ndarray:
    """Output indices of the frames: one every ``speed / fps`` simulated seconds, and the end."""
    time = np.asarray(time, dtype=float)
    step = speed / fps
    wanted = time[0] + np.arange(int(np.floor((time[-1] - time[0]) / step + 1e-9)) + 1) * step
    if time[-1] - wanted[-1] > 1e-9 * max(1.0, abs(time[-1])):
        wanted = np.append(wanted, time[-1])
    k = np.clip(np.searchsorted(time, wanted), 1, len(time) - 1) if len(time) > 1 else np.zeros(len(wanted), int)
    nearer = np.where(np.abs(time[k - 1] - wanted) <= np.abs(time[k] - wanted), k - 1, k) if len(time) > 1 else k
    return np.unique(nearer)


def animate(result, path, fps: int = DEFAULT_FPS, speed: float = DEFAULT_SPEED, progress: bool = False) -> Path:
    """Write the animation of ``result`` to ``path`` (.gif or .mp4) and return the path."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise RegionformError(f"{path}: animation must be .gif or .mp4")
    if not fps > 0 or not speed > 0 or not np.isfinite(speed):
        raise RegionformError(f"--fps and --speed must be positive, got fps = {fps}, speed = {speed}")
    plt = _pyplot()
    from matplotlib import animation as mpl_animation

    if suffix == ".mp4" and not mpl_animation.writers.is_available("ffmpeg"):
        raise RegionformError("writing MP4 needs ffmpeg on PATH; write a .gif instead")
    frames = frame_indices(result.time, fps, speed)
    scene = _Scene(plt, result, speed)
    bar = _frame_bar(len(frames), progress)
    try:
        if suffix == ".gif":
            return _write_replacing(scene.fig, path, lambda tmp: _write_gif(scene, frames, fps, tmp, bar))
        writer = mpl_animation.FFMpegWriter(fps=fps)

        def write_mp4(tmp):
            with writer.saving(scene.fig, str(tmp), dpi=DPI):
                for k in frames:
                    scene.draw(k)
                    writer.grab_frame()
                    if bar is not None:
                        bar.update()

        return _write_replacing(scene.fig, path, write_mp4)
    finally:
        if bar is not None:
            bar.close()


def _frame_bar(total: int, wanted: bool):
    if not wanted or not sys.stderr.isatty():
        return None  # no bar in logs and pipes, as for runs
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="animating", leave=False, file=sys.stderr)


class _Scene:
    """The figure of one animation: static parts drawn once, moving artists updated per frame."""

    def __init__(self, plt, result, speed: float):
        from matplotlib.lines import Line2D

        self.result, sc = result, result.scenario
        pos = result.positions[..., :2]
        self.external = getattr(result, "reference", None)
        trace = (sc.path.sample(result.time)[0] if self.external is None else np.asarray(self.external))[:, :2]
        both = np.concatenate([pos.reshape(-1, 2), trace])
        lo, hi = both.min(axis=0) - 1.0, both.max(axis=0) + 1.0
        aspect = (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-9)
        self.fig, ax = plt.subplots(figsize=(FIGURE_WIDTH, float(np.clip(FIGURE_WIDTH * aspect * 0.8, 3.0, 9.0)) + 0.9),
                                    dpi=DPI, constrained_layout=True)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.plot(trace[:, 0], trace[:, 1], "--", color="0.6", lw=1)
        ax.set_title(f"{sc.name}: {result.n_robots} robots, region '{sc.region.shape}' - playback {speed:g}x "
                     f"({speed:g} s of simulation per second)", fontsize=9)
        n_loops = len(region_outline(sc, result.time[0], xo=self._reference(0)))
        self.lines = [ax.plot([], [], color="C0", lw=1.3, animated=True)[0] for _ in range(n_loops)]
        self.dots = ax.plot([], [], "o", ms=3, color="C1", animated=True)[0]
        self.gone = ax.plot([], [], "x", ms=3.5, color="0.55", animated=True)[0]
        self.centre = ax.plot([], [], "+", ms=8, color="C0", animated=True)[0]
        self.clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=10, animated=True,
                             bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.85))
        handles = [Line2D([], [], ls="--", color="0.6", lw=1, label="path of the region's centre x_o(t)"),
                   Line2D([], [], color="C0", lw=1.3, marker="+", ms=8, label="region outline, x_o(t)"),
                   Line2D([], [], ls="", marker="o", ms=4, color="C1", label="robots"),
                   Line2D([], [], ls="", marker="x", ms=4, color="0.55", label="inactive robots")]
        self.fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize=8, frameon=False)
        self.ax = ax
        self.fig.canvas.draw()  # the static parts, once
        self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def _reference(self, k):
        return None if self.external is None else self.external[k]

    def draw(self, k) -> None:
        """Frame ``k``: the moving artists over the saved background, blitted into the canvas."""
        result, canvas = self.result, self.fig.canvas
        t = result.time[k]
        xo = result.scenario.path(t)[0] if self.external is None else self.external[k]
        for line, outline in zip(self.lines, region_outline(result.scenario, t, xo=self._reference(k))):
            line.set_data(outline[:, 0], outline[:, 1])
        act, pos = result.active[k], result.positions[k]
        self.dots.set_data(pos[act, 0], pos[act, 1])
        self.gone.set_data(pos[~act, 0], pos[~act, 1])
        self.centre.set_data([xo[0]], [xo[1]])
        self.clock.set_text(f"t = {t:5.2f} s   {int(act.sum())} active")
        canvas.restore_region(self.background)
        for artist in (*self.lines, self.dots, self.gone, self.centre, self.clock):
            self.ax.draw_artist(artist)
        canvas.blit(self.fig.bbox)

    def rgb(self) -> np.ndarray:
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3]


def _write_gif(scene, frames, fps, tmp, bar) -> None:
    from PIL import Image

    images, palette = [], None
    for k in frames:
        scene.draw(k)
        image = Image.fromarray(scene.rgb())
        if palette is None:  # the first frame has every colour of the figure: one palette for all
            palette = image.quantize(colors=64, method=Image.Quantize.MEDIANCUT)
        images.append(image.quantize(palette=palette, dither=Image.Dither.NONE))
        if bar is not None:
            bar.update()
    duration = max(int(round(1000 / fps)), 20)  # ms per frame (GIF counts in 10 ms)
    images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0)
