"""Imitation pretraining of the diffusion generator on expert futures (``rad2 pretrain``).

Samples are every ``sample_every``-th step of every training clip; each draw is
perturbed with probability ``augment.prob`` (BEV-Warp observation at the displaced
pose, target bending back to the logged path), so the generator learns to recover from
drift. A held-out share of clips gives validation ADE/FDE (first sample and best of M)
after each epoch. Checkpoints are safetensors (best by validation ADE, and last) plus a
``weights_only`` training state for ``--resume``. A generator for the truncated sampler
(``--sampler truncated``) first fits its anchors to the training samples' expert futures
(:func:`fit_generator_anchors`, seeded) and trains on the truncated objective.

Samples stream (:class:`~rad2cli.engine.samples.SampleSource`): clips are read ``chunk_clips``
at a time, each epoch in a new shuffled chunk order, and every batch's rasters are drawn
when it is used, so memory does not grow with the dataset.

The recipe (:class:`PretrainRecipe`, torchtune-style, no inheritance): ``setup`` (model,
optimiser, sample streams), ``resume`` (weights, optimiser, random states and counters
of a run's last checkpoint), ``train_epoch``, ``validate``, ``save_checkpoint``,
``cleanup``, and the loop's protocol (:class:`rad2cli.recipes.loop.Recipe`: a unit is an
epoch); :func:`pretrain` wires it to a run and :func:`~rad2cli.recipes.loop.run_recipe`
runs it. A resumed run continues bit-identically
on CPU: it keeps every setting of the run it resumes (:func:`resume_config`, merged as any
run's settings are: :func:`rad2cli.config_files.resolve`) and restores the numpy and torch
random states with the optimiser. A run saves its resolved config as ``config.toml`` (the
model and augmentation as tables); ``rad2 pretrain --config`` re-runs it.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.models.encoders import ModelConfig
from rad2cli.recipes.loop import run_recipe
from rad2cli.engine.samples import AugmentConfig, SampleSet, SampleSource, chunked_order, draw, fixed_chunks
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
    chunk_clips: int = 64
    """Clips read at a time when streaming samples (two chunks are held at once)."""
    anchor_samples: int = 8192
    """Truncated sampler only: the anchors are K-means centres of the expert futures of a
    seeded subset of this many training samples (at the logged pose, no augmentation)."""
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    device: str = "cpu"
    """Where the generator trains: "cpu" or "cuda[:N]" (rad2cli.models.device; samples are
    still drawn on the CPU)."""

    def __post_init__(self) -> None:
        from rad2cli.models.device import check_device_name

        check_device_name(self.device)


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
def validate(gen, vs: SampleSet | SampleSource, idx: np.ndarray, candidates: int, seed: int,
             batch: int = 128) -> dict[str, float]:
    """ADE/FDE of the first sample and of the best of ``candidates`` on samples idx (of a
    SampleSet, or of a SampleSource read in clip order)."""
    gen.eval()
    ade1, fde1, adem, fdem = [], [], [], []
    g = torch.Generator().manual_seed(seed)
    chunks = fixed_chunks(vs.num_clips, vs.chunk_clips) if isinstance(vs, SampleSource) else None
    for lo in range(0, len(idx), batch):
        part = idx[lo:lo + batch]
        obs, target, mask, _ = draw(vs, part) if chunks is None else vs.draw(part, chunks)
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


def expert_residuals(gen, src: SampleSource, max_samples: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalised expert residuals z0 (N, Tp, 2) and masks (N, Tp) of a seeded subset of at
    most ``max_samples`` samples of ``src`` at their logged poses (no rasters drawn; each
    chunk of clips is read once)."""
    from rad2cli.sim.observation import logged_future
    from rad2cli.sim.scene import ego_motion_from_log, pack_scenes

    n = min(int(max_samples), len(src))
    idx = np.sort(np.random.default_rng([seed, 13]).choice(len(src), size=n, replace=False))
    zs, ms = [], []
    for lo in range(0, src.num_clips, src.chunk_clips):
        sel = idx[(src.clip[idx] >= lo) & (src.clip[idx] < lo + src.chunk_clips)]
        if len(sel) == 0:
            continue
        scene = pack_scenes(src.load(src.clip_ids[lo:lo + src.chunk_clips]))
        s, t = src.clip[sel] - lo, src.step[sel]
        fut, mask = logged_future(scene, s, t, scene.ego_log[s, t], src.plan)
        ego = torch.from_numpy(ego_motion_from_log(scene, s, t).astype(np.float32))
        with torch.no_grad():
            zs.append(gen.normalise(fut[:, None], ego)[:, 0] * mask[..., None])
        ms.append(mask)
    return torch.cat(zs), torch.cat(ms)


