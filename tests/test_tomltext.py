"""The one TOML writer (kinsens.core.tomltext), and every chain file written with it loads back."""

from __future__ import annotations

import datetime
import json
import math
import tomllib

import pytest

from kinsens.core.tomltext import toml_array, toml_key, toml_string, toml_value

#: Every control character, DEL, quotes, backslashes, non-ASCII (accents, CJK, an emoji, a C1 control, U+2028).
HOSTILE = "".join(chr(c) for c in range(0x20)) + '\x7f "q" \\ \\n \'s\' caf\u00e9 \u4e2d\u6587 \U0001f600 \x85 \u2028 end'


def _loads(value_text: str):
    return tomllib.loads(f"v = {value_text}\n")["v"]


@pytest.mark.parametrize("code", range(0x80))
def test_every_ascii_character_round_trips(code):
    text = f"a{chr(code)}b"
    assert _loads(toml_string(text)) == text


def test_escapes_are_json_s_plus_delete():
    # the writers used json.dumps(ensure_ascii=False) before: the same bytes, except U+007F, which TOML refuses raw
    for code in [*range(0x80), 0x85, 0xE9, 0x2028, 0x1F600]:
        text = chr(code)
        expected = json.dumps(text, ensure_ascii=False) if code != 0x7F else '"\\u007f"'
        assert toml_string(text) == expected, hex(code)
    assert "\x7f" not in toml_string(HOSTILE)
    assert _loads(toml_string(HOSTILE)) == HOSTILE


def test_keys_bare_when_they_can_be():
    assert toml_key("l2") == "l2" and toml_key("all-fine") == "all-fine" and toml_key("x_1") == "x_1"
    for key in ("tilt.rx", "a b", "", "caf\u00e9", HOSTILE):
        written = toml_key(key)
        assert written.startswith('"')
        assert tomllib.loads(f"{written} = 1\n") == {key: 1}


def test_values_round_trip():
    values = [
        True, False, 0, -7, 10**18, 1.5, -0.0, 1e-300, 1e16, 6.02e23, "x", HOSTILE, [], [1, "a", [2.5]],
        {"ry": "25 urad", "a b": [1, 2], "n": {"m": True}},
        datetime.date(1979, 5, 27), datetime.time(7, 32, 0, 999999),
        datetime.datetime(1979, 5, 27, 7, 32), datetime.datetime(1979, 5, 27, 7, 32, tzinfo=datetime.timezone.utc),
    ]
    for v in values:
        assert _loads(toml_value(v)) == v, v
    assert toml_array(["a", 1]) == '["a", 1]'
    assert math.isnan(_loads(toml_value(float("nan"))))
    assert _loads(toml_value(float("inf"))) == math.inf and _loads(toml_value(-math.inf)) == -math.inf
    with pytest.raises(TypeError):
        toml_value(None)


# ---------------------------------------------------------------------------
# every chain file kinsens writes holds any description


def _chain_text(description: str) -> str:
    return (
        f'name = "hostile"\ndescription = {toml_string(description)}\nconvention = "stack"\n'
        '[parameters]\nh = "20 mm"\n'
        '[[stages]]\nname = "x"\njoint = "prismatic"\nvariable = "d_x"\norigin = ["0", "0", "h"]\naxis = [1, 0, 0]\n'
        'range = ["0 mm", "100 mm"]\nrepeatability = "1 um"\n'
        '[[stages]]\nname = "rot"\njoint = "revolute"\nvariable = "theta"\naxis = [0, 0, 1]\n'
        'range = ["-180 deg", "180 deg"]\nrepeatability = "10 urad"\n'
        '[scenarios]\n"all-of-it" = ["x", "rot"]\n'
    )


def test_dh_out_writes_a_description_that_loads_back(tmp_path, run_cli):
    src = tmp_path / "hostile.toml"
    src.write_text(_chain_text(HOSTILE), encoding="utf-8")
    status, out, err = run_cli("dh", str(src), "--out", str(tmp_path / "dh.toml"))
    assert status == 0, err
    written = (tmp_path / "dh.toml").read_text(encoding="utf-8")
    assert "\x7f" not in written
    assert tomllib.loads(written)["description"] == HOSTILE


def test_the_chain_writer_writes_any_description(tmp_path):
    from kinsens.model.chain import parse_chain
    from kinsens.model.chain.writer import dh_chain_toml, stack_chain_toml
    from kinsens.model.dh import dh_table

    chain = parse_chain(_chain_text("plain"), file="hostile.toml")
    text = dh_chain_toml(chain, dh_table(chain, "standard"), description=HOSTILE)
    assert tomllib.loads(text)["description"] == HOSTILE
    assert parse_chain(text, file="dh.toml").description == HOSTILE
    stages = [
        {"name": st.name, "joint": st.joint, "variable": st.variable, "axis": st.axis,
         "placement": st.placement.xreplace(chain.exact_values()),  # a stack file of numbers, as import-urdf writes
         "range": st.range, "repeatability": st.repeatability}
        for st in chain.stages
    ]
    text = stack_chain_toml("hostile", HOSTILE, stages, None)
    assert tomllib.loads(text)["description"] == HOSTILE
    assert parse_chain(text, file="stack.toml").description == HOSTILE


def test_import_urdf_writes_a_robot_name_of_any_characters(tmp_path, run_cli):
    from kinsens.model.urdf import parse_urdf

    # XML 1.0 holds DEL, C1 controls and any non-ASCII as they are; tab, newline and return as references
    robot = 'r\x7fo&quot;b\\o&#9;t&#10;&#13; caf\u00e9 \u4e2d \U0001f600 \x85'
    urdf = (
        f'<?xml version="1.0"?>\n<robot name="{robot}">\n  <link name="base"/>\n  <link name="tip"/>\n'
        '  <joint name="x" type="prismatic">\n    <parent link="base"/><child link="tip"/>\n'
        '    <limit lower="0" upper="0.1" effort="1" velocity="1"/>\n  </joint>\n</robot>\n'
    )
    path = tmp_path / "hostile.urdf"
    path.write_text(urdf, encoding="utf-8")
    parsed = parse_urdf(path.read_bytes(), "tip", None, file=str(path))
    assert "\x7f" in parsed.robot and "\t" in parsed.robot and '"' in parsed.robot
    status, out, err = run_cli("import-urdf", str(path), "--tip", "tip", "--out", str(tmp_path / "r.toml"))
    assert status == 0, err
    written = (tmp_path / "r.toml").read_text(encoding="utf-8")
    description = tomllib.loads(written)["description"]
    assert description.startswith(f"Imported from hostile.urdf: robot {parsed.robot}, links base .. tip; ")
