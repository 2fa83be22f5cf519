"""`regionform animate` of a 6 s, 50-robot ring at the default frame rate: the blitted writer
against the previous one (matplotlib's FuncAnimation + PillowWriter redrawing the whole figure
for every output point, up to 400 frames), measured in one run. Prints JSON.

    python benchmarks/animate.py
"""

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from regionform.analysis.animation import animate
from regionform.sim.master import simulate
from regionform.analysis.plots import _pyplot, region_outline
from regionform.scenario.core import load_scenario


def previous_animate(result, path, fps=20, max_frames=400):
    """The writer this project had before: every frame a full draw through FuncAnimation."""
    plt = _pyplot()
    from matplotlib import animation

    sc, pos = result.scenario, result.positions
    frames = np.unique(np.linspace(0, len(result.time) - 1, min(max_frames, len(result.time))).round().astype(int))
    lo, hi = pos[..., :2].reshape(-1, 2).min(axis=0) - 1.0, pos[..., :2].reshape(-1, 2).max(axis=0) + 1.0
    fig, ax = plt.subplots(figsize=(8, 8 * (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-9) + 0.5))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    lines = [ax.plot([], [], color="C0")[0] for _ in region_outline(sc, result.time[0])]
    dots = ax.plot([], [], "o", ms=3, color="C1")[0]

    def draw(k):
        for line, outline in zip(lines, region_outline(sc, result.time[k])):
            line.set_data(outline[:, 0], outline[:, 1])
        dots.set_data(pos[k, :, 0], pos[k, :, 1])
        return [*lines, dots]

    animation.FuncAnimation(fig, draw, frames=frames).save(path, writer=animation.PillowWriter(fps=fps))
    plt.close(fig)


def main():
    result = simulate(load_scenario("ring", overrides={"robots.count": 50, "simulation.stop_time": 6.0}), "engine")
    timings = {}
    with tempfile.TemporaryDirectory() as folder:
        for name, write in (("blitted", lambda p: animate(result, p)), ("previous", lambda p: previous_animate(result, p))):
            started = time.perf_counter()
            write(Path(folder) / f"{name}.gif")
            timings[name] = time.perf_counter() - started
    print(json.dumps({"case": "ring, 50 robots, 6 s, default 20 fps (GIF)", "seconds": timings,
                      "speedup": timings["previous"] / timings["blitted"], "target_seconds": 10.0}, indent=2))


if __name__ == "__main__":
    main()
