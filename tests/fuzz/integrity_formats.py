"""Bit flips in files rad2 wrote itself: a dataset version's files, a run's checkpoint
and its training state. Beyond the usual outcomes, a case is ``silent`` when the command
accepted data that decodes differently from what was written (or when ``rad2 datasets
verify`` calls a flipped dataset intact): the integrity checks exist to make that 0."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from fuzzlib import Format, cli, rad2_home

DATASET_FILES = ("clips.parquet", "tracks.parquet", "map.parquet", "manifest.json")
P_CLI = float(os.environ.get("RAD2_FUZZ_P_CLI", "0.04"))
"""Share of checkpoint / state cases consumed by the full CLI (``eval``, ``pretrain
--resume``; seconds each when accepted); the rest by the loader those commands call.
``RAD2_FUZZ_P_CLI=1`` runs every case through the CLI."""
TINY_PRETRAIN = ["--epochs", "1", "--max-steps", "4", "--batch-size", "4", "--val-clips", "2",
                 "--model", "d_model=32", "--model", "dit_layers=1", "--model", "fusion_layers=1"]


def flip_bits(rng: np.random.Generator, path: Path, lo: int = 0, hi: int | None = None) -> str:
    """Flip 1 (mostly) to 4 random bits of ``path`` within bytes [lo, hi); returns what."""
    b = bytearray(path.read_bytes())
    hi = len(b) if hi is None else hi
    n = 1 if rng.random() < 0.7 else int(rng.integers(2, 5))
    where = []
    for _ in range(n):
        k, bit = int(rng.integers(lo, hi)), int(rng.integers(8))
        b[k] ^= 1 << bit
        where.append(f"{k}.{bit}")
    path.write_bytes(bytes(b))
    return f"{path.name}: flip {','.join(where)}"


# --- a written dataset ---------------------------------------------------------------------------

def setup_written_dataset(d: Path) -> dict:
    import pyarrow.parquet as pq

    from rad2cli.recipes.ingest import ingest_synthetic

    home = d / "home"
    with rad2_home(home):
        ingest_synthetic("seed", 4, 0, workers=1)
    version = next((home / "datasets" / "seed").iterdir())
    tables = {f: pq.read_table(version / f) for f in DATASET_FILES if f.endswith(".parquet")}
    return {"home": home, "tables": tables, "manifest": json.loads((version / "manifest.json").read_text())}


def decoded_change(version: Path, seed: dict) -> str | None:
    """What now decodes differently from the seed (None: nothing), read without checksums."""
    import pyarrow.parquet as pq

    for f, t in seed["tables"].items():
        try:
            now = pq.read_table(version / f)
        except Exception:  # noqa: BLE001 - unreadable here cannot have been read silently either
            continue
        if not now.equals(t):
            return f"{f} decodes differently"
    try:
        if json.loads((version / "manifest.json").read_text()) != seed["manifest"]:
            return "manifest.json parses differently"
    except ValueError:
        pass
    return None


def case_written_dataset(seed: dict, rng: np.random.Generator, work: Path):
    from formats import _read_all, _reader_call

    from rad2cli.data.verify import verify_version

    h = work / "home"
    shutil.copytree(seed["home"], h)
    version = next((h / "datasets" / "seed").iterdir())
    what = flip_bits(rng, version / DATASET_FILES[int(rng.integers(len(DATASET_FILES)))])
    u = rng.random()
    with rad2_home(h):
        if u < 0.03:
            what += " -> sim run"
            result = cli(["sim", "run", "--dataset", "seed", "--planner", "log_replay", "--record", "0"])
        elif u < 0.25:
            what += " -> datasets show"
            result = cli(["datasets", "show", "seed", "--clips"])
        else:
            what += " -> read all clips"
            result = _reader_call(_read_all, h)
        if result[0] != "accepted":
            return (what, *result)
        changed = decoded_change(version, seed)
        if changed:
            return what, "silent", f"accepted, but {changed}"
        if all(c.status == "intact" for c in verify_version(version)):
            return what, "silent", "accepted, and datasets verify calls the flipped version intact"
    return what, "accepted", "values unchanged; datasets verify reports the file"


# --- a run's checkpoint and training state ---------------------------------------------------------

_RUN_SEED: dict = {}


def setup_run_files(d: Path) -> dict:
    """A home with a dataset and a tiny pretrain run (made once per process: both run
    formats share it, and cases only ever read copies)."""
    if _RUN_SEED and Path(_RUN_SEED["home"]).is_dir():
        return _RUN_SEED
    import torch

    from rad2cli.recipes.ingest import ingest_synthetic
    from rad2cli.models.checkpoint import read_checkpoint, read_training_state, state_digest

    home = d / "home"
    with rad2_home(home):
        ingest_synthetic("seed", 6, 0, workers=1)
        res = cli(["pretrain", "--dataset", "seed", *TINY_PRETRAIN])
        assert res[0] == "accepted", res
    run = next(p for p in (home / "runs").iterdir() if "-pretrain-" in p.name)
    ck = run / "checkpoints"
    _, tensors = read_checkpoint(ck / "last.safetensors")
    torch.set_num_threads(1)
    _RUN_SEED.update(home=home, run=run.name, tensors=tensors,
                     state_digest=state_digest(read_training_state(ck / "training_state.pt")))
    return _RUN_SEED


def _copy_run(seed: dict, work: Path) -> tuple[Path, Path]:
    h = work / "home"
    shutil.copytree(seed["home"], h)
    return h, h / "runs" / seed["run"] / "checkpoints"


def _load_generator_unchanged(p: Path, tensors: dict) -> str | None:
    import torch

    from rad2cli.models.checkpoint import load_generator

    sd = load_generator(p).state_dict()
    return None if all(torch.equal(sd[k], v) for k, v in tensors.items()) else "weights load changed"


def case_checkpoint_flip(seed: dict, rng: np.random.Generator, work: Path):
    from formats import _reader_call

    h, ck = _copy_run(seed, work)
    p = ck / "last.safetensors"
    what = flip_bits(rng, p)
    (ck / "best.safetensors").unlink(missing_ok=True)  # eval picks best first: make it read the flipped file
    with rad2_home(h):
        if rng.random() < P_CLI:
            what += " -> eval"
            result = cli(["eval", seed["run"], "--clips", "1", "--candidates", "4", "--baseline", "log_replay"])
        else:
            what += " -> load_generator"
            result = _reader_call(_load_generator_unchanged, p, seed["tensors"])
    if result[0] == "accepted":
        changed: list = []
        again = _reader_call(lambda: changed.append(_load_generator_unchanged(p, seed["tensors"])))
        if again[0] != "accepted" or changed[0]:
            return what, "silent", f"accepted a flipped checkpoint: {changed[0] if changed else again[1]}"
    return (what, *result)


def case_state_flip(seed: dict, rng: np.random.Generator, work: Path):
    from formats import _reader_call

    from rad2cli.models.checkpoint import read_training_state, state_digest

    h, ck = _copy_run(seed, work)
    p = ck / "training_state.pt"
    what = flip_bits(rng, p)
    with rad2_home(h):
        if rng.random() < P_CLI:
            what += " -> pretrain --resume"
            result = cli(["pretrain", "--resume", seed["run"], "--epochs", "2", "--max-steps", "8"])
        else:
            what += " -> read_training_state"
            result = _reader_call(read_training_state, p)
    if result[0] == "accepted":
        try:
            same = state_digest(read_training_state(p)) == seed["state_digest"]
        except Exception as err:  # noqa: BLE001
            return what, "traceback", f"accepted, then failed to reload: {err}"[:300]
        if not same:
            return what, "silent", "a changed training state was accepted"
    return (what, *result)


FORMATS = {
    "written_dataset": Format("written_dataset", setup_written_dataset, case_written_dataset),
    "checkpoint_flip": Format("checkpoint_flip", setup_run_files, case_checkpoint_flip),
    "state_flip": Format("state_flip", setup_run_files, case_state_flip),
}
