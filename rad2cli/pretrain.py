"""Imitation pretraining of the diffusion generator on expert futures (``rad2 pretrain``).

Samples are every ``sample_every``-th step of every training clip; each draw is
perturbed with probability ``augment.prob`` (BEV-Warp observation at the displaced
pose, target bending back to the logged path), so the generator learns to recover from
drift. A held-out share of clips gives validation ADE/FDE (first sample and best of M)
after each epoch. Checkpoints are safetensors (best by validation ADE, and last) plus a
``weights_only`` training state for ``--resume``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from rad2cli.errors import Rad2InputError
from rad2cli.models.encoders import ModelConfig
from rad2cli.samples import AugmentConfig, SampleSet, build_samples, draw
from rad2cli.sim.metrics import displacement_errors


@dataclass(frozen=True)
class PretrainConfig:
    """Imitation pretraining settings."""

    epochs: int = 8
    """Passes over the training samples."""
    batch_size: int = 64
    """Scenes per optimiser step."""
    lr: float = 1e-3
    """Peak AdamW learning rate (cosine decay to 5 % of it, 100-step warm-up)."""
    weight_decay: float = 1e-4
    val_fraction: float = 0.15
    """Share of clips held out for validation (split by clip, seeded)."""
    val_clips: int | None = None
    """Exact number of held-out clips (overrides val_fraction)."""
    sample_every: int = 5
    """Training samples every this many steps of a clip (0.5 s at 10 Hz)."""
    val_samples: int = 512
    """Validation samples evaluated per epoch (a fixed seeded subset)."""
    val_candidates: int = 8
    """M for the best-of-M validation ADE/FDE."""
    max_steps: int | None = None
    """Stop after this many optimiser steps in total (None: run all epochs)."""
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    model: ModelConfig = field(default_factory=ModelConfig)


def split_clips(ids: list[str], cfg: PretrainConfig, seed: int) -> tuple[list[str], list[str]]:
    """Seeded split of clip ids into (train, validation)."""
    n = len(ids)
    if n == 0:
        raise Rad2InputError("dataset has no clips", field="clips")
    if n == 1:
        return list(ids), list(ids)  # nothing to hold out: validate on the training clip
    k = cfg.val_clips if cfg.val_clips is not None else int(round(cfg.val_fraction * n))
    k = min(max(k, 1), n - 1)
    perm = np.random.default_rng([seed, 7]).permutation(n)
    val = sorted(ids[i] for i in perm[:k])
    vs = set(val)
    return [i for i in ids if i not in vs], val


def _lr(step: int, total: int, peak: float) -> float:
    warm = min(100, max(total // 10, 1))
    if step < warm:
        return peak * (step + 1) / warm
    p = min((step - warm) / max(total - warm, 1), 1.0)
    return peak * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * p)))


@torch.inference_mode()
def validate(gen, vs: SampleSet, idx: np.ndarray, candidates: int, seed: int, batch: int = 128) -> dict[str, float]:
    """ADE/FDE of the first sample and of the best of ``candidates`` on samples idx."""
    gen.eval()
    ade1, fde1, adem, fdem = [], [], [], []
    g = torch.Generator().manual_seed(seed)
    for lo in range(0, len(idx), batch):
        obs, target, mask, _ = draw(vs, idx[lo:lo + batch])
        pred = gen.sample(obs, candidates, generator=g).numpy()
        tgt, m = target.numpy(), mask.numpy()
        B, M = pred.shape[:2]
        a, f = displacement_errors(pred.reshape(B * M, -1, 2), np.repeat(tgt, M, 0), np.repeat(m, M, 0))
        a, f = a.reshape(B, M), f.reshape(B, M)
        ade1.append(a[:, 0]), fde1.append(f[:, 0])
        best = np.nanargmin(np.where(np.isnan(a), np.inf, a), 1)
        adem.append(a[np.arange(B), best]), fdem.append(f[np.arange(B), best])
    gen.train()
    cat = lambda x: float(np.nanmean(np.concatenate(x)))  # noqa: E731
    return {"val/ade": cat(ade1), "val/fde": cat(fde1), f"val/minade@{candidates}": cat(adem),
            f"val/minfde@{candidates}": cat(fdem)}


def _save_state(path: Path, opt, epoch: int, step: int, best: float, rng: np.random.Generator) -> None:
    state = {"optimizer": opt.state_dict(), "epoch": epoch, "step": step, "best_val_ade": best,
             "rng": json.dumps(rng.bit_generator.state)}
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def pretrain(dataset: str, cfg: PretrainConfig = PretrainConfig(), *, seed: int = 0, resume: str | None = None,
             on_event=None, argv: list[str] | None = None) -> str:
    """Train the generator on ``dataset``; returns the run id. ``on_event(kind, info)`` reports progress."""
    from rad2cli.data.store import open_dataset
    from rad2cli.models.checkpoint import load_generator
    from rad2cli.models.generator import Generator
    from rad2cli.tracking.runs import find_run, start_run

    torch.manual_seed(seed)
    start_epoch, step, best = 0, 0, float("inf")
    parent = None
    if resume is not None:
        parent = find_run(resume)
        if parent.get("command") != "pretrain":
            raise Rad2InputError(f"run {parent['id']} is a {parent.get('command')!r} run, not pretrain", field="resume")
        last = Path(parent["path"]) / "checkpoints" / "last.safetensors"
        state_p = Path(parent["path"]) / "checkpoints" / "training_state.pt"
        if not last.is_file() or not state_p.is_file():
            raise Rad2InputError("run has no checkpoint to resume from", file=last, field="resume")
        old = parent["config"]
        dataset = old["dataset"]
        seed = parent.get("seed", seed)
    ds = open_dataset(dataset)
    train_ids, val_ids = split_clips(ds.clip_ids, cfg, seed)
    config = {"dataset": ds.ref, **asdict(cfg)}
    parents = {"datasets": [ds.ref], "runs": [parent["id"]] if parent else []}
    with start_run("pretrain", config=config, seed=seed, parents=parents, argv=argv) as run:
        (run.path / "split.json").write_text(json.dumps({"train": train_ids, "val": val_ids}))
        if on_event:
            on_event("status", f"rasterising samples of {len(train_ids)} training and {len(val_ids)} validation clips")
        ts = build_samples(ds.clips(train_ids), cfg.sample_every, bev_cfg=Generator().bev_cfg)
        vs = build_samples(ds.clips(val_ids), cfg.sample_every, bev_cfg=ts.bev_cfg)
        vrng = np.random.default_rng([seed, 11])
        vidx = np.sort(vrng.choice(len(vs), size=min(cfg.val_samples, len(vs)), replace=False))
        if resume is not None:
            gen = load_generator(last)
        else:
            gen = Generator(cfg.model)
        opt = torch.optim.AdamW(gen.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        rng = np.random.default_rng([seed, 3])
        if resume is not None:
            st = torch.load(state_p, weights_only=True)
            opt.load_state_dict(st["optimizer"])
            start_epoch, step, best = int(st["epoch"]) + 1, int(st["step"]), float(st["best_val_ade"])
            rng.bit_generator.state = json.loads(st["rng"])
        steps_per_epoch = max(len(ts) // cfg.batch_size, 1)
        total = steps_per_epoch * cfg.epochs if cfg.max_steps is None else min(cfg.max_steps, steps_per_epoch * cfg.epochs)
        run.update(samples={"train": len(ts), "val": len(vs), "val_evaluated": len(vidx)},
                   parameters=sum(p.numel() for p in gen.parameters()))
        if on_event:
            on_event("start", {"total": total, "done": step, "train_samples": len(ts), "val_samples": len(vs)})
        ck = run.checkpoints_dir
        live = _LiveRecording(run)
        try:
            _train_loop(gen, opt, ts, vs, vidx, cfg, run, live, ck, rng, seed, start_epoch, step, best, total, on_event)
        finally:
            live.close()
        return run.id


def _train_loop(gen, opt, ts, vs, vidx, cfg, run, live, ck, rng, seed, start_epoch, step, best, total, on_event):
    """Epochs of IL steps with validation, checkpoints and metrics after each epoch."""
    from rad2cli.models.checkpoint import save_checkpoint

    steps_per_epoch = max(len(ts) // cfg.batch_size, 1)
    tg = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    seen = 0
    gen.train()
    for epoch in range(start_epoch, cfg.epochs):
        if step >= total:
            break
        order = rng.permutation(len(ts))
        for b in range(steps_per_epoch):
            if step >= total:
                break
            idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            obs, target, mask, _ = draw(ts, idx, rng, cfg.augment)
            for g in opt.param_groups:
                g["lr"] = _lr(step, total, cfg.lr)
            loss, logs = gen.loss(obs, target, mask, generator=tg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            gn = torch.nn.utils.clip_grad_norm_(gen.parameters(), 1.0)
            opt.step()
            step += 1
            seen += len(idx)
            values = {"train/loss": logs["loss"], "train/mse_m2": logs["mse_m2"], "train/grad_norm": float(gn),
                      "train/lr": opt.param_groups[0]["lr"], "train/samples_per_s": seen / (time.perf_counter() - t0)}
            run.log_metrics(step, values)
            live.log(step, values)
            if on_event:
                on_event("step", {"step": step, "loss": logs["loss"], "epoch": epoch})
        val = validate(gen, vs, vidx, cfg.val_candidates, seed)
        run.log_metrics(step, {**val, "epoch": epoch})
        live.log(step, val)
        extra = {"run": run.id, "epoch": epoch, "step": step, **val}
        save_checkpoint(gen, ck / "last.safetensors", extra)
        if val["val/ade"] < best:
            best = val["val/ade"]
            save_checkpoint(gen, ck / "best.safetensors", extra)
        _save_state(ck / "training_state.pt", opt, epoch, step, best, rng)
        if on_event:
            on_event("epoch", {"epoch": epoch, **val})
    run.update(results={"best_val_ade": best, "steps": step,
                        "train_samples_per_s": seen / max(time.perf_counter() - t0, 1e-9)})


class _LiveRecording:
    """Losses and validation metrics streamed to the run's recording on ``train_step``
    (a run killed mid-way leaves a recording that ``rad2 runs show`` reports as cut short).
    A no-op when the viewer package is unavailable."""

    def __init__(self, run):
        try:
            from rad2cli.viz.recording import Recorder
            from rad2cli.viz.training import log_training_scalars
        except ImportError:
            self.rec = None
            return
        self.rec = Recorder(run.path / "recording.rrd", run.id, "train")
        self._log = log_training_scalars

    def log(self, step: int, values: dict) -> None:
        if self.rec is not None:  # entities train/<name>: "train/loss" -> train/loss, "val/ade" -> train/val/ade
            self._log(self.rec, step, {k.removeprefix("train/"): v for k, v in values.items()})

    def close(self) -> None:
        if self.rec is not None:
            self.rec.close()


def model_config(pairs: list[str]) -> ModelConfig:
    """A ModelConfig from ``KEY=VALUE`` strings (e.g. ``d_model=192``, ``dit_layers=6``)."""
    import dataclasses

    fields = {f.name: f for f in dataclasses.fields(ModelConfig)}
    kw = {}
    for p in pairs:
        key, sep, val = p.partition("=")
        if not sep or key not in fields:
            raise Rad2InputError(f"--model takes KEY=VALUE with KEY one of {', '.join(fields)}; got {p!r}", field="model")
        default = getattr(ModelConfig(), key)
        try:
            if isinstance(default, tuple):
                kw[key] = tuple(type(default[0])(v) for v in val.split(","))
            else:
                kw[key] = type(default)(val)
        except ValueError:
            raise Rad2InputError(f"--model {key}: {val!r} is not a {type(default).__name__}", field=key) from None
    return ModelConfig(**kw)


def with_overrides(cfg: PretrainConfig, **kw) -> PretrainConfig:
    """Replace the given top-level fields (None values are ignored)."""
    return replace(cfg, **{k: v for k, v in kw.items() if v is not None})
