"""Model checkpoints: one safetensors file, weights + JSON metadata, never unpickled.

Metadata (safetensors' string→string header):
  ``rad2.architecture``  e.g. ``rad2.generator.dit-token.v1``
  ``rad2.configs``       JSON {"model": ModelConfig, "plan": PlanConfig, "obs": ObsConfig, "bev": BEVConfig}
  ``rad2.version``       rad2 package version that wrote it
  ``rad2.sha256``        hash over the tensors (name, dtype, shape, bytes) — catches
                         corruption that leaves the header intact
  ``rad2.extra``         optional caller JSON (e.g. training step; pretraining adds how the
                         anchors were fitted)

A generator pretrained for the truncated sampler (``model.sampler`` "truncated") holds its
anchors as the tensor ``anchors`` (num_anchors, Tp, 2), beside the weights.

Loading rebuilds the model from the stored configs and checks architecture, keys,
shapes, dtypes and the hash; every failure is a :class:`Rad2InputError` naming the
file (and the key where one is at fault).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from rad2cli import __version__
from rad2cli.errors import Rad2InputError
from rad2cli.models.discriminator import Discriminator
from rad2cli.models.encoders import ModelConfig
from rad2cli.models.generator import Generator
from rad2cli.paths import disk_full_error, is_disk_full
from rad2cli.sim.types import BEVConfig, ObsConfig, PlanConfig

CONFIG_CLASSES = {"model": ModelConfig, "plan": PlanConfig, "obs": ObsConfig, "bev": BEVConfig}
ARCHITECTURES: dict[str, type] = {Generator.architecture: Generator, Discriminator.architecture: Discriminator}
_PICKLE_MAGIC = (b"\x80", b"PK\x03\x04")  # raw pickle protocol ≥ 2, torch.save zip archive


def _tensor_hash(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for k in sorted(tensors):
        t = tensors[k].detach().cpu().contiguous()
        h.update(f"{k}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def configs_to_json(model: torch.nn.Module) -> str:
    model_cfg = dataclasses.asdict(model.cfg)
    if model_cfg.get("disc_encoder") == "own":  # the default: checkpoints stay as they were before the field
        del model_cfg["disc_encoder"]
    return json.dumps({
        "model": model_cfg,
        "plan": dataclasses.asdict(model.plan_cfg),
        "obs": dataclasses.asdict(model.obs_cfg),
        "bev": dataclasses.asdict(model.bev_cfg),
    }, sort_keys=True)


MAX_CONFIG_INT = 1 << 20
"""Largest integer a stored config may hold (sizes, counts); beyond it the file is refused
before any model is built (a forged size must not allocate terabytes)."""


def _config_value(default: Any, value: Any, path: Path, where: str) -> Any:
    """``value`` checked against the type of the field's ``default`` (and made a tuple where
    the default is one)."""
    def bad(why: str):
        raise Rad2InputError(f"checkpoint config value {why}", file=path, field=where)

    if isinstance(default, bool):
        if not isinstance(value, bool):
            bad("is not a boolean")
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            bad("is not an integer")
        if not 0 <= value <= MAX_CONFIG_INT:
            bad(f"{value} is outside 0..{MAX_CONFIG_INT}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            bad("is not a finite number")
        value = float(value)
    elif isinstance(default, str):
        if not isinstance(value, str):
            bad("is not a string")
    elif isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or len(value) > 64:
            bad("is not a list")
        proto = default[0] if default else value[0] if value else None
        value = tuple(_config_value(proto, v, path, f"{where}[{i}]") for i, v in enumerate(value))
    elif default is None:
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float, str))):
            bad("has an unexpected type")
    return value


def _config_from_dict(cls, data: Any, path: Path, section: str):
    if not isinstance(data, dict):
        raise Rad2InputError(f"checkpoint config section {section!r} is not an object", file=path, field=section)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise Rad2InputError(f"checkpoint config does not match this version's {cls.__name__}", file=path,
                             field=f"{section}.{unknown[0]}")
    base = cls()
    kwargs = {name: _config_value(getattr(base, name), value, path, f"{section}.{name}")
              for name, value in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError, ZeroDivisionError, OverflowError, Rad2InputError) as err:
        raise Rad2InputError(f"checkpoint config is invalid: {err}", file=path, field=section) from None


def _atomic_write(path: Path, write) -> None:
    """``write(tmp)`` into a temporary file beside ``path``, then rename it into place. A full
    disk (also as safetensors' own error type) raises :class:`Rad2InputError`; nothing
    temporary or partial is left either way."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        os.close(fd)
        write(tmp)
        os.replace(tmp, path)
    except OSError as err:
        if is_disk_full(err) or "No space left" in str(err):
            raise disk_full_error(err, path) from None
        raise
    except Exception as err:  # safetensors reports I/O failures as its own SafetensorError
        if "No space left" in str(err) or "os error 28" in str(err):
            raise disk_full_error(err, path) from None
        raise
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def save_checkpoint(model: Generator | Discriminator, path: str | os.PathLike, extra: dict | None = None) -> Path:
    """Write ``model`` to ``path`` (a .safetensors file) atomically; returns the path."""
    path = Path(path)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {
        "rad2.architecture": model.architecture,
        "rad2.configs": configs_to_json(model),
        "rad2.version": __version__,
        "rad2.sha256": _tensor_hash(tensors),
        "rad2.extra": json.dumps(extra or {}, sort_keys=True),
    }
    _atomic_write(path, lambda tmp: save_file(tensors, tmp, metadata=meta))
    return path


def read_checkpoint(path: str | os.PathLike) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    """(metadata, tensors on CPU) of a rad2 safetensors file; refuses anything else."""
    path = Path(path)
    if not path.is_file():
        raise Rad2InputError("checkpoint file does not exist", file=path)
    with open(path, "rb") as f:
        head = f.read(9)
    # a safetensors file opens with its header length (u64 little-endian) and "{": a length
    # whose low byte is 0x80 must not read as a pickle's protocol byte
    n = int.from_bytes(head[:8], "little")
    is_safetensors = len(head) == 9 and head[8:9] == b"{" and 0 < n <= path.stat().st_size - 8
    if not is_safetensors and head.startswith(_PICKLE_MAGIC):
        raise Rad2InputError("checkpoint is a pickle/torch.save file; only safetensors checkpoints are loaded "
                             "(pickles can run arbitrary code)", file=path)
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as err:  # safetensors raises its own error types for bad headers / truncation
        raise Rad2InputError(f"checkpoint is not a valid safetensors file (corrupt or truncated): {err}",
                             file=path) from None
    if "rad2.architecture" not in meta or "rad2.configs" not in meta:
        raise Rad2InputError("checkpoint has no rad2 metadata", file=path, field="rad2.architecture")
    if meta.get("rad2.sha256") and _tensor_hash(tensors) != meta["rad2.sha256"]:
        raise Rad2InputError("checkpoint tensors do not match their recorded hash (corrupt file)", file=path,
                             field="rad2.sha256")
    return meta, tensors


def _load(path: str | os.PathLike, cls: type, device: str | torch.device, expect: ModelConfig | None):
    path = Path(path)
    meta, tensors = read_checkpoint(path)
    arch = meta["rad2.architecture"]
    if arch != cls.architecture:
        raise Rad2InputError(f"checkpoint architecture {arch!r} does not match {cls.architecture!r}", file=path,
                             field="rad2.architecture")
    try:
        raw = json.loads(meta["rad2.configs"])
    except (json.JSONDecodeError, RecursionError):
        raise Rad2InputError("checkpoint config is not valid JSON", file=path, field="rad2.configs") from None
    if not isinstance(raw, dict) or set(raw) != set(CONFIG_CLASSES):
        raise Rad2InputError("checkpoint config does not match the expected sections", file=path, field="rad2.configs")
    cfgs = {k: _config_from_dict(c, raw[k], path, k) for k, c in CONFIG_CLASSES.items()}
    if expect is not None and cfgs["model"] != expect:
        diff = next(f.name for f in dataclasses.fields(ModelConfig)
                    if getattr(expect, f.name) != getattr(cfgs["model"], f.name))
        raise Rad2InputError("checkpoint model config does not match the expected config", file=path,
                             field=f"model.{diff}")
    try:
        model = cls(cfgs["model"], cfgs["plan"], cfgs["obs"], cfgs["bev"])
    except (TypeError, ValueError, RuntimeError, ZeroDivisionError, OverflowError, IndexError, KeyError,
            AssertionError, MemoryError) as err:
        detail = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        raise Rad2InputError(f"checkpoint config cannot build a model: {detail}", file=path,
                             field="rad2.configs") from None
    want = model.state_dict()
    for key in sorted(set(want) | set(tensors)):
        if key not in tensors:
            raise Rad2InputError("checkpoint does not match its architecture: missing tensor", file=path, field=key)
        if key not in want:
            raise Rad2InputError("checkpoint does not match its architecture: unexpected tensor", file=path, field=key)
        if tensors[key].shape != want[key].shape or tensors[key].dtype != want[key].dtype:
            raise Rad2InputError(
                f"checkpoint does not match its config: {tuple(tensors[key].shape)} {tensors[key].dtype} vs "
                f"{tuple(want[key].shape)} {want[key].dtype}", file=path, field=key)
    model.load_state_dict(tensors, strict=True)
    model.checkpoint_path = str(path)  # named by errors about this model's use (e.g. a sampler it was not trained for)
    return model.to(device).eval()


def load_generator(path: str | os.PathLike, device: str | torch.device = "cpu",
                   expect: ModelConfig | None = None) -> Generator:
    """Rebuild a :class:`Generator` from a checkpoint (eval mode). ``expect``: refuse a
    checkpoint whose ModelConfig differs."""
    return _load(path, Generator, device, expect)


def load_discriminator(path: str | os.PathLike, device: str | torch.device = "cpu",
                       expect: ModelConfig | None = None) -> Discriminator:
    """Rebuild a :class:`Discriminator` from a checkpoint (eval mode)."""
    return _load(path, Discriminator, device, expect)


def checkpoint_extra(path: str | os.PathLike) -> dict:
    """The caller JSON stored with :func:`save_checkpoint` (``extra``)."""
    meta, _ = read_checkpoint(path)
    try:
        extra = json.loads(meta.get("rad2.extra", "{}"))
    except (json.JSONDecodeError, RecursionError):
        raise Rad2InputError("checkpoint extra metadata is not valid JSON", file=path, field="rad2.extra") from None
    if not isinstance(extra, dict):
        raise Rad2InputError("checkpoint extra metadata is not a JSON object", file=path, field="rad2.extra")
    return extra


STATE_HASH = "rad2.sha256"
"""Key of a training state's content hash (:func:`state_digest`): torch's zip reader does
not check CRCs, so without it a flipped bit in a tensor loads as a changed value."""


def state_digest(obj: Any) -> str:
    """Hex SHA-256 over a tree of dicts, lists, tuples, tensors and scalars, in a canonical
    order (dict items sorted by type and key); the tree's own ``STATE_HASH`` is left out."""
    h = hashlib.sha256()

    def walk(o: Any) -> None:
        if isinstance(o, torch.Tensor):
            t = o.detach().cpu().contiguous()
            h.update(f"T{t.dtype}{tuple(t.shape)}|".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")  # 0-d: Adam step
        elif isinstance(o, dict):
            items = sorted((((type(k).__name__, repr(k)), v) for k, v in o.items() if k != STATE_HASH),
                           key=lambda kv: kv[0])
            h.update(f"D{len(items)}|".encode())
            for key, v in items:
                h.update(f"{key[0]}:{key[1]}|".encode())
                walk(v)
        elif isinstance(o, (list, tuple)):
            h.update(f"{type(o).__name__[0]}{len(o)}|".encode())
            for v in o:
                walk(v)
        else:
            h.update(f"{type(o).__name__}:{o!r}|".encode())

    walk(obj)
    return h.hexdigest()


def save_training_state(path: str | os.PathLike, state: dict) -> Path:
    """``torch.save`` a training state (tensors and plain containers only) atomically:
    a temporary file beside ``path``, then a rename. A full disk raises
    :class:`Rad2InputError` and leaves neither a temporary nor a partial file. The state
    carries its :func:`state_digest` under ``STATE_HASH``."""
    import io

    path = Path(path)
    buf = io.BytesIO()  # serialised in memory first: torch's own writer hides ENOSPC behind a RuntimeError
    torch.save({**state, STATE_HASH: state_digest(state)}, buf)

    def write(tmp):
        with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_TRUNC), "wb") as f:
            f.write(buf.getbuffer())

    _atomic_write(path, write)
    return path


