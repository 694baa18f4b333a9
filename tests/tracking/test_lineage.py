"""lineage: ancestors and descendants across runs and dataset manifests."""

from __future__ import annotations

import pytest
from rich.console import Console

from fake_runs import chain, make_run
from rad2cli.errors import Rad2InputError
from rad2cli.tracking.lineage import build_graph, resolve, rich_tree, to_dot


@pytest.fixture
def home(tmp_path):
    return tmp_path, chain(tmp_path)


def _g(h):
    return build_graph(h / "runs", h / "datasets")


def test_ancestors_of_an_eval(home):
    h, r = home
    g = _g(h)
    anc = set(g.ancestors(f"run:{r['eval']}"))
    assert anc == {f"run:{r['rl']}", f"dataset:{r['cur']}", f"run:{r['curate']}", f"run:{r['pre']}",
                   f"dataset:{r['demo']}", f"run:{r['ingest']}"}
    assert g.descendants(f"run:{r['eval']}") == []


def test_descendants_of_a_source_dataset(home):
    h, r = home
    g = _g(h)
    desc = set(g.descendants(f"dataset:{r['demo']}"))
    assert desc == {f"run:{r[k]}" for k in ("pre", "curate", "rl", "eval", "bad_pre", "bad_eval", "lone")} | \
        {f"dataset:{r['cur']}"}
    assert g.ancestors(f"dataset:{r['demo']}") == [f"run:{r['ingest']}"]
    # the curated dataset: made by curate (manifest run_id + run outputs), from demo (manifest parents)
    assert set(g.parents[f"dataset:{r['cur']}"]) == {f"dataset:{r['demo']}", f"run:{r['curate']}"}


def test_resolve_runs_and_datasets(home):
    h, r = home
    g = _g(h)
    assert resolve("demo", g, h / "runs") == f"dataset:{r['demo']}"
    assert resolve("cur@v2b", g, h / "runs") == f"dataset:{r['cur']}"
    assert resolve(r["rl"], g, h / "runs") == f"run:{r['rl']}"
    assert resolve("20260101-000300", g, h / "runs") == f"run:{r['rl']}"  # unique prefix
    with pytest.raises(Rad2InputError, match="unknown run or dataset"):
        resolve("nothing", g, h / "runs")
    with pytest.raises(Rad2InputError, match="no version"):
        resolve("demo@zz", g, h / "runs")


def test_missing_parent_is_a_node(tmp_path):
    make_run(tmp_path, "child", "eval", parents={"runs": ["gone"], "datasets": ["old@123"]})
    g = _g(tmp_path)
    assert {k: g.nodes[k].missing for k in g.ancestors("run:child")} == {"run:gone": True, "dataset:old@123": True}


def test_tree_and_dot(home):
    h, r = home
    g = _g(h)
    con = Console(width=200, record=True)
    con.print(rich_tree(g, f"run:{r['rl']}"))
    text = con.export_text()
    anc, desc = text.split("descendants")
    assert r["ingest"] in anc and r["curate"] in anc and r["eval"] in desc and r["eval"] not in anc
    assert "(see above)" in anc  # demo reached twice (via curate and via pretrain)
    dot = to_dot(g, f"run:{r['rl']}")
    assert dot.startswith("digraph lineage {") and dot.rstrip().endswith("}")
    assert f'"dataset:{r["cur"]}" -> "run:{r["rl"]}";' in dot and f'"run:{r["rl"]}" -> "run:{r["eval"]}";' in dot
    assert r["lone"] not in dot  # neither ancestor nor descendant of the rl run
