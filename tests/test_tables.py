"""The one table reader and validator (kinsens.model.tables): its rules, keys and messages, and
the text it reads (a UTF-8 byte-order mark, as some editors write, is accepted)."""

from __future__ import annotations

import re

import pytest
from conftest import dumps, valid_chain_data

from kinsens.core.errors import ChainError
from kinsens.model.chain import load_chain, parse_chain
from kinsens.model.tables import Array, Checker, Choice, Key, Kind, Quantity, Schema, Text, join, listed, type_name

C = Checker("f.toml")
STAGE = Schema(
    (
        Key("name", Text(), required=True),
        Key("joint", Choice(("prismatic", "revolute"), 'must be "prismatic" or "revolute", got {value!r}'), required=True),
        Key("range", Array("an array [low, high] of two quantities", length=2, problem="must be [low, high]")),
        Key("repeatability", Quantity("length", positive=True, most=1e6), required=True),
        Key("origin", default=[0, 0, 0]),
    ),
    context="a stack stage",
)


def _message(call) -> str:
    with pytest.raises(ChainError) as info:
        call()
    return str(info.value)


def test_every_message_names_file_where_and_what():
    assert str(C.fail("stages[0].name", "bad")) == "f.toml: stages[0].name: bad"  # fail() makes the error; callers raise it
    assert str(C.fail(None, "empty")) == "f.toml: empty"
    assert join(None, "name") == "name" and join("runs[1]", "chain") == "runs[1].chain"


def test_unknown_keys_are_listed_with_the_allowed_ones():
    msg = _message(lambda: STAGE.check(C, {"name": "x", "colour": "red"}, "stages[0]"))
    assert msg == "f.toml: stages[0].colour: unknown key (allowed in a stack stage: name, joint, range, repeatability, origin)"
    top = Schema((Key("runs"),))
    assert _message(lambda: top.check(C, {"speed": 1}, None)) == "f.toml: speed: unknown key (allowed: runs)"
    assert str(C.unknown("e.qx", ("dx", "dy"), noun="error component")).endswith("unknown error component (allowed: dx, dy)")


def test_types_and_booleans():
    assert _message(lambda: Kind(int, "a position")(C, True, "p")) == "f.toml: p: expected a position, got a boolean"
    assert Kind((int, bool), "a flag")(C, True, "p") is True
    for value, name in ((1, "an integer"), (1.5, "a number"), ("a", "a string"), ([], "an array"), ({}, "a table")):
        assert type_name(value) == name
    assert _message(lambda: Text("a non-empty string", nonempty=True)(C, "  ", "name")).endswith(
        "name: expected a non-empty string, got a string"
    )
    assert _message(lambda: Text(pattern=re.compile("[a-z]+\\Z"), problem="letters only")(C, "A1", "n")).endswith("n: letters only")
    assert _message(lambda: Choice(("a", "b"), "must be a or b, got {value!r}")(C, "c", "k")).endswith("k: must be a or b, got 'c'")


def test_quantities_in_si_with_their_bounds():
    q = Quantity("length", positive=True, most=1.0)
    assert q(C, "25 mm", "r") == pytest.approx(0.025)
    assert _message(lambda: q(C, "0 mm", "r")).endswith("r: must be positive")
    assert _message(lambda: q(C, "2 m", "r")).endswith("r: larger than 1 m")
    assert _message(lambda: q(C, "3 urad", "r")).endswith("r: '3 urad' is not a length")
    assert _message(lambda: Quantity("angle", half_width=True)(C, "-1 urad", "e")).endswith("e: must be >= 0 (a half-width)")


def test_arrays_sizes_and_counts():
    runs = Array("an array of tables ([[runs]])", items=(dict,), empty="empty: at least one run is needed", most=2,
                 too_many="{n} runs: at most {most}")
    assert _message(lambda: runs(C, [{}, 1], "runs")).endswith("runs: expected an array of tables ([[runs]]), got an array")
    assert _message(lambda: runs(C, [], "runs")).endswith("runs: empty: at least one run is needed")
    assert _message(lambda: runs(C, [{}, {}, {}], "runs")).endswith("runs: 3 runs: at most 2")
    origin = Array("an array of 3 lengths", items=(str, int, float), length=3, message="expected an array of 3 lengths")
    for bad in ("1 mm", [1, 2], [1, 2, True]):
        assert _message(lambda bad=bad: origin(C, bad, "tool.origin")).endswith("tool.origin: expected an array of 3 lengths")
    assert origin(C, ["1 mm", 0, 2.5], "tool.origin") == ["1 mm", 0, 2.5]


def test_a_whole_table_read_at_once():
    got = STAGE.read(C, {"name": "x", "joint": "prismatic", "repeatability": "1 um"}, "stages[0]")
    assert got["name"] == "x" and got["range"] is None and got["repeatability"] == pytest.approx(1e-6)
    got["origin"].append(1)  # a default handed out is a copy
    assert STAGE["origin"].default == [0, 0, 0]
    assert _message(lambda: STAGE.read(C, {"name": "x"}, "stages[0]")) == "f.toml: stages[0].joint: missing required key"
    with pytest.raises(KeyError):
        STAGE["colour"]
    assert listed([]) == "none" and listed(["a", "b"]) == "a, b"


def test_a_design_value_tomllib_reads_as_a_date_is_an_error_line(tmp_path, run_cli):
    # the assembled chain holds the date as written (the one TOML writer writes dates), and the chain
    # format refuses it in one line; it used to be a traceback (TypeError: cannot write date as TOML)
    (tmp_path / "d.toml").write_text(
        'name = "d"\n[[stages]]\nname = "x"\njoint = "prismatic"\nvariable = "d_x"\naxis = [1, 0, 0]\n'
        'height = "40 mm"\nrange = ["0 mm", "300 mm"]\nrepeatability = 1979-05-27\n[scenarios]\nall = ["x"]\n',
        encoding="utf-8",
    )
    status, out, err = run_cli("design", str(tmp_path / "d.toml"))
    assert status == 2 and "Traceback" not in err
    assert err.strip().endswith('stages[0].repeatability: expected a quantity string like "3 um", got date'), err


# ---------------------------------------------------------------------------
# a byte-order mark (issue 17)


def test_a_utf8_byte_order_mark_is_accepted(sandbox, run_cli):
    text = dumps(valid_chain_data())
    (sandbox / "plain.toml").write_text(text, encoding="utf-8")
    (sandbox / "bom.toml").write_bytes(b"\xef\xbb\xbf" + text.encode("utf-8"))
    assert load_chain(sandbox / "bom.toml").content_hash() == load_chain(sandbox / "plain.toml").content_hash()
    assert parse_chain("\ufeff" + text).content_hash() == load_chain(sandbox / "plain.toml").content_hash()
    status, out, err = run_cli("derive", "bom.toml")
    assert status == 0, err
    (sandbox / "b.toml").write_bytes(b"\xef\xbb\xbf" + b'[[runs]]\nchain = "bom.toml"\n')
    from kinsens.studies.batch import load_batch

    assert len(load_batch(sandbox / "b.toml").cases) == 1