_STATE_KEYS = {"optimizer": dict, "epoch": int, "step": int, "best_val_ade": float, "rng": str}


def _check_optimizer_state(sd: dict, opt: torch.optim.Optimizer, path: Path) -> None:
    """The stored optimizer state fits ``opt``: same groups and hyper-parameter types,
    per-parameter tensors of the parameter's shape, finite, with one key set for all."""
    def bad(why: str, field: str):
        raise Rad2InputError(f"training state optimizer {why}", file=path, field=f"optimizer.{field}")

    params = [p for g in opt.param_groups for p in g["params"]]
    groups, state = sd.get("param_groups"), sd.get("state")
    if not isinstance(groups, list) or not isinstance(state, dict):
        bad("lacks param_groups/state", "param_groups")
    ref = opt.state_dict()["param_groups"]
    if len(groups) != len(ref):
        bad(f"has {len(groups)} parameter groups, expected {len(ref)}", "param_groups")
    for i, (g, r) in enumerate(zip(groups, ref)):
        if not isinstance(g, dict) or set(g) != set(r):
            bad("parameter group keys differ", f"param_groups.{i}")
        for k, want in r.items():
            got = g[k]
            if k == "params":
                if got != want:
                    bad("parameter ids differ", f"param_groups.{i}.params")
            elif isinstance(want, bool) or want is None or isinstance(want, str):
                if type(got) is not type(want):
                    bad("hyper-parameter has the wrong type", f"param_groups.{i}.{k}")
            elif isinstance(want, (int, float)):
                if isinstance(got, bool) or not isinstance(got, (int, float)) or not math.isfinite(got):
                    bad("hyper-parameter is not a finite number", f"param_groups.{i}.{k}")
            elif isinstance(want, (tuple, list)):
                if not isinstance(got, (tuple, list)) or len(got) != len(want) or not all(
                        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in got):
                    bad("hyper-parameter is not a list of finite numbers", f"param_groups.{i}.{k}")
    keys = None
    for pid, entry in state.items():
        if not isinstance(pid, int) or isinstance(pid, bool) or not 0 <= pid < len(params):
            bad(f"state for unknown parameter {pid!r}", "state")
        if not isinstance(entry, dict) or not entry:
            bad("per-parameter state is not a dict of tensors", f"state.{pid}")
        if keys is None:
            keys = set(entry)
        elif set(entry) != keys:
            bad("per-parameter states hold different keys", f"state.{pid}")
        for k, t in entry.items():
            if not isinstance(t, torch.Tensor):
                bad("per-parameter state is not a tensor", f"state.{pid}.{k}")
            if t.is_floating_point() and not bool(torch.isfinite(t).all()):
                bad("per-parameter state holds NaN or infinite values", f"state.{pid}.{k}")
            if k == "step":
                if t.numel() != 1 or float(t) < 0:
                    bad("step is not a non-negative scalar", f"state.{pid}.step")
            elif t.shape != params[pid].shape or t.dtype != params[pid].dtype:
                bad(f"tensor {tuple(t.shape)} {t.dtype} does not fit the parameter {tuple(params[pid].shape)}",
                    f"state.{pid}.{k}")


