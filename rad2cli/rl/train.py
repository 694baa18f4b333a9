"""``rad2 rl``: the joint RL recipe (paper Sec. 3.3, "RL implementation details").

Per batch, top to bottom:

1. **collect** — C clips drawn from the train subsets, half safety, half efficiency; G
   rollouts per clip from the same initial state with the current generator and
   discriminator, latched execution, candidates drawn with p ∝ exp(D/τ) (the behaviour
   score and probability of every choice are recorded).
2. **advantages** — rewards r_coll + r_eff per rollout, A = (r − mean_G) / std_G; groups
   whose reward std is under ``filter_std`` are dropped (clip filtering); the kept
   decisions go into the FIFO buffer (8 batches).
3. **discriminator** — TC-GRPO: the clipped ratio objective D_φ(τ*|o) / D_old(τ*|o) at the
   decision points only, each group weighted 1/Σ|K_i|, plus the adaptive entropy bonus;
   ``disc_steps`` steps on balanced samples of the whole buffer (observations re-warped
   from the stored keys).
4. **generator** — once per full buffer turnover: OGO retiming targets (compress where
   the latched interval's TTC is under γ_safe, extend where lagging the expert) fine-tune
   G by the denoising MSE, mixed with imitation on expert samples.
5. **evaluate** — every ``eval_every`` batches: the policy (G + argmax D, the paper's
   inference rule) on a validation share of the train subsets (model selection by
   2·Safety@1 + EP@1.0) and on the eval subsets (learning curves only); at the end the
   best and last policies and the baselines on the eval subsets.

Everything random derives from the run seed and the batch index, so ``--resume``
continues exactly.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import pandas as pd

from rad2cli.errors import Rad2InputError
from rad2cli.events import emit
from rad2cli.rl.config import RLConfig
from rad2cli.recipes.loop import run_recipe
from rad2cli.rl.data import load_rl_data
from rad2cli.rl.recipe import RLRecipe
from rad2cli.rl.scorer import scorer_key
from rad2cli.rl.tables import headline


def train_rl(dataset: str, generator_run: str | None, cfg: RLConfig = RLConfig(), *, seed: int = 0,
             resume: str | None = None, on_event=None, argv=None, parent_runs: tuple[str, ...] = ()):
    """Joint RL on a curated dataset from a pretrain run's generator; returns (run id,
    final metrics table, headline table). ``parent_runs``: more runs to name as parents
    (an ablation naming its cells)."""
    from rad2cli.engine.checkpoints import run_checkpoint
    from rad2cli.models.checkpoint import load_generator, read_training_state
    from rad2cli.models.device import resolve_device
    from rad2cli.tracking.runs import find_run, start_run

    device = resolve_device(cfg.execution.device)  # first: a machine without the device is told so before anything else
    parent = state = None
    if resume is not None:
        parent = find_run(resume)
        if parent.get("command") != "rl":
            raise Rad2InputError(f"run {parent['id']} is a {parent.get('command')!r} run, not rl", field="resume")
        if not (Path(parent["path"]) / "checkpoints" / "training_state.pt").is_file():
            raise Rad2InputError("run has no training state to resume from", file=parent["path"], field="resume")
        state = read_training_state(Path(parent["path"]) / "checkpoints" / "training_state.pt",
                                    RLRecipe.STATE_KEYS)  # refused before packing; read once, loaded by RLTraining
        check_resumed_buffer(state, cfg, parent["id"])
        old = parent["config"]
        dataset, generator_run, seed = old["dataset"], old["generator_run"], parent.get("seed", seed)
    info = find_run(generator_run)
    if info.get("command") != "pretrain":
        raise Rad2InputError(f"run {info['id']} is a {info.get('command')!r} run, not a pretrain run", field="generator")
    ckpt = run_checkpoint(info)
    gen = load_generator(ckpt, device).eval()
    gen.check_sampling_args(cfg.candidates, cfg.sample_steps, cfg.sampler)
    ds, data = load_rl_data(dataset, cfg, seed)
    config = {"dataset": ds.ref, "generator_run": info["id"], "checkpoint": str(ckpt), **asdict(cfg),
              "split": {k: len(v) for k, v in data.items() if k != "clips"},
              "scorer_key": scorer_key(ckpt, ds.version_ref, data["safety/train"] + data["efficiency/train"], cfg, seed)}
    parents = {"datasets": [ds.version_ref],
               "runs": [info["id"]] + ([parent["id"]] if parent else []) + list(parent_runs)}
    from rad2cli.config_files import write_toml

    backend = cfg.execution.make_backend()
    with backend, start_run("rl", config=config, seed=seed, parents=parents, argv=argv) as run:
        (run.path / "split.json").write_text(json.dumps({k: v for k, v in data.items() if k != "clips"}))
        write_toml(run.path / "config.toml", cfg, run={"dataset": ds.ref, "generator": info["id"], "seed": seed})
        rec = RLRecipe(ds.ref, info["id"], cfg, seed, run, on_event, backend=backend, dataset_path=str(ds.path))
        emit(on_event, "status", text=f"packing {sum(len(v) for k, v in data.items() if k != 'clips')} clips")
        rec.setup(data, gen, ckpt)
        t_start = time.perf_counter()
        run_recipe(RLTraining(rec, run, cfg, on_event, _live(run), state=state), on_event,
                   resume=Path(parent["path"]) / "checkpoints" if parent is not None else None)
        emit(on_event, "status", text="final evaluation on the eval subsets")
        table, roll, traces = rec.final_tables()
        head = write_results(rec, run, table, roll, traces)
        run.update(results={"batches": rec.batch, "best_val_composite": rec.best,
                            "seconds": time.perf_counter() - t_start})
        return run.id, table, head


def check_resumed_buffer(state: dict, cfg: RLConfig, run_id: str) -> None:
    """Refuse to resume a run whose buffered decisions were kept for the other side of
    ``rule_mix`` > 0: with the anchor on a batch carries its rule labels, with it off none,
    and the buffer mixes no two kinds (one line naming the field, exit 2)."""
    labelled = {"rule_label" in b for b in state.get("buffer") or []}
    if labelled and labelled != {cfg.rule_mix > 0}:
        was = "on (rule_mix > 0)" if True in labelled else "off (rule_mix = 0)"
        raise Rad2InputError(f"--resume {run_id}: its buffer was filled with the rule anchor {was}; resume it with "
                             f"rule_mix on the same side of 0, or start a new run", field="rule_mix")


class RLTraining:
    """An :class:`~rad2cli.rl.recipe.RLRecipe` in the loop's protocol
    (:class:`rad2cli.recipes.loop.Recipe`): a unit is a batch — collect → update D →
    update G — evaluated every ``eval_every`` batches and at the last, until the batch or
    minute budget is spent; each batch's metrics logged (run, live recording) and the
    training state saved after it. ``live``: the recording's curve logger (:func:`_live`);
    ``state``: the resumed run's training state when the stage has read it already."""

    unit = "batch"

    def __init__(self, rec: RLRecipe, run, cfg: RLConfig, on_event, live, state: dict | None = None):
        self.rec, self.run, self.cfg, self.on_event, self.live = rec, run, cfg, on_event, live
        self.state, self.saved_at = state, None
        self.t_start = time.perf_counter()

    def resume(self, ckpt_dir: Path) -> None:
        """The training state (read here unless given), and the best checkpoints ``rec.best``
        refers to, copied over."""
        import shutil

        self.rec.load_state(ckpt_dir, state=self.state)
        self.state = None  # loaded: its tensors need not stay alive
        for f in ("generator_best.safetensors", "discriminator_best.safetensors"):
            if (ckpt_dir / f).is_file():
                shutil.copy2(ckpt_dir / f, self.run.checkpoints_dir / f)

    def start(self) -> dict:
        self.t_start = time.perf_counter()
        return {"total": self.cfg.batches, "done": self.rec.batch}

    def done(self) -> bool:
        cfg = self.cfg
        return (cfg.batches is not None and self.rec.batch >= cfg.batches) or (
            cfg.minutes is not None and time.perf_counter() - self.t_start > 60 * cfg.minutes)

    def train_unit(self) -> dict:
        m = self.rec.collect()
        m.update(self.rec.update_discriminator())
        m.update(self.rec.update_generator())
        self.rec.batch += 1
        return m

    def due(self) -> bool:
        return self.rec.batch % self.cfg.eval_every == 0 or self.rec.batch == self.cfg.batches

    def evaluate(self) -> dict:
        emit(self.on_event, "status", text=f"evaluating after batch {self.rec.batch}")
        return self.rec.periodic_eval()

    def save(self, metrics: dict) -> dict:
        metrics["time/batch_s"] = sum(v for k, v in metrics.items() if k.startswith("time/") and k != "time/batch_s")
        self.run.log_metrics(self.rec.batch, metrics)
        self.live(self.rec.batch, metrics)
        self.rec.save_state()
        self.saved_at = self.rec.batch
        return {"batch": self.rec.batch, **metrics}

    def finish(self) -> None:
        """An evaluation at the last batch when the budget ended between evaluations; the
        state saved again only if that changed it (or no batch ran here: a resumed run
        that had nothing left to train still gets its own state)."""
        rec = self.rec
        if not rec.history or rec.history[-1]["batch"] != rec.batch:
            self.run.log_metrics(rec.batch, rec.periodic_eval())
        elif self.saved_at == rec.batch:
            return  # saved after the last batch, its evaluation included
        rec.save_state()

    def cleanup(self) -> None:
        self.live.close()


