"""``kinsens draw``: the 3-D drawing of a chain and the frames it shows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from kinsens.cli import main
from kinsens.model.chain import load_chain, parse_chain
from kinsens.plots import chain_pose, draw_chain
from kinsens.plots.frames import stage_bodies

EXAMPLE = Path(__file__).parent.parent / "examples" / "xyz_tilt_rot.toml"


def _ry(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_pose_frames_are_the_stack_frames():
    """Stage frames, axes and tool of the example at a configuration, from its geometry written here."""
    chain = load_chain(EXAMPLE)
    q = [0.1, 0.05, 0.01, 0.2, -0.7]
    pose = chain_pose(chain, q)
    z_top = 0.02 + 0.03 + 0.04 + 0.01 + 0.035  # tilt axis height
    np.testing.assert_allclose(pose.frames[0][:3, 3], [0.1, 0, 0.02], atol=1e-15)
    np.testing.assert_allclose(pose.frames[3][:3, 3], [0.1, 0.05, z_top], atol=1e-15)
    np.testing.assert_allclose(pose.frames[3][:3, :3], _ry(0.2), atol=1e-15)
    np.testing.assert_allclose(pose.frames[4][:3, :3], _ry(0.2) @ _rz(-0.7), atol=1e-15)
    np.testing.assert_allclose(pose.tool[:3, 3], [0.1, 0.05, z_top] + _ry(0.2) @ [0, 0, 0.075], atol=1e-15)
    point, d = pose.axes[3]
    np.testing.assert_allclose(d, [0, 1, 0], atol=1e-15)  # tilt about y
    assert abs(point[0] - 0.1) < 1e-15 and abs(point[2] - z_top) < 1e-15
    np.testing.assert_allclose(pose.axes[4][1], _ry(0.2) @ [0, 0, 1], atol=1e-15)


def test_pose_of_a_dh_chain_is_in_the_base_frame():
    """PPPP-Rt-Rz: the tool frame drawn equals the model in the base frame (base_rotation applied)."""
    import sympy

    from kinsens.model.symbolic import derive

    chain = load_chain("PPPP-Rt-Rz")
    q = [0.1, 0.02, 0.01, 0.005, 0.3, 1.0]
    pose = chain_pose(chain, q)
    model = derive(chain).in_base()
    env = {sympy.Symbol(k, real=True): v for k, v in chain.parameters.items()}
    env.update({s: v for s, v in zip(chain.symbols, q)})
    np.testing.assert_allclose(pose.tool[:3, 3], np.array(model.position.xreplace(env), dtype=float).ravel(), atol=1e-14)
    np.testing.assert_allclose(pose.tool[:3, :3], np.array(model.rotation.xreplace(env), dtype=float), atol=1e-14)


@pytest.mark.parametrize("suffix", ["png", "svg", "pdf"])
def test_command_writes_each_format(tmp_path, capsys, suffix):
    out = tmp_path / f"chain.{suffix}"
    assert main(["draw", str(EXAMPLE), "--at", "theta_t=10 deg, d_x=5 cm", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    head = out.read_bytes()[:8]
    assert head.startswith({"png": b"\x89PNG", "svg": b"<?xml", "pdf": b"%PDF"}[suffix])


FIVE_AXES = """
name = "XYZ-cradle"
description = "A 5-axis stack: X, Y, Z, a cradle tilting about x, a goniometer tilting about y."
convention = "stack"

[[stages]]
name = "x_coarse"
joint = "prismatic"
variable = "d_x"
origin = ["0", "0", "25 mm"]
axis = [1, 0, 0]
range = ["-150 mm", "150 mm"]
repeatability = "1 um"

[[stages]]
name = "y_axis"
joint = "prismatic"
variable = "d_y"
origin = ["0", "0", "25 mm"]
axis = [0, 1, 0]
range = ["-100 mm", "100 mm"]
repeatability = "1 um"

[[stages]]
name = "z_lift"
joint = "prismatic"
variable = "d_z"
origin = ["0", "0", "40 mm"]
axis = [0, 0, 1]
range = ["0 mm", "30 mm"]
repeatability = "1 um"

[[stages]]
name = "tilt_about_x"
joint = "revolute"
variable = "theta_tilt_x"
origin = ["0", "0", "40 mm"]
axis = [1, 0, 0]
range = ["-30 deg", "30 deg"]
repeatability = "20 urad"

