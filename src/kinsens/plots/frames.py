"""The drawing of ``kinsens draw``: a chain's stages as solids, its frames and joint axes, in two views.

A stage is drawn as a solid in its own colour: a linear stage as a guide box
along its axis, as long as its travel, with a darker carriage where the stage
is; a rotary stage as a disc about its axis with an index mark that turns with
it.  Frames are triads (x red, y green, z blue); each joint's positive sense is
an arrow along a linear axis or a circular arrow about a rotary one (right
hand).  Two panels with equal scale on all axes: an isometric view and a view
from the top (down the base z axis), so that a tilt about x and a tilt about y
both show.  Names are printed as written (plain text, never mathtext) and
placed in screen space next to their solid, clear of each other and of the
tick labels, and inside their panel.

The numbers (frames in the base frame) are :func:`kinsens.model.numeric.chain_pose`'s
:class:`~kinsens.model.numeric.ChainPose`; this module sizes the solids from them and
draws them on a :class:`matplotlib.figure.Figure` with the Agg canvas (nothing is
written here: ``kinsens.cli.draw`` writes the file).
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter
from mpl_toolkits.mplot3d import proj3d
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from kinsens.model.chain import Chain, Stage
from kinsens.model.numeric import ChainPose, chain_pose

__all__ = [
    "StageBody",
    "drawing_scale",
    "stage_bodies",
    "stage_label",
    "place_labels",
    "draw_chain",
    "draw_pose",
]

#: Colours of the stages, in stage order (repeated for long chains).
STAGE_COLORS = ("#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2", "#bcbd22", "#6a3d9a", "#b15928")
#: Colours of a triad's x, y and z axes.
TRIAD_COLORS = ("#d62728", "#2ca02c", "#1f77b4")
#: The two views: title, elevation, azimuth (degrees).
VIEWS = (("isometric view", 26.0, -58.0), ("top view (down the base z axis)", 90.0, -90.0))
_FIGSIZE = (14.0, 7.4)
_DPI = 100
_FONT = 8.0
#: What covering the drawing costs a label, in label heights of distance from its anchor (all of its box covered).
INK_COST = 20.0


# ---------------------------------------------------------------------------
# the solids: one per stage, sized from the drawing's scale


@dataclass(frozen=True)
class StageBody:
    """The solid drawn for one stage (numbers, base frame, m).

    Attributes
    ----------
    stage : str
        Stage name.
    kind : {"box", "disc"}
        A guide box along a linear axis, or a disc about a rotary one.
    faces : tuple of ndarray
        Polygons (k x 3) of the guide box or the disc.
    carriage : tuple of ndarray
        Polygons of the carriage of a linear stage, where the stage is (empty for a disc).
    anchor : ndarray
        The point the stage's name points to: the carriage's or the disc's centre.
    size : float
        The box's width or the disc's radius (m): how large its joint symbol is drawn.
    """

    stage: str
    kind: str
    faces: tuple[np.ndarray, ...]
    carriage: tuple[np.ndarray, ...]
    anchor: np.ndarray
    size: float


def drawing_scale(chain: Chain, pose: ChainPose) -> float:
    """The drawing's scale (m): the largest extent of the frame origins, axis points and linear travels."""
    pts = [np.zeros(3), pose.base[:3, 3], pose.tool[:3, 3]]
    for st, f, (p, d), (a, b) in zip(chain.stages, pose.frames, pose.axes, pose.travel):
        pts += [f[:3, 3], p]
        if st.joint == "prismatic":
            pts += [f[:3, 3] + a * d, f[:3, 3] + b * d]
    span = float(np.max(np.ptp(np.array(pts), axis=0)))
    return span if span > 1e-6 else 0.1


def _box(centre: np.ndarray, frame: np.ndarray, half: Sequence[float]) -> tuple[np.ndarray, ...]:
    """The six faces of a box: *centre*, edges along the columns of *frame* (3 x 3), *half* its sides."""
    quads = []
    for k in range(3):
        i, j = [m for m in range(3) if m != k]
        for side in (-1.0, 1.0):
            ring = []
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                s = np.zeros(3)
                s[k], s[i], s[j] = side, a, b
                ring.append(centre + frame @ (s * np.asarray(half, dtype=float)))
            quads.append(np.array(ring))
    return tuple(quads)


