"""Options generated from a config dataclass: a new field is an option, a --set key, a
config.toml line and a --help entry with no other edit; TOML round trips."""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import List

import pytest
import typer
from typer.testing import CliRunner

from rad2cli.cli.config_options import config_parameters, given, resolve
from rad2cli.config_files import field_docs, read_toml, to_toml
from rad2cli.errors import Rad2InputError


@dataclass(frozen=True)
class Toy:
    """A config with one of each kind of field."""

    steps: int = 3
    """Steps per round (count)."""
    rate_hz: float | None = None
    """How often, in Hz (None: as fast as it goes)."""
    mode: str = "fast"
    """"fast" or "slow"."""
    brand_new_knob: bool = False
    """A field added today."""


def _app():
    def cmd(**kw):
        cfg, _ = resolve(Toy, sets=kw.pop("set_"), flags=given(Toy, kw))
        print(repr(cfg))

    cmd.__signature__ = inspect.Signature(
        [inspect.Parameter("set_", inspect.Parameter.KEYWORD_ONLY, annotation=List[str],
                           default=typer.Option([], "--set"))]
        + config_parameters(Toy, {"steps": ("-n",)}))
    app = typer.Typer()
    app.command()(cmd)
    return app


def test_every_field_is_an_option_with_its_docstring_and_a_set_key():
    app, runner = _app(), CliRunner()
    help_ = runner.invoke(app, ["--help"], env={"COLUMNS": "200"}).output
    assert "--brand-new-knob" in help_ and "A field added today." in help_ and "--no-brand-new-knob" in help_
    assert "Steps per round (count)." in help_ and "(default: 3)" in help_
    out = runner.invoke(app, ["--brand-new-knob", "-n", "5"]).output
    assert "Toy(steps=5, rate_hz=None, mode='fast', brand_new_knob=True)" in out
    out = runner.invoke(app, ["--set", "brand_new_knob=yes", "--set", "rate_hz=2.5"]).output
    assert "rate_hz=2.5" in out and "brand_new_knob=True" in out
    assert "steps=3" in runner.invoke(app, []).output  # nothing given: the defaults


def test_field_docs_read_the_strings_after_the_fields():
    assert field_docs(Toy) == {"steps": "Steps per round (count).", "rate_hz": "How often, in Hz (None: as fast as it "
                               "goes).", "mode": '"fast" or "slow".', "brand_new_knob": "A field added today."}


def test_toml_round_trips_none_and_the_run_table(tmp_path):
    cfg = Toy(steps=7, rate_hz=None, mode="slow", brand_new_knob=True)
    p = tmp_path / "c.toml"
    p.write_text(to_toml(cfg, run={"dataset": "d@v1", "seed": 3}))
    pairs, run = read_toml(p, Toy)
    assert run == {"dataset": "d@v1", "seed": 3}
    got, _ = resolve(Toy, config_file=p)
    assert got == cfg
    later, _ = resolve(Toy, base={"steps": 1, "mode": "slow", "removed_option": 1}, config_file=None,
                       sets=["steps=9"], flags={"mode": "fast"})
    assert later == Toy(steps=9, mode="fast")  # the layers in order; unknown recorded keys ignored


def test_bad_files_are_one_line_naming_the_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("steps = [1, 2\n")
    with pytest.raises(Rad2InputError, match="c.toml"):
        resolve(Toy, config_file=p)
    p.write_text('steps = "many"\n')
    with pytest.raises(Rad2InputError) as e:
        resolve(Toy, config_file=p)
    assert "c.toml" in str(e.value) and "steps" in str(e.value)
    with pytest.raises(Rad2InputError, match="not found"):
        resolve(Toy, config_file=tmp_path / "missing.toml")


@dataclass(frozen=True)
class Inner:
    """A nested group."""

    width: int = 2
    """Width (cells)."""
    sizes: tuple[int, int] = (8, 16)
    """Two sizes."""

    def __post_init__(self):
        if self.width > 100:
            raise Rad2InputError("width too large", field="width")