def load_training_state(path: str | os.PathLike, opt: torch.optim.Optimizer, rng) -> tuple[int, int, float]:
    """Restore ``opt`` and ``rng`` (a numpy Generator) from a ``training_state.pt`` written
    by pretraining; returns (epoch, step, best_val_ade). Loaded with
    ``torch.load(weights_only=True)`` (tensors and plain containers only, no callables);
    every failure is a :class:`Rad2InputError` naming the file and the field."""
    path = Path(path)
    st = read_training_state(path)
    for key, typ in _STATE_KEYS.items():
        v = st.get(key)
        ok = isinstance(v, typ) and not isinstance(v, bool) or (typ is float and isinstance(v, int) and
                                                                 not isinstance(v, bool))
        if not ok:
            raise Rad2InputError(f"training state field is missing or not a {typ.__name__}", file=path, field=key)
    if st["epoch"] < 0 or st["step"] < 0:
        raise Rad2InputError("training state epoch/step is negative", file=path, field="step")
    try:
        rng_state = json.loads(st["rng"])
        probe = type(rng.bit_generator)()
        probe.state = rng_state  # validate on a throw-away generator first
    except (json.JSONDecodeError, RecursionError, TypeError, ValueError, KeyError, OverflowError):
        raise Rad2InputError("training state rng is not a valid bit-generator state", file=path, field="rng") from None
    _check_optimizer_state(st["optimizer"], opt, path)
    try:
        opt.load_state_dict(st["optimizer"])
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, RuntimeError) as err:
        detail = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        raise Rad2InputError(f"training state does not fit this optimizer: {detail}", file=path,
                             field="optimizer") from None
    rng.bit_generator.state = rng_state
    return st["epoch"], st["step"], float(st["best_val_ade"])


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> Generator | Discriminator:
    """Load whichever rad2 model the checkpoint holds (by its architecture name)."""
    meta, _ = read_checkpoint(path)
    cls = ARCHITECTURES.get(meta["rad2.architecture"])
    if cls is None:
        raise Rad2InputError(f"checkpoint architecture {meta['rad2.architecture']!r} is unknown", file=path,
                             field="rad2.architecture")
    return _load(path, cls, device, None)