def write_results(rec: RLRecipe, run, table: pd.DataFrame, roll: pd.DataFrame, traces: list) -> pd.DataFrame:
    """The run's result tables, learning curves, final metrics and evaluation recording;
    returns the headline table."""
    from rad2cli.sim.results import write_tables
    from rad2cli.tracking.curves import START_PLANNER, levels_from_table, plot_learning_curves

    head = headline(table)
    write_tables(run.path / "results", {"closed_loop": table, "headline": head, "rollouts": roll,
                                        "curves": pd.DataFrame(rec.history)})
    plot_learning_curves(run.path / "learning_curves.png", rec.history, levels_from_table(table),
                         start=levels_from_table(table, {"start": START_PLANNER}).get("start"))
    for _, r in table[table.clips != "other"].iterrows():
        run.log_metrics(rec.batch, {f"final/{r['planner']}/{r['clips']}/{k}": float(r[k])
                                    for k in ("CR", "AF-CR", "Safety@1", "Safety@2", "EP-Mean", "EP@1.0", "EP@0.9")})
    if traces:
        from rad2cli.engine.recording import record_traces

        record_traces(run.path / "eval_recording.rrd", run.id, traces)
    return head


def _live(run):
    """Training curves streamed to the run's recording (no-op without the viewer package)."""
    try:
        from rad2cli.viz.recording import Recorder
        from rad2cli.viz.training import log_training_scalars
    except ImportError:
        f = lambda step, values: None  # noqa: E731
        f.close = lambda: None
        return f
    rec = Recorder(run.path / "recording.rrd", run.id, "train")

    class Live:
        def __call__(self, step, values):
            log_training_scalars(rec, step, values)

        def close(self):
            rec.close()

    return Live()