[[stages]]
name = "tilt_about_y"
joint = "revolute"
variable = "theta_tilt_y"
origin = ["0", "0", "30 mm"]
axis = [0, 1, 0]
range = ["-30 deg", "30 deg"]
repeatability = "20 urad"

[tool]
origin = ["0", "0", "40 mm"]
"""

URDF = Path(__file__).parent / "data" / "urdf" / "ur5_robot.urdf"


@pytest.fixture(scope="module")
def families(tmp_path_factory):
    """The chains drawn: the example, a 5-axis stack, a D-H built-in and a URDF arm imported with the command."""
    folder = tmp_path_factory.mktemp("draw")
    arm = folder / "ur5.toml"
    assert main(["import-urdf", str(URDF), "--tip", "tool0", "--out", str(arm)]) == 0
    return {
        "example": load_chain(EXAMPLE),
        "five-axis": parse_chain(FIVE_AXES, file="five-axis"),
        "dh": load_chain("PPPP-Rt-Rz"),
        "urdf-arm": load_chain(arm),
    }


# configurations off mid-travel, so that tilts and turns show
AT = {
    "example": {"theta_t": 0.26, "theta_r": 0.5},
    "five-axis": {"theta_tilt_x": 0.35, "theta_tilt_y": -0.26},
    "dh": {"theta_t": 0.35},
    "urdf-arm": {"q_shoulder_lift_joint": -1.0, "q_elbow_joint": 1.4},
}
FAMILIES = list(AT)


def _q(chain, at):
    q = [0.5 * (lo + hi) for lo, hi in chain.ranges]
    for name, value in at.items():
        q[chain.variables.index(name)] = value
    return q


@pytest.fixture(scope="module")
def drawn(families):
    """Each family drawn once at its configuration, rendered."""
    out = {}
    for key, chain in families.items():
        fig = draw_chain(chain, _q(chain, AT[key]))
        fig.canvas.draw()
        out[key] = (chain, fig)
    return out


def _labels(ax):
    return [t for t in ax.texts if t.get_gid() == "label"]


def _box(text, renderer):
    e = text.get_window_extent(renderer)
    return np.array([e.x0, e.y0, e.x1, e.y1])


def _meet(a, b):
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


@pytest.mark.parametrize("family", FAMILIES)
def test_two_equal_scale_views_name_every_stage_as_written(drawn, family):
    """An isometric and a top view, equal spans on x, y, z; every stage named ``name (variable)``, verbatim."""
    chain, fig = drawn[family]
    assert [ax.get_title() for ax in fig.axes] == ["isometric view", "top view (down the base z axis)"]
    assert [(ax.elev, ax.azim) for ax in fig.axes][1] == (90.0, -90.0)
    want = {f"{s.name} ({s.variable})" for s in chain.stages} | {"base", "tool"}
    for ax in fig.axes:
        spans = [np.diff(lim)[0] for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
        assert max(spans) - min(spans) < 1e-12 * max(spans)
        labels = _labels(ax)
        assert {t.get_text() for t in labels} == want and len(labels) == len(want)
        for t in labels:  # plain text: an underscore stays an underscore, never a subscript
            assert not t.get_parse_math() and not t.get_usetex() and "$" not in t.get_text()
    title = fig.get_suptitle()
    assert all(s.variable in title for s in chain.stages) and "$" not in title


def test_underscored_names_are_printed_verbatim(drawn):
    """The arm's q_shoulder_pan_joint is a plain-text label, as written (it used to render as q_{shoulderpanjoint})."""
    _, fig = drawn["urdf-arm"]
    texts = [t for t in _labels(fig.axes[0]) if t.get_text() == "shoulder_pan_joint (q_shoulder_pan_joint)"]
    assert len(texts) == 1
    t = texts[0]
    assert t.get_parse_math() is False
    plain = t.get_window_extent(fig.canvas.get_renderer()).width
    t.set_parse_math(True)
    t.set_text("$" + t.get_text() + "$")  # what mathtext would make of it: a different (subscripted) width
    assert abs(t.get_window_extent(fig.canvas.get_renderer()).width - plain) > 1.0