def _perpendiculars(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors making a right-handed frame with the unit vector *d*."""
    helper = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def _disc(centre: np.ndarray, d: np.ndarray, radius: float, thickness: float, n: int = 36) -> tuple[np.ndarray, ...]:
    """A disc (short cylinder) about the unit axis *d*: its side as *n* quads and its two faces."""
    u, v = _perpendiculars(d)
    phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = radius * (np.outer(np.cos(phi), u) + np.outer(np.sin(phi), v))
    low, high = centre - 0.5 * thickness * d + ring, centre + 0.5 * thickness * d + ring
    sides = [np.array([low[k], low[(k + 1) % n], high[(k + 1) % n], high[k]]) for k in range(n)]
    return (low, *sides, high)


def _unit_perpendicular(v: np.ndarray, d: np.ndarray, floor: float = 0.0) -> np.ndarray | None:
    """The part of *v* across the unit vector *d*, made unit; None when it is under *floor* or under 30 % of *v*."""
    w = v - np.dot(v, d) * d
    n = float(np.linalg.norm(w))
    return w / n if n > max(floor, 0.3 * float(np.linalg.norm(v))) else None


def _linear_body(name: str, below: np.ndarray, frame: np.ndarray, p: np.ndarray, d: np.ndarray,
                 travel: tuple[float, float], scale: float) -> StageBody:
    """A linear stage: the guide box along *d* over the travel, the carriage at the stage's frame.

    The box's height is the distance, across the axis, from the frame the stage
    is mounted on (*below*) to the stage's own frame (at least 3 % of the
    scale, at most 20 %); the box hangs below the stage's frame, toward that
    mount.  With no such offset it hangs below the frame along the base z axis
    (or across the axis when the axis is vertical).
    """
    o = frame[:3, 3]
    offset = p - below
    h = _unit_perpendicular(offset, d, 1e-3 * scale)
    height = float(np.linalg.norm(offset - np.dot(offset, d) * d)) if h is not None else 0.0
    if h is None:
        h = _unit_perpendicular(np.array([0.0, 0.0, 1.0]), d)
        h = h if h is not None else _perpendiculars(d)[0]
    height = float(np.clip(height, 0.03 * scale, 0.2 * scale))
    a, b = sorted(travel)
    length = max(b - a, 0.12 * scale)
    width = float(np.clip(0.6 * length, 0.08 * scale, 0.2 * scale))
    axes = np.column_stack([d, h, np.cross(d, h)])
    guide = _box(o + 0.5 * (a + b) * d - 0.5 * height * h, axes, (0.5 * length, 0.5 * height, 0.5 * width))
    run = float(np.clip(0.3 * length, 0.04 * scale, 0.12 * scale))
    centre = o - 0.2 * height * h
    carriage = _box(centre, axes, (0.5 * run, 0.28 * height, 0.56 * width))
    return StageBody(name, "box", guide, carriage, centre, width)


def _rotary_body(name: str, frame: np.ndarray, p: np.ndarray, d: np.ndarray, scale: float) -> StageBody:
    """A rotary stage: a disc about its axis where the axis passes nearest the stage's frame (radius 6 % of the scale)."""
    centre = p + np.dot(frame[:3, 3] - p, d) * d
    radius = 0.06 * scale
    return StageBody(name, "disc", _disc(centre, d, radius, 0.45 * radius), (), centre, radius)


def stage_bodies(chain: Chain, pose: ChainPose, scale: float | None = None) -> tuple[StageBody, ...]:
    """The solid of each stage of *chain* at *pose* (see :class:`StageBody`), sized from *scale* (m).

    *scale* defaults to :func:`drawing_scale`.
    """
    scale = drawing_scale(chain, pose) if scale is None else scale
    out = []
    below = pose.base[:3, 3]
    for st, frame, (p, d), travel in zip(chain.stages, pose.frames, pose.axes, pose.travel):
        if st.joint == "prismatic":
            out.append(_linear_body(st.name, below, frame, p, d, travel, scale))
        else:
            out.append(_rotary_body(st.name, frame, p, d, scale))
        below = frame[:3, 3]
    return tuple(out)