# --------------------------------------------------------------------------- verification

def read_training_state(path: str | os.PathLike, required: tuple[str, ...] = ()) -> dict:
    """A training state loaded with ``torch.load(weights_only=True)``, its recorded hash
    checked (states written before the hash existed load without that check) and the
    ``required`` keys present; every failure is one :class:`Rad2InputError` naming the file."""
    st, _ = _read_state(Path(path), required)
    return st


def _read_state(path: Path, required: tuple[str, ...]) -> tuple[dict, bool]:
    """(state without its hash, whether a hash was recorded); see :func:`read_training_state`."""
    import pickle
    import zipfile

    try:
        st = torch.load(path, weights_only=True, map_location="cpu")
    except FileNotFoundError:
        raise Rad2InputError("training state file does not exist", file=path) from None
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, KeyError, IndexError,
            AttributeError, OverflowError, MemoryError, zipfile.BadZipFile, OSError, UnicodeDecodeError) as err:
        detail = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        raise Rad2InputError(f"training state is corrupt, truncated or not weights-only: {detail}", file=path) from None
    if not isinstance(st, dict):
        raise Rad2InputError("training state is not a dict", file=path)
    want = st.pop(STATE_HASH, None)
    try:
        got = state_digest(st) if want is not None else None
    except (RecursionError, TypeError, ValueError, RuntimeError):
        got = None  # a tree the digest cannot walk was not written by save_training_state
    if want is not None and (not isinstance(want, str) or got != want):
        raise Rad2InputError("training state does not match its recorded hash (corrupt file)", file=path,
                             field=STATE_HASH)
    missing = [k for k in required if k not in st]
    if missing:
        raise Rad2InputError("training state lacks a field", file=path, field=missing[0])
    return st, want is not None


