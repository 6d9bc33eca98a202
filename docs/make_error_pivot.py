"""Draw docs/error_pivot.png: where a stage's angular error motion turns everything above it.

A linear stage (side view): its frame's origin O on the carriage, a pivot P lower down (for example
the guideway's centre of stiffness), and the tool point T above.  A small pitch ``ry`` about P moves
T by ``ry x (T - P)``: the Abbe arm is |T - P|, not |T - O|.  The error transform is
``Trans(p) Trans(dx, dy, dz) Rot(rx, ry, rz) Trans(-p)`` in the stage's frame.
Run: python docs/make_error_pivot.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch, Rectangle


def _rotated(points: np.ndarray, centre: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[c, -s], [s, c]])
    return (points - centre) @ r.T + centre


def main(out: Path) -> None:
    fig = Figure(figsize=(10, 6.0), dpi=100)
    FigureCanvasAgg(fig)
    angle = np.deg2rad(6.0)  # exaggerated for the drawing
    for k, (title, pivot) in enumerate(
        (("pivot at the frame's origin (default)", np.array([0.0, 0.0])), ("error_pivot = [0, 0, -30 mm]", np.array([0.0, -3.0])))
    ):
        ax = fig.add_subplot(1, 2, k + 1)
        ax.add_patch(Rectangle((-6, -5), 12, 1.2, facecolor="0.85", edgecolor="0.4"))  # guideway
        ax.text(-5.8, -4.6, "guideway", fontsize=9)
        carriage = np.array([[-2.0, -3.8], [2.0, -3.8], [2.0, 0.0], [-2.0, 0.0]])
        tower = np.array([[-0.4, 0.0], [0.4, 0.0], [0.4, 6.0], [-0.4, 6.0]])
        tool = np.array([0.0, 6.0])
        origin = np.array([0.0, 0.0])
        for shape in (carriage, tower):
            ax.fill(*shape.T, facecolor="tab:olive", alpha=0.25, edgecolor="0.3")
            moved = _rotated(shape, pivot, -angle)
            ax.fill(*moved.T, facecolor="none", edgecolor="tab:red", linestyle="--")
        moved_tool = _rotated(tool[None], pivot, -angle)[0]
        ax.plot(*origin, "ks")
        ax.annotate("O = P" if k == 0 else "O  (stage frame)", origin, xytext=(0.6, 0.3), fontsize=9)
        ax.plot(*pivot, "o", color="tab:blue", markersize=8)
        if k:
            ax.annotate("P  (pivot)", pivot, xytext=(pivot[0] + 0.6, pivot[1] - 0.7), color="tab:blue", fontsize=9)
        ax.plot(*tool, "k^")
        ax.annotate("T  (tool)", tool, xytext=(-2.6, 6.2), fontsize=9)
        ax.plot(*moved_tool, "^", color="tab:red")
        ax.add_patch(FancyArrowPatch(tool, moved_tool, arrowstyle="-|>", mutation_scale=12, color="tab:red"))
        ax.plot(*np.array([pivot, tool]).T, color="tab:blue", linewidth=1, linestyle=":")
        arm = np.linalg.norm(tool - pivot)
        ax.text(2.4, 3.6, f"Abbe arm\n|T - P| = {arm * 10:.0f} mm\n|dT| = ry |T - P|", color="tab:blue", fontsize=9)
        ax.set_title(title, fontsize=10)
        ax.set_xlim(-6.5, 6.5)
        ax.set_ylim(-5.5, 7.5)
        ax.set_aspect("equal")
        ax.set_xlabel("x (the stage's motion)")
        ax.set_ylabel("z")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("A pitch ry of a linear stage turns everything above it about the pivot (dashed: moved, exaggerated)", fontsize=10)
    fig.subplots_adjust(left=0.04, right=0.98, top=0.88, bottom=0.06, wspace=0.08)
    fig.savefig(out)


if __name__ == "__main__":
    main(Path(__file__).with_name("error_pivot.png"))