# ---------------------------------------------------------------------------
# drawing in one 3-D panel


def _triad(ax: Any, pose: np.ndarray, size: float, width: float) -> list[np.ndarray]:
    """Axes x, y, z of the frame *pose* as red, green, blue segments of length *size*; returns their ends."""
    o = pose[:3, 3]
    ends = []
    for i, color in enumerate(TRIAD_COLORS):
        e = o + pose[:3, i] * size
        ax.plot(*zip(o, e), color=color, lw=width, solid_capstyle="round", zorder=4)
        ends.append(e)
    return ends


def _arrow(ax: Any, start: np.ndarray, end: np.ndarray, color: str, side: np.ndarray) -> None:
    """A straight arrow from *start* to *end*, barbs in the plane of *side*."""
    ax.plot(*zip(start, end), color=color, lw=2.2, zorder=5)
    back = 0.25 * (end - start)
    for s in (1, -1):
        ax.plot(*zip(end, end - back + s * 0.45 * np.linalg.norm(back) * side), color=color, lw=2.2, zorder=5)


def _joint_symbol(ax: Any, body: StageBody, frame: np.ndarray, d: np.ndarray, color: str) -> list[np.ndarray]:
    """Positive sense of the joint: an arrow along a linear axis, a circular arrow about a rotary one.

    A disc also gets its axis (dash-dotted) and an index mark along the
    frame's x axis (y when x is the axis), which turns with the stage.
    Returns points of the symbol (for keeping names off it).
    """
    c, s = body.anchor, body.size
    u, v = _perpendiculars(d)
    if body.kind == "box":
        start, end = c, c + 1.1 * s * d
        _arrow(ax, start, end, color, u)
        return [start, end]
    ax.plot(*zip(c - 2.2 * s * d, c + 2.2 * s * d), color=color, lw=1.1, ls="-.", zorder=4)
    mark = _unit_perpendicular(frame[:3, 0], d)
    mark = mark if mark is not None else _unit_perpendicular(frame[:3, 1], d)
    top = c + 0.23 * s * d
    ax.plot(*zip(top, top + s * mark), color="black", lw=1.6, zorder=5)
    phi = np.linspace(0.0, np.radians(290), 50)
    centre = c + 0.9 * s * d
    arc = centre + 0.75 * s * (np.outer(np.cos(phi), u) + np.outer(np.sin(phi), v))
    ax.plot(arc[:, 0], arc[:, 1], arc[:, 2], color=color, lw=2.0, zorder=5)
    tangent = -np.sin(phi[-1]) * u + np.cos(phi[-1]) * v
    _arrow(ax, arc[-1] - 0.3 * s * tangent, arc[-1], color, np.cos(phi[-1]) * u + np.sin(phi[-1]) * v)
    return [c - 2.2 * s * d, c + 2.2 * s * d, top + s * mark, *arc[::10]]


def _even(polygons: Sequence[np.ndarray]) -> list[np.ndarray]:
    """The polygons with as many vertices each (the last repeated): mplot3d fills ragged ones with uninitialised numbers."""
    n = max(len(p) for p in polygons)
    return [np.vstack([p, np.repeat(p[-1:], n - len(p), axis=0)]) for p in polygons]