@dataclass(frozen=True)
class Outer:
    """A config with a nested dataclass, as PretrainConfig.model."""

    epochs: int = 1
    """Passes."""
    inner: Inner = Inner()
    """The nested group."""
    device: str = "cpu"
    """Written before the nested table."""


def test_nested_configs_round_trip_as_tables(tmp_path):
    from rad2cli.config_files import from_dict

    cfg = Outer(epochs=4, inner=Inner(width=7, sizes=(4, 5)), device="cuda")
    text = to_toml(cfg, run={"seed": 1})
    assert "\n# The nested group.\n[inner]\n# Width (cells).\nwidth = 7\n" in text
    assert text.index('device = "cuda"') < text.index("\n[inner]") < text.index("\n[run]")
    p = tmp_path / "c.toml"
    p.write_text(text)
    pairs, run = read_toml(p, Outer)
    assert "inner.width=7" in pairs and "inner.sizes=4,5" in pairs and run == {"seed": 1}
    assert resolve(Outer, config_file=p)[0] == cfg
    # a recorded asdict (lists, unknown keys) is the resumed layer; dotted flags win over --set
    base = {"epochs": 2, "inner": {"width": 3, "sizes": [1, 2], "gone": 0}, "dataset": "d@v"}
    assert from_dict(Outer, base) == Outer(epochs=2, inner=Inner(width=3, sizes=(1, 2)))
    got, _ = resolve(Outer, base=base, config_file=p, sets=["inner.width=9", "epochs=5"], flags={"inner.width": 11})
    assert got == Outer(epochs=5, inner=Inner(width=11, sizes=(4, 5)), device="cuda")
    p.write_text("[inner]\nheight = 3\n")
    with pytest.raises(Rad2InputError, match="unknown key 'inner.height'"):
        resolve(Outer, config_file=p)
    p.write_text("[inner]\nwidth = 500\n")
    with pytest.raises(Rad2InputError, match="width too large") as e:
        resolve(Outer, config_file=p)
    assert "c.toml" in str(e.value)
    with pytest.raises(Rad2InputError, match="unknown Outer setting 'inner.height'"):
        resolve(Outer, flags={"inner.height": 1})


def test_named_options_parse_as_set_values_do():
    """A named option's text goes through the --set parser: none is None for an optional
    field, a bad number is one line naming the option (typer's typed options stored "none")."""
    app, runner = _app(), CliRunner()
    out = runner.invoke(app, ["--set", "rate_hz=2.5", "--rate-hz", "none"]).output
    assert "rate_hz=None" in out  # the named option, over --set, is None, not the text "none"
    assert "rate_hz=0.5" in runner.invoke(app, ["--rate-hz", " 0.5"]).output
    res = runner.invoke(app, ["--steps", "many"])
    assert isinstance(res.exception, Rad2InputError) and str(res.exception).startswith(
        "--steps: 'many' is not a valid int")
    assert given(Toy, {"steps": "4", "mode": "slow", "brand_new_knob": True, "rate_hz": None, "other": "x"}) == {
        "steps": 4, "mode": "slow", "brand_new_knob": True}


def test_rl_rule_labels_none_is_none(monkeypatch):
    """``rad2 rl --rule-labels none``: the default source (None), as ``--set rule_labels=none``."""
    import rad2cli.rl.train as train
    from rad2cli.cli.main import app

    seen = []

    def fake_train_rl(dataset, generator, cfg, **kw):
        seen.append(cfg)
        raise typer.Exit(0)

    monkeypatch.setattr(train, "train_rl", fake_train_rl)
    for args in (["--rule-labels", "none"], ["--set", "rule_labels=none"], ["--rule-labels", "cv", "--workers", "none"]):
        res = CliRunner().invoke(app, ["rl", "--dataset", "d", "--generator", "g", *args])
        assert res.exit_code == 0, res.output
    assert [c.rule_labels for c in seen] == [None, None, "cv"] and seen[2].execution.workers is None
