"""``rad2 demo``: the whole chain on the embedded default (synthetic logs)."""

from __future__ import annotations

from typing import Optional

import typer

from rad2cli.cli.config_options import execution_parameters, with_parameters
from rad2cli.recipes.demo import DemoConfig as _D  # light: option defaults come from the config


def demo(
    clips: int = typer.Option(_D.clips, "--clips", help="Synthetic clips (training + held out)."),
    val_clips: int = typer.Option(_D.val_clips, "--val-clips", help="Held-out clips."),
    epochs: int = typer.Option(_D.epochs, "--epochs", help="Pretraining epochs."),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="Cap on pretraining steps (quick runs)."),
    eval_clips: Optional[int] = typer.Option(_D.eval_clips, "--eval-clips", help="Evaluate on this many held-out clips."),
    candidates: int = typer.Option(_D.candidates, "--candidates", "-M"),
    name: str = typer.Option("demo", "--name", help="Dataset name."),
    rl_batches: int = typer.Option(_D.rl_batches, "--rl-batches", help=f"RL batches ({_D.rl_clips_per_batch} clips x 4 rollouts each)."),
    quick: bool = typer.Option(False, "--quick", help="A few-minute smoke version of the whole chain."),
    seed: int = typer.Option(0, "--seed"),
    **execution,
):
    """Run the whole chain on synthetic logs, from ingest to RL.

    ingest synthetic → pretrain → eval → curate → rl → ablate (inference-time M of the RL
    run, and the discriminator-initialisation preset at a few RL batches per cell); prints
    the open- and closed-loop tables, the headline table (IL baseline vs RAD-2 on the
    curated eval subsets) and the ablation tables."""
    import time

    from rad2cli.backends import Execution
    from rad2cli.cli.common import console
    from rad2cli.recipes.demo import DemoConfig, run_demo
    from rad2cli.errors import Rad2InputError
    from rad2cli.sim.results import print_table

    if clips < 2 or not 1 <= val_clips < clips:
        raise Rad2InputError("need --clips ≥ 2 and 1 ≤ --val-clips < --clips", field="val_clips")
    from rad2cli.cli.progress import progress, progress_events

    t0 = time.perf_counter()
    device = execution["device"] if execution.get("device") is not None else Execution.device
    cfg = DemoConfig(clips=clips, val_clips=val_clips, epochs=epochs, max_steps=max_steps, eval_clips=eval_clips,
                     candidates=candidates, name=name, rl_batches=rl_batches, device=device)
    if quick:  # every stage, on a budget of minutes
        from dataclasses import replace

        cfg = replace(cfg, clips=64, val_clips=12, epochs=1, max_steps=20, eval_clips=12, candidates=8,
                      curate_rollouts=3, curate_candidates=1, curate_eval_clips=6, rl_batches=2, rl_clips_per_batch=4,
                      rl_eval_clips=None, rl_val_clips=2, rl_scorer_clips=8, rl_scorer_steps=20, ablate_M=(4, 8),
                      ablate_preset=None)  # the trained preset's cells cost a minute each (tests cover them)
    with progress("demo", transient=False) as prog:
        def start(info):  # pretrain's steps or rl's batches
            what = (f"pretrain: {info['total']} steps on {info['train_samples']} samples" if "train_samples" in info
                    else "rl batches")
            prog.update(total=info["total"], completed=info.get("done", 0), description=what)

        out = run_demo(cfg, seed=seed, on_event=progress_events(
            prog, start=start,
            batch=lambda e: prog.update(completed=e["batch"], info=f"rollout CR {e['rollout/collision_rate']:.2f}"),
            step=lambda e: prog.update(completed=e["step"], info=f"loss {e['loss']:.3f}"),
            epoch=lambda e: prog.print(f"epoch {e['epoch']}: val ADE {e['val/ade']:.3f} m, FDE {e['val/fde']:.3f} m")))
    con = console()
    print_table(out["open_loop"], title="open loop (held-out clips)", console=con)
    print_table(out["closed_loop"], title="closed loop in BEV-Warp (held-out clips)", console=con)
    if "curation" in out:
        print_table(out["curation"], title=f"curation → {out['curated']}", console=con)
    if "rl_headline" in out:
        print_table(out["rl_headline"], title="IL baseline vs RAD-2 (safety/eval | efficiency/eval)", console=con)
    from rad2cli.ablate import print_summary

    for run_id, table, keys in out.get("ablations", []):
        print_summary(table, keys, title=f"ablation {run_id} (all eval clips)", console=con)
    runs = ", ".join(f"{k} {out[k]}" for k in ("pretrain", "eval", "curate", "rl", "ablate", "ablate_trained")
                     if k in out)
    con.print(f"dataset {out['dataset']}; runs: {runs}; {time.perf_counter() - t0:.0f} s in all (runs/ under "
              f"$RAD2_HOME or the current folder)")
    con.print(f"see a rollout: rad2 view {out['eval']} --screenshot rollout.png   (or --web)")
    if "rl" in out:
        con.print(f"see RL training: rad2 view {out['rl']}")
    for run_id, _, _ in out.get("ablations", []):
        con.print(f"see the ablation's curves: rad2 view {run_id}")


with_parameters(demo, execution_parameters(only=("device",)))


def register(root: typer.Typer) -> None:
    root.command("demo")(demo)