def _draw_body(ax: Any, body: StageBody, color: str, order: float) -> None:
    """The body's guide or disc (translucent) and a linear stage's carriage (darker), tagged ``body:<stage>``.

    *order* (between 1 and 2) is drawn over smaller ones: a stage over the stages it stands on.
    """
    edges = [to_rgba(color, 0.95)] * len(body.faces)
    if body.kind == "disc":  # the side's many quads unoutlined: only the two faces' rims
        edges[1:-1] = [to_rgba(color, 0.0)] * (len(body.faces) - 2)
    guide = Poly3DCollection(_even(body.faces), facecolor=to_rgba(color, 0.22), edgecolors=edges, linewidth=0.8)
    guide.set_gid(f"body:{body.stage}")
    guide.set_zorder(order)
    ax.add_collection3d(guide, autolim=False)
    if body.carriage:
        cart = Poly3DCollection(
            list(body.carriage), facecolor=to_rgba(color, 0.45), edgecolor=to_rgba("black", 0.6), linewidth=0.6
        )
        cart.set_gid(f"carriage:{body.stage}")
        cart.set_zorder(order + 1e-4)
        ax.add_collection3d(cart, autolim=False)


def _links(pose: ChainPose) -> np.ndarray:
    """The polyline of the links: base, then per stage its axis point and its frame, then the tool."""
    pts = [np.zeros(3), pose.base[:3, 3]]
    for f, (p, _) in zip(pose.frames, pose.axes):
        pts += [p, f[:3, 3]]
    return np.array([*pts, pose.tool[:3, 3]])


def _limits(points: np.ndarray, top: bool) -> tuple[np.ndarray, float]:
    """Centre and half-span of a cube holding *points* (for the top view: holding their x-y extent)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    spans = (hi - lo)[:2] if top else hi - lo
    half = 0.5 * max(float(np.max(spans)), 1e-6) * 1.1
    return 0.5 * (lo + hi), half


def _mm(value: float, _pos: Any = None) -> str:
    """Tick label in millimetres, plain text."""
    return f"{value * 1e3:.6g}"


def _dress(ax: Any, title: str, elev: float, azim: float, centre: np.ndarray, half: float, top: bool) -> None:
    """Limits (equal spans), view, tick labels in mm and the panel's title."""
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1), zoom=1.3 if top else 1.05)
    ax.view_init(elev=elev, azim=azim)
    for axis, name in ((ax.xaxis, "x"), (ax.yaxis, "y"), (ax.zaxis, "z")):
        axis.set_major_formatter(FuncFormatter(_mm))
        axis.set_label_text("" if top and name == "z" else f"{name} (mm)", fontsize=8)
    if top:
        ax.set_zticks([])
    ax.tick_params(labelsize=7, pad=1)
    ax.set_title(title, fontsize=10)


def _draw_panel(ax: Any, pose: ChainPose, bodies: Sequence[StageBody], scale: float) -> np.ndarray:
    """Links, solids, joint symbols and frames in one panel; returns the points drawn (base frame)."""
    link = _links(pose)
    ax.plot(link[:, 0], link[:, 1], link[:, 2], color="#555555", lw=3.0, alpha=0.55, solid_capstyle="round", zorder=3)
    drawn = [link]
    drawn.append(np.array(_triad(ax, np.eye(4), 0.13 * scale, 2.4)))
    for k, (body, frame, (_, d)) in enumerate(zip(bodies, pose.frames, pose.axes)):
        color = STAGE_COLORS[k % len(STAGE_COLORS)]
        _draw_body(ax, body, color, 1.0 + k / len(bodies))
        drawn += [*body.faces, *body.carriage, np.array(_joint_symbol(ax, body, frame, d, color))]
        drawn.append(np.array(_triad(ax, frame, 0.08 * scale, 1.4)))
    drawn.append(np.array(_triad(ax, pose.tool, 0.11 * scale, 2.4)))
    ax.scatter(*pose.tool[:3, 3], color="black", s=16, zorder=6, gid="tool")
    return np.vstack(drawn)


# ---------------------------------------------------------------------------
# names: placed in screen space


def _project(ax: Any, points: np.ndarray) -> np.ndarray:
    """Display coordinates (pixels) of 3-D *points* in the drawn panel *ax*."""
    x, y, _ = proj3d.proj_transform(points[:, 0], points[:, 1], points[:, 2], ax.get_proj())
    return ax.transData.transform(np.column_stack([x, y]))