def fit_generator_anchors(gen, src: SampleSource, max_samples: int, seed: int) -> dict:
    """Fit ``gen.anchors`` (truncated sampler) to the training samples' expert futures
    (rad2cli.models.anchors, K-means seeded by ``seed``); returns how (for the checkpoint)."""
    from rad2cli.models.anchors import fit_anchors

    z0, mask = expert_residuals(gen, src, max_samples, seed)
    anchors, info = fit_anchors(z0, mask, gen.cfg.num_anchors, seed)
    with torch.no_grad():
        gen.anchors.copy_(anchors)
    return {**info, "seed": int(seed), "space": "normalised residual"}


def config_from_dict(d: dict[str, Any]) -> PretrainConfig:
    """A PretrainConfig from a run's stored config (``asdict`` of one; unknown keys such as
    ``dataset`` ignored, missing ones default, nested augment/model rebuilt)."""
    from rad2cli.config_files import from_dict

    return from_dict(PretrainConfig, d)


def resume_config(run: dict, overrides: dict[str, Any] | None = None, *, config_file: Path | None = None,
                  sets: list[str] = ()) -> PretrainConfig:
    """The config of a resumed run: every setting of ``run`` (its run.json info), under a
    ``config_file``, ``sets`` and the non-None ``overrides`` (the options given on the
    command line), merged as for any run (:func:`rad2cli.config_files.resolve`). The model
    cannot change (the checkpoint fixes it)."""
    from rad2cli.config_files import resolve

    if run.get("command") != "pretrain":
        raise Rad2InputError(f"run {run['id']} is a {run.get('command')!r} run, not pretrain", field="resume")
    old = config_from_dict(run.get("config") or {})
    given = {k: v for k, v in (overrides or {}).items() if v is not None}
    cfg, _ = resolve(PretrainConfig, base=old, config_file=config_file, sets=sets, flags=given)
    if cfg.model != old.model:
        raise Rad2InputError(f"--model cannot change when resuming run {run['id']} (its checkpoint fixes the model)",
                             field="model")
    return cfg


