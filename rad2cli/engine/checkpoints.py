"""A run's checkpoints: the generator of a pretrain or rl run, and an rl run's discriminator."""

from __future__ import annotations

from pathlib import Path

from rad2cli.errors import Rad2InputError


CHECKPOINTS = ("best", "last")
"""Which of a run's saved checkpoints to load (``--checkpoint``)."""


def run_checkpoint(info: dict, which: str | None = None) -> Path:
    """The generator checkpoint of a pretrain run or of an rl run: ``which`` ("best" or
    "last"), or with None the best where one was saved, else the last."""
    if which is not None and which not in CHECKPOINTS:
        raise Rad2InputError(f"unknown checkpoint {which!r}; expected one of {', '.join(CHECKPOINTS)}",
                             field="checkpoint")
    ck = Path(info["path"]) / "checkpoints"
    for tag in ((which,) if which else CHECKPOINTS):
        for name in (f"{tag}.safetensors", f"generator_{tag}.safetensors"):
            if (ck / name).is_file():
                return ck / name
    what = f"{which} generator checkpoint" if which else "generator checkpoint"
    raise Rad2InputError(f"run {info['id']} has no {what}", file=ck, field="checkpoints")


def run_discriminator(info: dict, gen_ckpt: Path, device="cpu"):
    """The discriminator saved beside an rl run's generator checkpoint (None for pretrain runs)."""
    if info.get("command") != "rl":
        return None
    from rad2cli.models.checkpoint import load_discriminator

    path = gen_ckpt.with_name(gen_ckpt.name.replace("generator_", "discriminator_"))
    if not path.is_file():
        raise Rad2InputError(f"rl run {info['id']} has no discriminator checkpoint", file=path, field="checkpoints")
    return load_discriminator(path, device).eval()