def _candidates(anchor: np.ndarray, size: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Lower-left corners of a *size* box around *anchor*, its near side at growing distances (16 directions), and those distances."""
    r, t = np.meshgrid(step * np.array([1.0, 1.7, 2.6, 3.8, 5.2, 7.0, 9.5, 12.5, 16.0, 21.0]),
                       np.radians(np.arange(0.0, 360.0, 22.5) + 45.0), indexing="ij")
    r, c, s = r.ravel(), np.cos(t).ravel(), np.sin(t).ravel()
    dx = np.where(c > 0.3, 0.0, np.where(c < -0.3, size[0], 0.5 * size[0]))
    dy = np.where(s > 0.3, 0.0, np.where(s < -0.3, size[1], 0.5 * size[1]))
    return np.column_stack([anchor[0] + r * c - dx, anchor[1] + r * s - dy]), r


def _ink_sums(ink: np.ndarray) -> np.ndarray:
    """Summed-area table of a boolean image (rows: pixel y from the bottom), one row and column of zeros in front."""
    out = np.zeros((ink.shape[0] + 1, ink.shape[1] + 1))
    out[1:, 1:] = np.cumsum(np.cumsum(ink, axis=0), axis=1)
    return out


def _ink_fractions(sums: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Share of drawn pixels inside each box (rows x0, y0, x1, y1), from the summed-area table *sums*."""
    h, w = sums.shape[0] - 1, sums.shape[1] - 1
    x0, x1 = (np.clip(np.rint(boxes[:, k]), 0, w).astype(int) for k in (0, 2))
    y0, y1 = (np.clip(np.rint(boxes[:, k]), 0, h).astype(int) for k in (1, 3))
    area = (x1 - x0) * (y1 - y0)
    drawn = sums[y1, x1] - sums[y0, x1] - sums[y1, x0] + sums[y0, x0]
    return np.where(area > 0, drawn / np.maximum(area, 1), 0.0)


def _costs(corners: np.ndarray, dist: np.ndarray, size: np.ndarray, anchor: np.ndarray, taken: np.ndarray,
           sums: np.ndarray | None, weight: float, pad: float) -> np.ndarray:
    """Cost of each spot (rows of *corners*): distance to the anchor plus *weight* times the ink covered; inf where blocked."""
    boxes = np.column_stack([corners - pad, corners + size + pad])
    blocked = (
        (boxes[:, None, 0] < taken[None, :, 2])
        & (taken[None, :, 0] < boxes[:, None, 2])
        & (boxes[:, None, 1] < taken[None, :, 3])
        & (taken[None, :, 1] < boxes[:, None, 3])
    ).any(axis=1)
    near = np.clip(anchor, corners, corners + size)
    cost = np.maximum(dist, np.linalg.norm(near - anchor, axis=1))
    if sums is not None:
        cost = cost + weight * _ink_fractions(sums, boxes)
    return np.where(blocked, np.inf, cost)


def place_labels(
    anchors: np.ndarray,
    sizes: np.ndarray,
    bounds: np.ndarray,
    obstacles: np.ndarray,
    ink: np.ndarray | None = None,
    pad: float = 3.0,
) -> np.ndarray:
    """Lower-left corners of label boxes near their anchors, clear of each other and of *obstacles*, inside *bounds*.

    A greedy placement in screen space: label after label, the cheapest free
    spot around its anchor at growing distances (16 directions), where the
    cost is the distance from the anchor to the box plus, for a box over the
    drawing, up to :data:`INK_COST` label heights (by the share of *ink* it
    covers); when no spot of the rings is free, the cheapest free spot of a
    grid over *bounds*.  Every box is kept inside *bounds*.

    Parameters
    ----------
    anchors : ndarray (n, 2)
        What each label names (pixels).
    sizes : ndarray (n, 2)
        Width and height of each label (pixels).
    bounds : ndarray (4,)
        x0, y0, x1, y1 the labels must stay inside (pixels).
    obstacles : ndarray (m, 4)
        Boxes x0, y0, x1, y1 no label may meet (tick labels, ...).
    ink : ndarray (rows, columns) of bool, optional
        Drawn pixels (row = pixel y from the bottom), which a label should rather not cover.
    pad : float
        Clearance kept around every label (pixels).

    Returns
    -------
    ndarray (n, 2)
        Lower-left corners; a label with no free spot at all is put at its anchor (inside *bounds*).
    """
    taken = np.asarray(obstacles, dtype=float).reshape(-1, 4)
    sums = _ink_sums(ink) if ink is not None else None
    out = np.zeros((len(anchors), 2))
    step = float(np.median(sizes[:, 1])) if len(sizes) else 10.0
    for i, (anchor, size) in enumerate(zip(np.asarray(anchors, float), np.asarray(sizes, float))):
        lo = bounds[:2] + pad
        hi = np.maximum(lo, bounds[2:] - size - pad)
        ring, dist = _candidates(anchor, size, step)
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 48), np.linspace(lo[1], hi[1], 48))
        for corners, d in ((ring, dist), (np.column_stack([gx.ravel(), gy.ravel()]), np.zeros(gx.size))):
            corners = np.clip(corners, lo, hi)
            cost = _costs(corners, d, size, anchor, taken, sums, INK_COST * step, pad)
            if np.isfinite(cost.min()):
                out[i] = corners[int(np.argmin(cost))]
                break
        else:
            out[i] = np.clip(anchor, lo, hi)
        taken = np.vstack([taken, [*(out[i] - pad), *(out[i] + size + pad)]])
    return out