@pytest.mark.parametrize("family", FAMILIES)
def test_labels_apart_and_inside(drawn, family):
    """Names do not meet each other or the tick labels, and lie inside their panel and the figure; no text is clipped."""
    _, fig = drawn[family]
    renderer = fig.canvas.get_renderer()
    page = np.array([0, 0, fig.bbox.width, fig.bbox.height])
    for ax in fig.axes:
        boxes = [_box(t, renderer) for t in _labels(ax)]
        for i, a in enumerate(boxes):
            assert all(not _meet(a, b) for b in boxes[i + 1 :]), _labels(ax)[i].get_text()
        panel = np.array([ax.bbox.x0, ax.bbox.y0, ax.bbox.x1, ax.bbox.y1])
        for a in boxes:
            assert np.all(a[:2] >= panel[:2]) and np.all(a[2:] <= panel[2:])
        ticks = [
            _box(t, renderer)
            for axis in (ax.xaxis, ax.yaxis, ax.zaxis)
            for t in axis.get_ticklabels()
            if t.get_visible() and t.get_text()
        ]
        assert not any(_meet(a, b) for a in boxes for b in ticks)
    texts = [fig._suptitle, *(ax.title for ax in fig.axes), *(t for ax in fig.axes for t in _labels(ax))]
    for t in texts:
        a = _box(t, renderer)
        assert np.all(a[:2] >= page[:2]) and np.all(a[2:] <= page[2:]), t.get_text()


@pytest.mark.parametrize("family", FAMILIES)
def test_every_stage_has_a_body_in_both_views(drawn, family):
    """A solid per stage in each view: a box for a linear stage (with its carriage), a disc for a rotary one."""
    chain, fig = drawn[family]
    for ax in fig.axes:
        gids = {c.get_gid(): c for c in ax.collections}
        for st in chain.stages:
            body = gids[f"body:{st.name}"]
            assert isinstance(body, Poly3DCollection)
            assert len(body.get_paths()) == (6 if st.joint == "prismatic" else 38)
            assert (f"carriage:{st.name}" in gids) == (st.joint == "prismatic")


def test_linear_body_spans_the_travel_and_the_stage_height():
    """The example's x stage: a box 400 mm long (its travel) and 20 mm high (its frame above the base)."""
    chain = load_chain(EXAMPLE)
    pose = chain_pose(chain, [0.1, 0.05, 0.01, 0.0, 0.0])
    x = stage_bodies(chain, pose)[0]
    corners = np.vstack(x.faces)
    np.testing.assert_allclose(corners.min(axis=0)[[0, 2]], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(corners.max(axis=0)[[0, 2]], [0.4, 0.02], atol=1e-12)
    assert x.kind == "box" and stage_bodies(chain, pose)[4].kind == "disc"


def _centre_on_screen(ax, gid):
    """Where the artist tagged *gid* was drawn (pixels): the mean of its projected vertices or points."""
    coll = next(c for c in ax.collections if c.get_gid() == gid)
    if isinstance(coll, Poly3DCollection):
        points = np.vstack([p.vertices for p in coll.get_paths()])
    else:
        points = np.asarray(coll.get_offsets())
    return ax.transData.transform(points[np.isfinite(points).all(axis=1)]).mean(axis=0)


@pytest.mark.parametrize("variable, moves", [("theta_tilt_x", 1), ("theta_tilt_y", 0)])
def test_tilts_about_x_and_y_show_in_both_views(families, variable, moves):
    """Tilting the 5-axis stack moves the tool against the bottom stage in each view; seen from the top,
    a tilt about x moves it along y and a tilt about y along x."""
    chain = families["five-axis"]
    shifts = []
    for value in (0.0, 0.35):
        fig = draw_chain(chain, _q(chain, {variable: value}))
        fig.canvas.draw()
        shifts.append([_centre_on_screen(ax, "tool") - _centre_on_screen(ax, "body:x_coarse") for ax in fig.axes])
    iso, top = (np.asarray(b) - np.asarray(a) for a, b in zip(*shifts))
    assert np.linalg.norm(iso) > 5.0, iso
    assert abs(top[moves]) > 5.0 and abs(top[moves]) > 3 * abs(top[1 - moves]), top


@pytest.mark.parametrize(
    "at, words",
    [
        ("theta_t", "expected var=VALUE"),
        ("nope=1 mm", "unknown variable 'nope'"),
        ("d_x=1 deg", "not a length"),
        ("d_x=1 m", "outside the travel"),
        ("d_x=1 mm,d_x=2 mm", "given twice"),
    ],
)
def test_bad_at_is_one_line(tmp_path, capsys, at, words):
    out = tmp_path / "x.png"
    assert main(["draw", str(EXAMPLE), "--at", at, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err
    assert not out.exists()


def test_bad_suffix(tmp_path, capsys):
    assert main(["draw", str(EXAMPLE), "--out", str(tmp_path / "x.jpg")]) == 2
    assert "must name a .png, .svg or .pdf file" in capsys.readouterr().err