class PretrainRecipe:
    """Imitation pretraining of one generator, phase by phase.

    ``setup(train, val)`` builds the model, optimiser and the two sample streams;
    ``resume(ckpt_dir)`` restores a checkpoint; ``train_epoch(epoch)`` runs one epoch's
    optimiser steps (stopping at ``total`` steps); ``validate()`` returns the validation
    metrics; ``save_checkpoint(epoch, val)`` writes last (and best) weights and the training
    state; ``cleanup()`` closes the live recording. ``run`` is the tracking run (metrics,
    checkpoints folder); ``on_event`` gets "start", "step" and "epoch" (rad2cli.events).
    """

    STATE_FILE = "training_state.pt"

    def __init__(self, cfg: PretrainConfig, run, *, seed: int, on_event: Events | None = None):
        self.cfg, self.run, self.seed, self.on_event = cfg, run, int(seed), on_event
        self.epoch = 0  # next epoch to train
        self.step = 0
        self.best = float("inf")
        self.seen = 0
        self.t0 = time.perf_counter()
        self.live = None
        self.anchor_info: dict | None = None  # how the anchors were fitted (truncated sampler)

    # ------------------------------------------------------------------ setup

    def setup(self, train: SampleSource, val: SampleSource, gen=None) -> None:
        """Model (``gen`` or a fresh Generator) on ``cfg.device``, AdamW, random streams,
        validation subset."""
        from rad2cli.models.device import resolve_device
        from rad2cli.models.generator import Generator

        cfg = self.cfg
        self.train_src, self.val_src = train, val
        # built on the CPU, then moved: the same initial weights on every device
        fresh = gen is None
        self.gen = Generator(cfg.model) if fresh else gen
        if fresh and cfg.model.sampler == "truncated":  # before training; a resume then loads its own anchors
            self.anchor_info = fit_generator_anchors(self.gen, train, cfg.anchor_samples, self.seed)
        self.gen = self.gen.to(resolve_device(cfg.device))
        self.opt = torch.optim.AdamW(self.gen.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.rng = np.random.default_rng([self.seed, 3])  # epoch orders and augmentation
        self.tg = torch.Generator().manual_seed(self.seed)  # diffusion times and noise of the loss
        vrng = np.random.default_rng([self.seed, 11])
        self.vidx = np.sort(vrng.choice(len(val), size=min(cfg.val_samples, len(val)), replace=False))
        self.steps_per_epoch = max(len(train) // cfg.batch_size, 1)
        full = self.steps_per_epoch * cfg.epochs
        self.total = full if cfg.max_steps is None else min(cfg.max_steps, full)
        self.live = _LiveRecording(self.run)

    def resume(self, ckpt_dir: Path) -> None:
        """Weights, optimiser, numpy/torch random states, epoch, step and best validation
        ADE of a run's last checkpoint (a training state without the torch generator, from
        an older version, re-seeds it)."""
        from rad2cli.models.checkpoint import load_generator, load_training_state, read_training_state

        state_p = ckpt_dir / self.STATE_FILE
        epoch, self.step, self.best = load_training_state(state_p, self.opt, self.rng)
        self.epoch = epoch + 1
        st = read_training_state(state_p)  # verified like the load above: a flip is one line, not a silent change
        weights = st.get("model")
        if isinstance(weights, dict):  # the weights saved with this very state: a kill between files cannot tear them
            try:
                self.gen.load_state_dict(weights)
            except (RuntimeError, TypeError, KeyError) as err:
                detail = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
                raise Rad2InputError(f"training state weights do not fit the model: {detail}", file=state_p,
                                     field="model") from None
        else:  # states written before the weights moved into them
            self.gen.load_state_dict(load_generator(ckpt_dir / "last.safetensors", expect=self.cfg.model).state_dict())
        tg = st.get("torch_rng")
        if isinstance(tg, torch.Tensor) and tg.dtype == torch.uint8 and tg.shape == self.tg.get_state().shape:
            self.tg.set_state(tg)
        if self.done():  # e.g. killed after its last checkpoint
            raise Rad2InputError(f"run {ckpt_dir.parent.name} has trained all its {self.step} steps (its checkpoints"
                                 " are final); nothing to resume (raise --epochs to train on)", field="resume")

    # ------------------------------------------------------------------ phases

    def train_epoch(self, epoch: int) -> None:
        """One epoch of IL steps (chunked shuffled order, augmented draws), up to ``total``."""
        cfg, gen, opt, run = self.cfg, self.gen, self.opt, self.run
        order, chunks = chunked_order(self.train_src.clip, self.train_src.num_clips, cfg.chunk_clips, self.rng)
        gen.train()
        for b in range(self.steps_per_epoch):
            if self.step >= self.total:
                break
            idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            obs, target, mask, _ = self.train_src.draw(idx, chunks, self.rng, cfg.augment)
            for g in opt.param_groups:
                g["lr"] = _lr(self.step, self.total, cfg.lr)
            loss, logs = gen.loss(obs, target, mask, generator=self.tg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            gn = torch.nn.utils.clip_grad_norm_(gen.parameters(), 1.0)
            opt.step()
            self.step += 1
            self.seen += len(idx)
            values = {"train/loss": logs["loss"], "train/mse_m2": logs["mse_m2"], "train/grad_norm": float(gn),
                      "train/lr": opt.param_groups[0]["lr"],
                      "train/samples_per_s": self.seen / (time.perf_counter() - self.t0)}
            run.log_metrics(self.step, values)
            self.live.log(self.step, values)
            emit(self.on_event, "step", step=self.step, loss=logs["loss"], epoch=epoch)

    def validate(self) -> dict[str, float]:
        return validate(self.gen, self.val_src, self.vidx, self.cfg.val_candidates, self.seed)

    def save_checkpoint(self, epoch: int, val: dict[str, float]) -> None:
        """last.safetensors (and best.safetensors when validation ADE improved) plus the
        weights-only training state (optimiser, epoch, step, best, both random states)."""
        from rad2cli.models.checkpoint import save_checkpoint, save_training_state

        ck = self.run.checkpoints_dir
        extra = {"run": self.run.id, "epoch": epoch, "step": self.step, **val}
        if self.anchor_info is not None:
            extra["anchors"] = self.anchor_info
        save_checkpoint(self.gen, ck / "last.safetensors", extra)
        if val["val/ade"] < self.best:
            self.best = val["val/ade"]
            save_checkpoint(self.gen, ck / "best.safetensors", extra)
        # the weights travel inside the one atomically replaced state file, so a kill after
        # last.safetensors was written but before the state was cannot pair new weights with an old optimiser
        state = {"optimizer": self.opt.state_dict(), "epoch": epoch, "step": self.step, "best_val_ade": self.best,
                 "rng": json.dumps(self.rng.bit_generator.state), "torch_rng": self.tg.get_state(),
                 "model": self.gen.state_dict()}
        save_training_state(ck / self.STATE_FILE, state)  # atomic; a full disk is a one-line error

    unit = "epoch"  # the loop's protocol (recipes.loop) from here on

    def start(self) -> dict:
        return {"total": self.total, "done": self.step, "train_samples": len(self.train_src),
                "val_samples": len(self.val_src)}

    def done(self) -> bool:
        return self.epoch >= self.cfg.epochs or self.step >= self.total

    def train_unit(self) -> dict:
        self.train_epoch(self.epoch)  # the steps log their own metrics
        return {}

    def due(self) -> bool:
        return True  # validation after every epoch

    evaluate = validate

    def save(self, metrics: dict) -> dict:  # the epoch's validation logged and checkpointed
        epoch = self.epoch
        self.run.log_metrics(self.step, {**metrics, "epoch": epoch})
        self.live.log(self.step, metrics)
        self.save_checkpoint(epoch, metrics)
        self.epoch = epoch + 1
        return {"epoch": epoch, **metrics}

    def finish(self) -> None:
        self.run.update(results={"best_val_ade": self.best, "steps": self.step,
                                 "train_samples_per_s": self.seen / max(time.perf_counter() - self.t0, 1e-9)})

    def cleanup(self) -> None:
        if self.live is not None:
            self.live.close()
            self.live = None


def pretrain(dataset: str | None, cfg: PretrainConfig | None = None, *, seed: int | None = 0,
             resume: str | None = None, on_event: Events | None = None, argv: list[str] | None = None) -> str:
    """Train the generator on ``dataset``; returns the run id. ``on_event`` (rad2cli.events):
    a "stage" with an "advance" per chunk for indexing each sample stream, then the recipe's
    "start", "step" and "epoch".

    ``resume``: continue that pretrain run from its last checkpoint, on its dataset, split
    and seed; ``cfg`` None then means the resumed run's config (:func:`resume_config`
    gives it with command-line overrides). ``dataset``/``seed``, when given with
    ``resume``, must match the resumed run's.
    """
    from rad2cli.data.store import open_dataset
    from rad2cli.tracking.runs import find_run, start_run

    parent = None
    if resume is not None:
        parent = find_run(resume)
        if cfg is None:
            cfg = resume_config(parent)
        else:
            resume_config(parent, {"model": cfg.model})  # checks the command and the model
        ck = Path(parent["path"]) / "checkpoints"
        for f in ("last.safetensors", PretrainRecipe.STATE_FILE):
            if not (ck / f).is_file():
                raise Rad2InputError("run has no checkpoint to resume from", file=ck / f, field="resume")
        from rad2cli.models.checkpoint import read_training_state

        read_training_state(ck / PretrainRecipe.STATE_FILE)  # a damaged state is refused before any work starts
        old_ds, old_seed = parent["config"].get("dataset"), parent.get("seed")
        if dataset is not None and old_ds is not None and open_dataset(dataset).ref != old_ds:
            raise Rad2InputError(f"--dataset {dataset} differs from the resumed run's {old_ds}", field="dataset")
        if seed is not None and old_seed is not None and seed != old_seed:
            raise Rad2InputError(f"--seed {seed} differs from the resumed run's {old_seed}", field="seed")
        dataset = old_ds if old_ds is not None else dataset
        seed = old_seed if old_seed is not None else (seed or 0)
    if dataset is None:
        raise Rad2InputError("name a dataset (or a run to resume)", field="dataset")
    cfg = cfg if cfg is not None else PretrainConfig()
    from rad2cli.models.device import resolve_device

    resolve_device(cfg.device)  # before the run exists: no CUDA is a one-line error, not a failed run
    seed = 0 if seed is None else int(seed)
    torch.manual_seed(seed)
    ds = open_dataset(dataset)
    train_ids, val_ids = split_clips(ds.clip_ids, cfg, seed)
    config = {"dataset": ds.ref, **asdict(cfg)}
    parents = {"datasets": [ds.ref], "runs": [parent["id"]] if parent else []}
    with start_run("pretrain", config=config, seed=seed, parents=parents, argv=argv) as run:
        from rad2cli.config_files import write_toml

        write_toml(run.path / "config.toml", cfg, run={"dataset": ds.ref, "seed": seed})
        (run.path / "split.json").write_text(json.dumps({"train": train_ids, "val": val_ids}))
        recipe = PretrainRecipe(cfg, run, seed=seed, on_event=on_event)
        train, val = _sources(ds, train_ids, val_ids, cfg, on_event)
        run.update(samples={"train": len(train), "val": len(val),
                            "val_evaluated": min(cfg.val_samples, len(val))})
        try:
            recipe.setup(train, val)
            run.update(parameters=sum(p.numel() for p in recipe.gen.parameters()))
        except BaseException:
            recipe.cleanup()
            raise
        run_recipe(recipe, on_event, resume=Path(parent["path"]) / "checkpoints" if parent is not None else None)
        return run.id


def _sources(ds, train_ids, val_ids, cfg: PretrainConfig, on_event: Events | None) -> tuple[SampleSource, SampleSource]:
    """Training and validation sample streams (indexing reads every clip once), with the
    generator's default raster geometry."""
    from rad2cli.sim.types import BEVConfig

    bev_cfg = BEVConfig()
    emit(on_event, "stage", name="indexing training samples", total=len(train_ids), unit="clips")
    train = SampleSource(ds.clips, train_ids, cfg.sample_every, bev_cfg=bev_cfg, chunk_clips=cfg.chunk_clips,
                         on_event=on_event)
    emit(on_event, "stage", name="indexing validation samples", total=len(val_ids), unit="clips")
    val = SampleSource(ds.clips, val_ids, cfg.sample_every, bev_cfg=bev_cfg, chunk_clips=cfg.chunk_clips,
                       on_event=on_event)
    return train, val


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


def model_config(pairs: list[str], sampler: str | None = None) -> ModelConfig:
    """A ModelConfig from ``KEY=VALUE`` strings (e.g. ``d_model=192``, ``dit_layers=6``) and
    the ``--sampler`` flag (which must agree with a ``sampler=`` among them)."""
    from rad2cli.overrides import apply_overrides

    cfg = apply_overrides(ModelConfig(), pairs, option="--model")
    if sampler is None:
        return cfg
    if any(p.split("=", 1)[0].strip() == "sampler" for p in pairs) and cfg.sampler != sampler:
        raise Rad2InputError(f"--sampler {sampler} contradicts --model sampler={cfg.sampler}", field="sampler")
    return apply_overrides(cfg, [f"sampler={sampler}"], option="--sampler")


def model_sets(pairs: list[str], sampler: str | None = None) -> list[str]:
    """``--model KEY=VALUE`` pairs and ``--sampler`` as ``model.KEY=VALUE`` settings of a
    PretrainConfig, each key and value checked on its own first (one line naming
    ``--model``); the model's cross-field checks run on the merged config."""
    from rad2cli.overrides import parse_value, resolve_key, split_assignment, valid_keys

    out = []
    for p in pairs:
        key, raw = split_assignment(p, "--model", valid_keys(ModelConfig))
        value = parse_value(raw, resolve_key(ModelConfig, key, "--model"), key)
        if key == "sampler" and sampler is not None and value != sampler:
            raise Rad2InputError(f"--sampler {sampler} contradicts --model sampler={value}", field="sampler")
        out.append(f"model.{key}={raw}")
    return out + ([f"model.sampler={sampler}"] if sampler is not None else [])


def with_overrides(cfg: PretrainConfig, **kw) -> PretrainConfig:
    """Replace the given top-level fields (None values are ignored)."""
    return replace(cfg, **{k: v for k, v in kw.items() if v is not None})
