"""Model checkpoints: one safetensors file, weights + JSON metadata, never unpickled.

Metadata (safetensors' string→string header):
  ``rad2.architecture``  e.g. ``rad2.generator.dit-token.v1``
  ``rad2.configs``       JSON {"model": ModelConfig, "plan": PlanConfig, "obs": ObsConfig, "bev": BEVConfig}
  ``rad2.version``       rad2 package version that wrote it
  ``rad2.sha256``        hash over the tensors (name, dtype, shape, bytes) — catches
                         corruption that leaves the header intact
  ``rad2.extra``         optional caller JSON (e.g. training step)

Loading rebuilds the model from the stored configs and checks architecture, keys,
shapes, dtypes and the hash; every failure is a :class:`Rad2InputError` naming the
file (and the key where one is at fault).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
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
    return json.dumps({
        "model": dataclasses.asdict(model.cfg),
        "plan": dataclasses.asdict(model.plan_cfg),
        "obs": dataclasses.asdict(model.obs_cfg),
        "bev": dataclasses.asdict(model.bev_cfg),
    }, sort_keys=True)


def _config_from_dict(cls, data: Any, path: Path, section: str):
    if not isinstance(data, dict):
        raise Rad2InputError(f"checkpoint config section {section!r} is not an object", file=path, field=section)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise Rad2InputError(f"checkpoint config does not match this version's {cls.__name__}", file=path,
                             field=f"{section}.{unknown[0]}")
    kwargs = {}
    for name, value in data.items():
        default = getattr(cls(), name)
        kwargs[name] = tuple(value) if isinstance(default, tuple) and isinstance(value, list) else value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError, Rad2InputError) as err:
        raise Rad2InputError(f"checkpoint config is invalid: {err}", file=path, field=section) from None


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
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        save_file(tensors, tmp, metadata=meta)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def read_checkpoint(path: str | os.PathLike) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    """(metadata, tensors on CPU) of a rad2 safetensors file; refuses anything else."""
    path = Path(path)
    if not path.is_file():
        raise Rad2InputError("checkpoint file does not exist", file=path)
    with open(path, "rb") as f:
        head = f.read(8)
    if head.startswith(_PICKLE_MAGIC):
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
    except json.JSONDecodeError:
        raise Rad2InputError("checkpoint config is not valid JSON", file=path, field="rad2.configs") from None
    if not isinstance(raw, dict) or set(raw) != set(CONFIG_CLASSES):
        raise Rad2InputError("checkpoint config does not match the expected sections", file=path, field="rad2.configs")
    cfgs = {k: _config_from_dict(c, raw[k], path, k) for k, c in CONFIG_CLASSES.items()}
    if expect is not None and cfgs["model"] != expect:
        diff = next(f.name for f in dataclasses.fields(ModelConfig)
                    if getattr(expect, f.name) != getattr(cfgs["model"], f.name))
        raise Rad2InputError("checkpoint model config does not match the expected config", file=path,
                             field=f"model.{diff}")
    model = cls(cfgs["model"], cfgs["plan"], cfgs["obs"], cfgs["bev"])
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
        return json.loads(meta.get("rad2.extra", "{}"))
    except json.JSONDecodeError:
        raise Rad2InputError("checkpoint extra metadata is not valid JSON", file=path, field="rad2.extra") from None


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> Generator | Discriminator:
    """Load whichever rad2 model the checkpoint holds (by its architecture name)."""
    meta, _ = read_checkpoint(path)
    cls = ARCHITECTURES.get(meta["rad2.architecture"])
    if cls is None:
        raise Rad2InputError(f"checkpoint architecture {meta['rad2.architecture']!r} is unknown", file=path,
                             field="rad2.architecture")
    return _load(path, cls, device, None)
