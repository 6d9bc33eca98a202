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
