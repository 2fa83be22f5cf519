"""docs/figures/unicycle_limits.png: V_p, violation and paths of the two unicycle ring scenarios.

    python examples/unicycle_limits_figure.py [OUT.png]
"""

import math
import sys

import numpy as np

from regionform import load_scenario, simulate


def limits_figure(path, loose="unicycle_ring", tight="unicycle_tight") -> None:
    """docs/figures/unicycle_limits.png: the two ring scenarios' V_p, violation and paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [(name, simulate(load_scenario(name), "engine")) for name in (loose, tight)]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for name, result in runs:
        sc = result.scenario
        label = f"{name}: v_max {sc.theta[0, 1]:g} m/s, w_max {sc.theta[0, 2]:g} rad/s"
        axes[0].semilogy(result.time, np.maximum(result.metrics["V"], 1e-12), label=label)
        axes[1].semilogy(result.time, np.maximum(result.metrics["max_violation"], 1e-6), label=label)
    for ax, title in zip(axes[:2], ("V_p (potential part of eq. 22)", "largest distance outside the region [m]")):
        ax.set_xlabel("t [s]")
        ax.set_title(title)
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    axes[1].axhline(0.02, color="k", lw=0.8, ls=":")
    result = runs[1][1]
    pos = result.positions
    axes[2].plot(pos[:, :, 0], pos[:, :, 1], lw=0.5, color="0.6")
    axes[2].plot(pos[-1, :, 0], pos[-1, :, 1], "o", ms=3, color="C1")
    heading = result.headings[-1]
    axes[2].quiver(pos[-1, :, 0], pos[-1, :, 1], np.cos(heading), np.sin(heading), color="C1", scale=30, width=0.003)
    angles = np.linspace(0.0, 2.0 * math.pi, 200)
    region = result.scenario.raw["region"]
    xo = result.scenario.path(result.time[-1])[0]
    for radius in (region["r1"], region["r2"]):
        axes[2].plot(xo[0] + radius * np.cos(angles), xo[1] + radius * np.sin(angles), "k", lw=1)
    axes[2].set_aspect("equal")
    axes[2].set_title(f"{runs[1][0]}: paths of p, final headings (t = {result.time[-1]:g} s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    limits_figure(sys.argv[1] if len(sys.argv) > 1 else "docs/figures/unicycle_limits.png")
