"""``rad2cli/errors.py``: the one-line message names the file, the clip and the field given."""

from __future__ import annotations

from pathlib import Path

import pytest

from rad2cli.errors import Rad2InputError


def test_message_names_what_is_known_in_file_clip_field_order():
    e = Rad2InputError("missing column", field="x", clip="c1", file=Path("/d/tracks.parquet"))
    assert str(e) == "missing column (file /d/tracks.parquet, clip c1, field x)"
    assert (e.message, e.file, e.clip, e.field) == ("missing column", "/d/tracks.parquet", "c1", "x")
    assert e.args == (str(e),)


@pytest.mark.parametrize("kw,text", [
    ({}, "bad"),
    ({"clip": 7}, "bad (clip 7)"),
    ({"file": "a.toml", "field": "seed"}, "bad (file a.toml, field seed)"),
    ({"field": ""}, "bad (field )"),  # an empty name is still a name; only None is left out
])
def test_only_the_given_locations_appear(kw, text):
    assert str(Rad2InputError("bad", **kw)) == text


def test_newlines_become_spaces_so_the_cli_prints_one_line():
    e = Rad2InputError("line one\nline two", file="a\nb")
    assert str(e) == "line one line two (file a b)" and "\n" not in str(e)


def test_it_is_an_exception_raised_and_caught_as_such():
    with pytest.raises(Rad2InputError, match=r"^nope \(clip c\)$"):
        raise Rad2InputError("nope", clip="c")
    assert issubclass(Rad2InputError, Exception) and not issubclass(Rad2InputError, ValueError)
