"""The formats rad2 reads, each as a :class:`fuzzlib.Format`: how to make valid seed
files, how to mutate one, and which reader or CLI command consumes it."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path
from typing import Any

import numpy as np

from fuzzlib import (Canary, Format, cli, deep_pickle_value, json_dumps, leftovers, mutate_bytes, mutate_tree,
                     pickle_bytes, rad2_home, shared_data_dir)


def _reader_call(fn, *args) -> tuple[str, str]:
    """Call a Python reader: accepted, or the classified exception."""
    from fuzzlib import CaseTimeout, classify_exception

    try:
        fn(*args)
    except CaseTimeout:
        raise
    except Exception as err:  # noqa: BLE001
        return classify_exception(err)
    return "accepted", ""


def _after_ingest(home: Path, result: str, detail: str, keep_runs=frozenset()) -> tuple[str, str]:
    """A refused ingest must leave no dataset version, run or staging entry."""
    if result == "refused":
        left = leftovers(home, keep_runs=set(keep_runs))
        if left:
            return "partial", f"{detail} | left behind: {left[:4]}"
    return result, detail


# --- Parquet tables (generic structural mutations) --------------------------------------------

def mutate_table(rng: np.random.Generator, table):
    """One structural mutation of a pyarrow Table: drop/retype a column, nulls, NaN/inf,
    huge or negative integers, duplicated or removed rows, empty/huge lists."""
    import pyarrow as pa
    import pyarrow.compute as pc

    names = table.column_names
    col = names[int(rng.integers(len(names)))]
    i = names.index(col)
    n = table.num_rows
    typ = table.schema.field(col).type
    op = rng.choice(["drop", "to_string", "to_int", "null", "special", "dup_rows", "cut_rows", "empty", "lists",
                     "rename"])
    if op == "drop":
        return f"drop {col}", table.drop_columns([col])
    if op == "rename":
        return f"rename {col}", table.rename_columns([c + "_x" if c == col else c for c in names])
    if op == "to_string":
        return f"{col} as string", table.set_column(i, col, pc.cast(table[col], pa.string(), safe=False)
                                                    if not pa.types.is_list(typ) else pa.array(["x"] * n))
    if op == "to_int" and not pa.types.is_list(typ):
        return f"{col} as int", table.set_column(i, col, pa.array(rng.integers(-5, 5, n), pa.int64()))
    if op == "null" and n:
        k = int(rng.integers(n))
        vals = table[col].to_pylist()
        vals[k] = None
        return f"{col}[{k}]=null", table.set_column(i, col, pa.array(vals, typ))
    if op == "special" and n:
        k = int(rng.integers(n))
        vals = table[col].to_pylist()
        if pa.types.is_floating(typ):
            vals[k] = float(rng.choice([np.nan, np.inf, -np.inf, 1e300, -1e300]))
        elif pa.types.is_integer(typ):
            info = np.iinfo(typ.to_pandas_dtype())
            vals[k] = int(rng.choice([info.max, info.min, -1, 0]))
        elif pa.types.is_list(typ):
            vals[k] = [float(rng.choice([np.nan, np.inf]))] * 3
        elif pa.types.is_string(typ):
            vals[k] = str(rng.choice(["", "\x00", "x" * 100_000, "../../etc"]))
        else:
            vals[k] = not vals[k] if isinstance(vals[k], bool) else None
        return f"{col}[{k}] special", table.set_column(i, col, pa.array(vals, typ))
    if op == "dup_rows" and n:
        k = int(rng.integers(n))
        return f"dup rows from {k}", pa.concat_tables([table, table.slice(k, int(rng.integers(1, 50)))])
    if op == "cut_rows" and n:
        k = int(rng.integers(n))
        return f"cut rows from {k}", table.slice(0, k)
    if op == "lists" and pa.types.is_list(typ) and n:
        k = int(rng.integers(n))
        vals = table[col].to_pylist()
        vals[k] = [] if rng.random() < 0.5 else [0.0] * 500_000
        return f"{col}[{k}] list", table.set_column(i, col, pa.array(vals, typ))
    return "empty table", table.slice(0, 0)


def _mutate_parquet(rng: np.random.Generator, path: Path) -> str:
    import pyarrow.parquet as pq

    if rng.random() < 0.45:
        what, data = mutate_bytes(rng, path.read_bytes())
        path.write_bytes(data)
        return f"{path.name}: {what}"
    what, table = mutate_table(rng, pq.read_table(path))
    pq.write_table(table, path)
    return f"{path.name}: {what}"


# --- datasets (clips / tracks / map Parquet, manifest.json) -------------------------------------

def setup_dataset(d: Path) -> Path:
    from rad2cli.recipes.ingest import ingest_synthetic

    home = d / "home"
    with rad2_home(home):
        ingest_synthetic("seed", 4, 0, workers=1)
    return home


def _dataset_copy(home: Path, work: Path) -> tuple[Path, Path]:
    h = work / "home"
    shutil.copytree(home, h, symlinks=True)
    version = next(p for p in (h / "datasets" / "seed").iterdir())
    return h, version


def _read_all(home: Path):
    from rad2cli.data.store import open_dataset

    with rad2_home(home):
        ds = open_dataset("seed")
        ds.clips_table  # noqa: B018
        for _ in ds:
            pass


def case_dataset(home: Path, rng: np.random.Generator, work: Path):
    h, version = _dataset_copy(home, work)
    table = ["clips", "tracks", "map"][int(rng.integers(3))]
    what = _mutate_parquet(rng, version / f"{table}.parquet")
    if rng.random() < 0.25:
        with rad2_home(h):
            return (what, *cli(["datasets", "show", "seed", "--clips"]))
    return (what, *_reader_call(_read_all, h))


def case_manifest(home: Path, rng: np.random.Generator, work: Path):
    h, version = _dataset_copy(home, work)
    p = version / "manifest.json"
    if rng.random() < 0.3:
        what, data = mutate_bytes(rng, p.read_bytes())
        p.write_bytes(data)
    else:
        what, tree = mutate_tree(rng, json.loads(p.read_text()))
        p.write_text(json_dumps(tree))
    with rad2_home(h):
        if rng.random() < 0.5:
            return (what, *cli(["datasets", "show", "seed", "--clips"]))
        res = cli(["datasets", "ls"])
        if res[0] != "accepted":
            return (what, *res)
    return (what, *_reader_call(_read_all, h))


# --- AV2 (scenario parquet + map JSON) -----------------------------------------------------------

def setup_av2(d: Path) -> Path:
    src = next((shared_data_dir() / "av2" / "forecasting").iterdir())
    dst = d / "av2" / src.name
    shutil.copytree(src, dst)
    return dst


def case_av2(src: Path, rng: np.random.Generator, work: Path):
    folder = work / "in" / src.name
    shutil.copytree(src, folder)
    if rng.random() < 0.5:
        what = _mutate_parquet(rng, next(folder.glob("scenario_*.parquet")))
    else:
        p = next(folder.glob("log_map_archive_*.json"))
        if rng.random() < 0.3:
            w, data = mutate_bytes(rng, p.read_bytes())
            p.write_bytes(data)
        else:
            w, tree = mutate_tree(rng, json.loads(p.read_text()))
            p.write_text(json_dumps(tree))
        what = f"{p.name}: {w}"
    home = work / "home"
    with rad2_home(home):
        return (what, *_after_ingest(home, *cli(["ingest", "av2", folder, "--name", "f"])))


# --- WOMD TFRecord -------------------------------------------------------------------------------

def _masked_crc(data: bytes) -> int:
    import google_crc32c

    crc = google_crc32c.value(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _records(data: bytes) -> list[bytes]:
    out, k = [], 0
    while k < len(data):
        (n,) = struct.unpack_from("<Q", data, k)
        out.append(data[k + 12:k + 12 + n])
        k += 12 + n + 4
    return out


def _frame(payloads: list[bytes]) -> bytes:
    out = b""
    for p in payloads:
        head = struct.pack("<Q", len(p))
        out += head + struct.pack("<I", _masked_crc(head)) + p + struct.pack("<I", _masked_crc(p))
    return out


def setup_womd(d: Path) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    dst = d / "scenario.tfrecord"
    shutil.copyfile(shared_data_dir() / "womd" / "womd_scenario_input.tfrecord", dst)
    return dst


def _mutate_proto(rng: np.random.Generator, payload: bytes) -> tuple[str, bytes]:
    """Wire-format aware damage: a varint length or tag rewritten at a random position."""
    b = bytearray(payload)
    k = int(rng.integers(len(b)))
    choice = rng.integers(3)
    if choice == 0:  # huge varint
        b[k:k + 1] = b"\xff\xff\xff\xff\xff\xff\xff\xff\xff\x01"
        return f"huge_varint@{k}", bytes(b)
    if choice == 1:  # a tag with wire type 2 (length-delimited) and a large length
        b[k:k + 2] = bytes([(int(rng.integers(1, 16)) << 3) | 2, 0x7F])
        return f"bad_len_field@{k}", bytes(b)
    return mutate_bytes(rng, payload)


def case_womd(src: Path, rng: np.random.Generator, work: Path):
    p = work / "in" / src.name
    p.parent.mkdir(parents=True)
    data = src.read_bytes()
    if rng.random() < 0.5:
        what, data = mutate_bytes(rng, data)
        what = "raw " + what
    else:  # damage the Scenario proto but keep the framing and CRCs valid
        recs = _records(data)
        what, recs[0] = _mutate_proto(rng, recs[0])
        what = "proto " + what
        data = _frame(recs)
    p.write_bytes(data)
    home = work / "home"
    with rad2_home(home):
        return (what, *_after_ingest(home, *cli(["ingest", "womd", p.parent, "--name", "f"])))


# --- ScenarioNet pickle --------------------------------------------------------------------------

def setup_scenarionet(d: Path) -> dict:
    from rad2cli.safe_pickle import safe_load

    src = min((shared_data_dir() / "scenarionet").rglob("*.pkl"), key=lambda p: p.stat().st_size)
    d.mkdir(parents=True, exist_ok=True)
    return {"path": src, "tree": safe_load(src), "bytes": src.read_bytes()}


def _put(tree: Any, rng: np.random.Generator, value: Any) -> str:
    """Place ``value`` at a random dict slot of ``tree`` (in place); returns where."""
    from fuzzlib import _paths

    slots = [p for p in _paths(tree) if isinstance(_get_parent(tree, p), dict)]
    path = slots[int(rng.integers(len(slots)))]
    _get_parent(tree, path)[path[-1]] = value
    return ".".join(map(str, path))


def _get_parent(tree, path):
    for k in path[:-1]:
        tree = tree[k]
    return tree


def case_scenarionet(seed: dict, rng: np.random.Generator, work: Path):
    import copy

    p = work / "in" / "scenario.pkl"
    p.parent.mkdir(parents=True)
    canary = work / "canary"
    u = rng.random()
    if u < 0.3:
        what, data = mutate_bytes(rng, seed["bytes"])
    elif u < 0.8:
        what, tree = mutate_tree(rng, seed["tree"], allow_deep=False)
        proto = int(rng.integers(2, 6))
        what += f" (protocol {proto})"
        data = pickle_bytes(tree, proto)
    elif u < 0.85:
        what, data = "deep nesting (whole file)", deep_pickle_value()
    else:
        how = ["os.system", "eval", "open", "Path.touch"][int(rng.integers(4))]
        tree = copy.deepcopy(seed["tree"])
        where = _put(tree, rng, Canary(canary, how))
        proto = int(rng.integers(0, 6))
        what, data = f"canary {how} at {where} (protocol {proto})", pickle_bytes(tree, proto)
    p.write_bytes(data)
    if rng.random() < 0.25:
        home = work / "home"
        with rad2_home(home):
            result = _after_ingest(home, *cli(["ingest", "scenarionet", p.parent, "--name", "f"]))
    else:
        from rad2cli.data.sources.scenarionet import read_scenario

        result = _reader_call(read_scenario, p)
    if canary.exists():
        return what, "ran_callable", f"{canary} was created"
    return (what, *result)


# --- safetensors checkpoints ---------------------------------------------------------------------

TINY = dict(d_model=32, num_heads=2, dit_layers=2, fusion_layers=1, train_steps=50, sample_steps=5,
            num_candidates=8, bev_stem_channels=(8, 16), disc_fusion_hidden=32, route_chunk=4)


def _tiny_generator():
    import torch

    from rad2cli.models.encoders import ModelConfig
    from rad2cli.models.generator import Generator
    from rad2cli.sim.types import BEVConfig, ObsConfig

    torch.manual_seed(0)
    return Generator(ModelConfig(**TINY), obs=ObsConfig(num_map=6, map_points=4, num_agents=5, history_steps=3,
                                                         route_points=8),
                     bev=BEVConfig(height_px=32, width_px=32, ego_row_px=24.0, ego_col_px=16.0))


def setup_checkpoint(d: Path) -> dict:
    from safetensors import safe_open

    from rad2cli.models.checkpoint import save_checkpoint

    d.mkdir(parents=True, exist_ok=True)
    p = save_checkpoint(_tiny_generator(), d / "gen.safetensors", {"epoch": 1})
    with safe_open(str(p), framework="pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    return {"path": p, "bytes": p.read_bytes(), "meta": meta, "tensors": tensors}


def _consume_checkpoint(p: Path):
    from rad2cli.models.checkpoint import checkpoint_extra, load_generator

    load_generator(p)
    checkpoint_extra(p)


def case_checkpoint(seed: dict, rng: np.random.Generator, work: Path):
    from safetensors.torch import save_file

    p = work / "gen.safetensors"
    u = rng.random()
    if u < 0.35:
        what, data = mutate_bytes(rng, seed["bytes"])
        p.write_bytes(data)
    elif u < 0.65:  # the safetensors header JSON (tensor dtypes, shapes, offsets, metadata)
        raw = seed["bytes"]
        (n,) = struct.unpack_from("<Q", raw, 0)
        header = json.loads(raw[8:8 + n])
        what, header = mutate_tree(rng, header, allow_deep=rng.random() < 0.2)
        h = json_dumps(header).encode()
        p.write_bytes(struct.pack("<Q", len(h)) + h + raw[8 + n:])
        what = "header " + what
    else:  # rad2 metadata with valid tensors and hash: configs, extra, architecture
        meta = dict(seed["meta"])
        key = ["rad2.configs", "rad2.configs", "rad2.extra", "rad2.architecture", "rad2.sha256"][int(rng.integers(5))]
        if key in ("rad2.configs", "rad2.extra"):
            what, tree = mutate_tree(rng, json.loads(meta[key]), allow_deep=rng.random() < 0.2)
            meta[key] = json_dumps(tree)
        else:
            what = "garbage"
            meta[key] = "x" * int(rng.integers(0, 100))
        what = f"{key}: {what}"
        save_file(seed["tensors"], str(p), metadata=meta)
    return (what, *_reader_call(_consume_checkpoint, p))


# --- training state (torch.save, loaded with weights_only=True) ----------------------------------

def setup_training_state(d: Path) -> dict:
    import torch

    from rad2cli.models.checkpoint import save_training_state

    d.mkdir(parents=True, exist_ok=True)
    gen = _tiny_generator()
    opt = torch.optim.AdamW(gen.parameters(), lr=1e-3)
    loss = sum(p.square().sum() for p in gen.parameters())
    loss.backward()
    opt.step()
    p = d / "training_state.pt"
    # the layout of Pretrainer.save_checkpoint (rad2cli/pretrain.py)
    state = {"optimizer": opt.state_dict(), "epoch": 0, "step": 1, "best_val_ade": 0.5,
             "rng": json.dumps(np.random.default_rng(0).bit_generator.state),
             "torch_rng": torch.Generator().manual_seed(0).get_state()}
    save_training_state(p, state)
    tree = torch.load(p, weights_only=True)
    tree.pop("rad2.sha256")  # mutated trees are re-saved without a hash: the field checks still get exercised
    return {"path": p, "bytes": p.read_bytes(), "state": tree, "gen": gen}



def case_training_state(seed: dict, rng: np.random.Generator, work: Path):
    import copy

    import torch

    from rad2cli.models.checkpoint import load_training_state

    p = work / "training_state.pt"
    canary = work / "canary"
    u = rng.random()
    if u < 0.4:
        what, data = mutate_bytes(rng, seed["bytes"])
        p.write_bytes(data)
    elif u < 0.85:
        what, tree = mutate_tree(rng, seed["state"], allow_deep=False)
        torch.save(tree, p)
    else:
        how = ["os.system", "eval", "open", "Path.touch"][int(rng.integers(4))]
        tree = copy.deepcopy(seed["state"])
        where = _put(tree, rng, Canary(canary, how))
        what = f"canary {how} at {where}"
        torch.save(tree, p)
    opt = torch.optim.AdamW(seed["gen"].parameters(), lr=1e-3)
    result = _reader_call(load_training_state, p, opt, np.random.default_rng(1))
    if canary.exists():
        return what, "ran_callable", f"{canary} was created"
    return (what, *result)


# --- run.json --------------------------------------------------------------------------------------

def setup_run(d: Path) -> dict:
    from rad2cli.tracking.runs import start_run

    home = d / "home"
    with rad2_home(home):
        with start_run("fuzz", config={"a": 1, "b": [1, 2]}, seed=3, argv=["rad2", "fuzz"]) as run:
            run.log_metrics(1, {"x": 1.0})
            run_id = run.id
    return {"home": home, "id": run_id}


def case_run(seed: dict, rng: np.random.Generator, work: Path):
    h = work / "home"
    shutil.copytree(seed["home"], h)
    p = h / "runs" / seed["id"] / "run.json"
    if rng.random() < 0.3:
        what, data = mutate_bytes(rng, p.read_bytes())
        p.write_bytes(data)
    else:
        what, tree = mutate_tree(rng, json.loads(p.read_text()))
        p.write_text(json_dumps(tree))
    with rad2_home(h):
        if rng.random() < 0.6:
            return (what, *cli(["runs", "show", seed["id"]]))
        return (what, *cli(["runs", "ls"]))


# --- Rerun recordings (.rrd) -----------------------------------------------------------------------

def setup_rrd(d: Path) -> dict:
    import rerun as rr

    from rad2cli.tracking.runs import start_run
    from rad2cli.viz.recording import Recorder

    home = d / "home"
    with rad2_home(home):
        with start_run("fuzz-rrd", config={}, argv=["rad2"]) as run:
            rec = Recorder(run.path, run.id, "train")
            rec.mark_training()
            for step in range(20):
                rec.stream.set_time("train_step", sequence=step)
                rec.stream.log("train/loss", rr.Scalars(1.0 / (step + 1)))
            rec.close()
            run_id = run.id
    p = home / "runs" / run_id / "recording.rrd"
    return {"home": home, "id": run_id, "bytes": p.read_bytes()}


def _consume_rrd(p: Path):
    from rad2cli.viz.inspect import is_truncated, summary

    is_truncated(p)
    summary(p)


def case_rrd(seed: dict, rng: np.random.Generator, work: Path):
    h = work / "home"
    shutil.copytree(seed["home"], h)
    p = h / "runs" / seed["id"] / "recording.rrd"
    what, data = mutate_bytes(rng, seed["bytes"])
    p.write_bytes(data)
    if rng.random() < 0.3:
        with rad2_home(h):
            return (what, *cli(["runs", "show", seed["id"]]))
    return (what, *_reader_call(_consume_rrd, p))


FORMATS = {
    "dataset_parquet": Format("dataset_parquet", setup_dataset, case_dataset),
    "manifest_json": Format("manifest_json", setup_dataset, case_manifest),
    "av2": Format("av2", setup_av2, case_av2, needs_shared=True),
    "womd": Format("womd", setup_womd, case_womd, needs_shared=True),
    "scenarionet": Format("scenarionet", setup_scenarionet, case_scenarionet, needs_shared=True),
    "checkpoint": Format("checkpoint", setup_checkpoint, case_checkpoint),
    "training_state": Format("training_state", setup_training_state, case_training_state),
    "run_json": Format("run_json", setup_run, case_run),
    "rrd": Format("rrd", setup_rrd, case_rrd),
}

from integrity_formats import FORMATS as _INTEGRITY  # noqa: E402  (bit flips of rad2's own files)

FORMATS.update(_INTEGRITY)
