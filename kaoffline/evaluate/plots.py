"""The paper's pictures (Figs. 16-17): success and failure dot maps of goal positions on the table
with the near/far boundary, and the histogram of final object-goal distance of failures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kaoffline.envs.zones import REACH_Y, reach_x
from kaoffline.plotting import pyplot as _plt


def draw_boundary(ax) -> None:
    # through the measured points themselves: a resampled line would cut the kinks of the table
    ys = np.concatenate([[REACH_Y[0] - 0.1], REACH_Y, [REACH_Y[-1] + 0.1]])
    ax.plot(reach_x(ys), ys, "k--", lw=1, label="arm's reach (near | far)")


def dot_map(ax, goals: np.ndarray, mask: np.ndarray, color: str, title: str, xlim=None, ylim=None) -> None:
    ax.scatter(goals[mask, 0], goals[mask, 1], s=6, c=color, alpha=0.7)
    draw_boundary(ax)
    ax.set(xlabel="goal x (m)", ylabel="goal y (m)", title=f"{title} ({int(mask.sum())})", aspect="equal")
    if xlim:
        ax.set_xlim(*xlim)
    if ylim:
        ax.set_ylim(*ylim)


def _limits(goals: np.ndarray):
    pad = 0.05
    return (
        (min(goals[:, 0].min(), reach_x(0.75) - 0.1) - pad, goals[:, 0].max() + pad),
        (goals[:, 1].min() - pad, goals[:, 1].max() + pad),
    )


def save_dot_maps(goals: np.ndarray, success: np.ndarray, path: Path, title: str = "") -> None:
    """Success (blue) and failure (red) dot maps side by side, one PNG."""
    plt = _plt()
    xlim, ylim = _limits(goals)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    dot_map(axes[0], goals, success, "tab:blue", f"{title} success".strip(), xlim, ylim)
    dot_map(axes[1], goals, ~success, "tab:red", f"{title} failure".strip(), xlim, ylim)
    axes[0].legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def save_distance_histogram(final_distance: np.ndarray, success: np.ndarray, path: Path, title: str = "") -> None:
    plt = _plt()
    d = final_distance[~success]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    if len(d):
        ax.hist(
            d, bins=np.linspace(0, max(0.6, float(d.max())), 31), weights=np.full(len(d), 1 / len(d)), color="tab:red"
        )
    ax.axvline(0.05, color="k", ls=":", lw=1, label="success threshold 5 cm")
    ax.set(
        xlabel="final object-goal distance (m)",
        ylabel="relative frequency",
        title=f"{title} failures ({len(d)})".strip(),
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