def _ink(fig: Figure) -> np.ndarray:
    """Drawn pixels of the rendered *fig* (dark or coloured; not the white, grey panes and grid), rows from the bottom."""
    rgb = np.asarray(fig.canvas.buffer_rgba())[::-1, :, :3].astype(int)
    return (rgb.max(axis=2) - rgb.min(axis=2) > 60) | (rgb.max(axis=2) < 110)


def _obstacles(ax: Any, renderer: Any) -> np.ndarray:
    """Boxes (pixels) of the panel's tick labels and axis labels."""
    boxes = []
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        for t in [*axis.get_ticklabels(), axis.label]:
            if t.get_visible() and t.get_text():
                e = t.get_window_extent(renderer)
                boxes.append([e.x0, e.y0, e.x1, e.y1])
    return np.array(boxes).reshape(-1, 4)


def _label_panel(ax: Any, items: Sequence[tuple[str, np.ndarray, str]], ink: np.ndarray) -> None:
    """Names (text, 3-D anchor, colour) placed next to their anchors in the drawn panel *ax*, with leader lines."""
    fig = ax.get_figure()
    renderer = fig.canvas.get_renderer()
    texts = []
    for text, _, color in items:
        t = ax.text2D(0, 0, text, transform=ax.transAxes, color=color, fontsize=_FONT, fontweight="bold",
                      ha="left", va="bottom", zorder=20, parse_math=False, usetex=False, gid="label")
        t.set_bbox({"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none", "alpha": 0.75})
        texts.append(t)
    sizes = np.array([[e.width, e.height] for e in (t.get_window_extent(renderer) for t in texts)]).reshape(-1, 2)
    anchors = _project(ax, np.array([a for _, a, _ in items]))
    b = ax.bbox
    corners = place_labels(anchors, sizes, np.array([b.x0, b.y0, b.x1, b.y1]), _obstacles(ax, renderer), ink)
    to_axes = ax.transAxes.inverted()
    for t, corner, size, anchor, (_, _, color) in zip(texts, corners, sizes, anchors, items):
        t.set_position(to_axes.transform(corner))
        near = np.clip(anchor, corner, corner + size)
        if np.linalg.norm(near - anchor) > 4.0:
            ends = to_axes.transform(np.array([anchor, near]))
            ax.add_artist(Line2D(ends[:, 0], ends[:, 1], transform=ax.transAxes, color=color, lw=0.7, alpha=0.8, zorder=19))
            ax.add_artist(Line2D(ends[:1, 0], ends[:1, 1], transform=ax.transAxes, color=color, marker="o", ms=2.5, zorder=19))


