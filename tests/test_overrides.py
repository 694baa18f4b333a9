"""The shared ``key.sub=value`` override syntax over frozen nested dataclasses."""

from __future__ import annotations

from dataclasses import FrozenInstanceError, dataclass, field
from typing import Literal, Optional

import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.overrides import apply_overrides, parse_grid, parse_value, valid_keys


@dataclass(frozen=True)
class Inner:
    """A nested group with a cross-field check."""

    lo: int = 1
    hi: int = 4
    mode: Literal["log", "idm"] = "log"

    def __post_init__(self):
        if self.lo > self.hi:
            raise Rad2InputError(f"lo={self.lo} must be ≤ hi={self.hi}", field="lo")


@dataclass(frozen=True)
class Outer:
    n: int = 32
    rate: float = 1e-3
    flag: bool = False
    name: str = "x"
    ttc: float | None = None
    steps: Optional[int] = 10
    chans: tuple[int, int] = (32, 64)
    names: tuple[str, ...] = ("a", "b")
    inner: Inner = field(default_factory=Inner)


def test_values_parse_to_the_field_types():
    cfg = apply_overrides(Outer(), ["n=8", "rate=2.5e-4", "flag=true", "name=pdm", "ttc=1.5", "steps=none",
                                    "chans=16,8", "names=pdm,log_replay,cv", "inner.hi=9", "inner.mode=idm"])
    assert cfg == Outer(n=8, rate=2.5e-4, flag=True, name="pdm", ttc=1.5, steps=None, chans=(16, 8),
                        names=("pdm", "log_replay", "cv"), inner=Inner(hi=9, mode="idm"))
    assert apply_overrides(cfg, ["ttc=NONE", "flag=off", "names="]).ttc is None
    assert apply_overrides(cfg, ["names="]).names == ()
    assert apply_overrides(cfg, ["flag=0"]).flag is False  # bool("0") would be True
    assert Outer().n == 32  # the input is not mutated
    with pytest.raises(FrozenInstanceError):
        cfg.n = 3


def test_later_assignment_wins_and_cross_field_checks_see_all_changes():
    assert apply_overrides(Outer(), ["n=1", "n=2"]).n == 2
    # lo=6 alone would violate lo ≤ hi=4; together with hi=8 it is fine (one replace per level)
    assert apply_overrides(Outer(), ["inner.lo=6", "inner.hi=8"]).inner == Inner(lo=6, hi=8)
    with pytest.raises(Rad2InputError, match="lo=6 must be ≤ hi=4"):
        apply_overrides(Outer(), ["inner.lo=6"])


def test_valid_keys_expand_nested_groups():
    assert valid_keys(Outer) == ["n", "rate", "flag", "name", "ttc", "steps", "chans", "names",
                                 "inner.lo", "inner.hi", "inner.mode"]


@pytest.mark.parametrize("pair,needle", [
    ("width=3", "unknown key 'width'"),
    ("inner.width=3", "unknown key 'inner.width'"),
    ("n.sub=3", "unknown key 'n.sub'"),
    ("n", "takes KEY=VALUE"),
    ("=3", "takes KEY=VALUE"),
    ("n=big", "n: 'big' is not a valid int"),
    ("n=8.5", "n: '8.5' is not a valid int"),
    ("rate=fast", "rate: 'fast' is not a valid float"),
    ("rate=nan", "rate"),
    ("flag=maybe", "flag: 'maybe' is not a valid bool"),
    ("steps=ten", "steps: 'ten' is not a valid int or none"),
    ("chans=1,2,3", "chans: '1,2,3' needs 2 comma-separated values"),
    ("chans=1,x", "chans"),
    ("inner.mode=teleport", "inner.mode: 'teleport' is not a valid one of log/idm"),
    ("inner=3", "inner is a group of settings: set inner.<name>=VALUE"),
])
def test_bad_overrides_are_one_line_naming_the_key(pair, needle):
    with pytest.raises(Rad2InputError) as e:
        apply_overrides(Outer(), [pair])
    msg = str(e.value)
    assert needle in msg and "\n" not in msg
    if "unknown key" in needle:
        assert "inner.mode" in msg  # the valid keys are listed


def test_option_name_appears_in_messages():
    with pytest.raises(Rad2InputError, match="--model takes KEY=VALUE"):
        apply_overrides(Outer(), ["nope=1"], option="--model")


def test_parse_value_standalone():
    assert parse_value(" 7 ", int, "k") == 7
    assert parse_value("inf", float, "k") == float("inf")
    assert parse_value("1,2", tuple[int, ...], "k") == (1, 2)


def test_grid_values_are_checked_and_kept_as_text():
    assert parse_grid(Outer, "n=8,16, 32") == ("n", ["8", "16", "32"])
    assert parse_grid(Outer(), "inner.hi=5,6") == ("inner.hi", ["5", "6"])
    assert parse_grid(Outer, "names=a,b;c") == ("names", ["a,b", "c"])  # tuple keys: ';' between values
    with pytest.raises(Rad2InputError, match="unknown key 'width'"):
        parse_grid(Outer, "width=1,2")
    with pytest.raises(Rad2InputError, match="n: 'x' is not a valid int"):
        parse_grid(Outer, "n=8,x")
    with pytest.raises(Rad2InputError, match="repeated"):
        parse_grid(Outer, "n=8,8")
    with pytest.raises(Rad2InputError, match="one or more values"):
        parse_grid(Outer, "n=")
    with pytest.raises(Rad2InputError, match="--grid takes KEY=VALUE"):
        parse_grid(Outer, "n")


def test_model_config_uses_the_shared_syntax():
    from rad2cli.recipes.pretrain import model_config

    m = model_config(["d_model=64", "num_heads=8", "bev_stem_channels=16,32", "dropout=0.1"])
    assert (m.d_model, m.num_heads, m.bev_stem_channels, m.dropout) == (64, 8, (16, 32), 0.1)
    with pytest.raises(Rad2InputError, match="field d_model"):
        model_config(["d_model=big"])