def safetensors_layout(path: str | os.PathLike) -> tuple[int, int]:
    """(header bytes, data bytes) of a safetensors file, checked against its size: the
    header parses, every tensor's offsets fit its dtype and shape, and the data ends where
    the file does."""
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(8)
        n = int.from_bytes(head, "little") if len(head) == 8 else -1
        if not 0 < n <= size - 8:
            raise Rad2InputError(f"safetensors header length {n} does not fit a {size}-byte file", file=path)
        try:
            header = json.loads(f.read(n))
        except (ValueError, RecursionError):
            raise Rad2InputError("safetensors header is not valid JSON", file=path) from None
    if not isinstance(header, dict):
        raise Rad2InputError("safetensors header is not a JSON object", file=path)
    itemsize = {"F64": 8, "F32": 4, "F16": 2, "BF16": 2, "I64": 8, "I32": 4, "I16": 2, "I8": 1, "U8": 1, "BOOL": 1}
    end = 0
    for k, v in header.items():
        if k == "__metadata__":
            continue
        try:
            a, b = (int(x) for x in v["data_offsets"])
            want = itemsize[v["dtype"]] * math.prod(int(d) for d in v["shape"])
        except (KeyError, TypeError, ValueError):
            raise Rad2InputError("safetensors header entry is malformed", file=path, field=k) from None
        if b - a != want or a < 0:
            raise Rad2InputError(f"tensor spans {b - a} bytes, its dtype and shape need {want}", file=path, field=k)
        end = max(end, b)
    if 8 + n + end != size:
        raise Rad2InputError(f"file is {size} bytes, its header describes {8 + n + end}", file=path)
    return n, end


def verify_checkpoint(path: str | os.PathLike) -> str:
    """Check a checkpoint as loading would, without keeping the model: the safetensors
    layout and size, the tensor hash, the architecture and configs, and every tensor's
    shape and dtype against the model those configs build. Returns a one-line summary."""
    _, data = safetensors_layout(path)
    model = load_model(path)
    params = sum(p.numel() for p in model.state_dict().values())
    return f"{model.architecture}, {len(model.state_dict())} tensors, {params:,} values, {data:,} data bytes"


def verify_training_state(path: str | os.PathLike) -> str:
    """Check a training state as ``--resume`` would load it; returns a one-line summary."""
    st, hashed = _read_state(Path(path), ())
    return f"{len(st)} fields" + (", hash verified" if hashed else ", no hash recorded (older run)")