# ---------------------------------------------------------------------------
# the figure


def stage_label(stage: Stage) -> str:
    """A stage's name on the drawing, as written: ``name (variable)``."""
    return f"{stage.name} ({stage.variable})"


def _value_text(stage: Stage, value: float) -> str:
    """``variable = value`` in degrees or millimetres, plain text."""
    if stage.dimension == "angle":
        return f"{stage.variable} = {np.degrees(value):.1f} deg"
    return f"{stage.variable} = {value * 1e3:.1f} mm"


def _title(fig: Figure, chain: Chain, pose: ChainPose) -> int:
    """The chain's name and joint values, wrapped to the figure's width, and the legend, as plain text; returns its lines."""
    chars = int(fig.get_figwidth() * 72 / (0.62 * 10))  # characters of a 10-point line across the figure
    values = ", ".join(_value_text(st, v) for st, v in zip(chain.stages, pose.q))
    lines = textwrap.wrap(f"{chain.name} at {values}", chars)
    lines.append("frames: x red, y green, z blue; boxes: linear stages over their travel (carriage darker), "
                 "discs: rotary stages (black index mark); arrows: positive sense (right hand)")
    fig.suptitle("\n".join(lines), fontsize=10, parse_math=False, usetex=False, y=0.995, va="top")
    return len(lines)


def draw_chain(chain: Chain, q: Sequence[float] | None = None) -> Figure:
    """A drawing of *chain* at *q*: its stages as solids, the base, stage and tool frames, in two views.

    Left an isometric view, right the view from the top (down the base z
    axis), each with equal scale on its three axes (ticks in mm).  A linear
    stage is a box along its axis over its travel (its carriage darker), a
    rotary stage a disc about its axis; each is named ``name (variable)``
    as written, next to its solid, the names kept apart and inside the panel.

    Parameters
    ----------
    chain : Chain
    q : sequence of float, optional
        Joint values, stage order (m, rad); default mid-travel.

    Returns
    -------
    matplotlib.figure.Figure
        Text artists of the names carry the gid ``"label"``; each stage's solid
        is a ``Poly3DCollection`` with the gid ``"body:<stage name>"``.
    """
    return draw_pose(chain, chain_pose(chain, q))


def draw_pose(chain: Chain, pose: ChainPose) -> Figure:
    """The drawing of :func:`draw_chain` from frames already computed.

    Parameters
    ----------
    chain : Chain
        The chain *pose* was computed for (its stages' names, joints and travels).
    pose : ChainPose
        From :func:`kinsens.model.numeric.chain_pose` (base frame, m, rad).

    Returns
    -------
    matplotlib.figure.Figure
        As :func:`draw_chain` describes it.
    """
    scale = drawing_scale(chain, pose)
    bodies = stage_bodies(chain, pose, scale)
    fig = Figure(figsize=_FIGSIZE, dpi=_DPI)
    FigureCanvasAgg(fig)
    top = 0.905 - 0.02 * _title(fig, chain, pose)  # the panels' top: under the title and the panels' own titles
    items = [("base", np.zeros(3), "black")]
    colors = [STAGE_COLORS[k % len(STAGE_COLORS)] for k in range(len(bodies))]
    items += [(stage_label(st), b.anchor, c) for st, b, c in zip(chain.stages, bodies, colors)]
    items.append(("tool", pose.tool[:3, 3], "black"))
    panels = []
    for col, (title, elev, azim) in enumerate(VIEWS):
        ax = fig.add_axes((0.005 + 0.5 * col, 0.01, 0.49, top - 0.01), projection="3d", proj_type="ortho", computed_zorder=False)
        points = _draw_panel(ax, pose, bodies, scale)
        centre, half = _limits(points, top=col == 1)
        _dress(ax, title, elev, azim, centre, half, top=col == 1)
        panels.append(ax)
    fig.canvas.draw()  # fixes the projections: names are placed in screen space, off the drawn pixels
    ink = _ink(fig)
    for ax in panels:
        _label_panel(ax, items, ink)
    return fig
