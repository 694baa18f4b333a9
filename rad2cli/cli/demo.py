"""``rad2 demo``: the whole chain on the embedded default (synthetic logs)."""

from __future__ import annotations

from typing import Optional

import typer


def demo(
    clips: int = typer.Option(1200, "--clips", help="Synthetic clips (training + held out)."),
    val_clips: int = typer.Option(200, "--val-clips", help="Held-out clips."),
    epochs: int = typer.Option(3, "--epochs", help="Pretraining epochs."),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="Cap on pretraining steps (quick runs)."),
    eval_clips: Optional[int] = typer.Option(None, "--eval-clips", help="Evaluate on this many held-out clips."),
    candidates: int = typer.Option(32, "--candidates", "-M"),
    name: str = typer.Option("demo", "--name", help="Dataset name."),
    seed: int = typer.Option(0, "--seed"),
):
    """Run the whole chain (ingest, pretrain, eval) on synthetic logs.

    ingest synthetic → pretrain → eval; prints the open- and closed-loop tables."""
    import time

    from rad2cli.cli.common import console
    from rad2cli.demo import DemoConfig, run_demo
    from rad2cli.errors import Rad2InputError
    from rad2cli.sim.results import print_table

    if clips < 2 or not 1 <= val_clips < clips:
        raise Rad2InputError("need --clips ≥ 2 and 1 ≤ --val-clips < --clips", field="val_clips")
    err = console(stderr=True)
    t0 = time.perf_counter()

    def stage(s):
        err.print(f"[{time.perf_counter() - t0:6.0f} s] {s}")

    def event(kind, info):
        if kind == "status":
            stage(info)
        elif kind == "start":
            stage(f"training {info['total']} steps on {info['train_samples']} samples")
        elif kind == "epoch":
            stage(f"epoch {info['epoch']}: val ADE {info['val/ade']:.3f} m, FDE {info['val/fde']:.3f} m")

    cfg = DemoConfig(clips=clips, val_clips=val_clips, epochs=epochs, max_steps=max_steps, eval_clips=eval_clips,
                     candidates=candidates, name=name)
    ds, prun, erun, ol, cl = run_demo(cfg, seed=seed, on_stage=stage, on_event=event)
    con = console()
    print_table(ol, title="open loop (held-out clips)", console=con)
    print_table(cl, title="closed loop in BEV-Warp (held-out clips)", console=con)
    con.print(f"dataset {ds}; pretrain run {prun}; eval run {erun}; {time.perf_counter() - t0:.0f} s in all")
    con.print(f"see a rollout: rad2 view {erun} --screenshot rollout.png   (or --web)")


def register(root: typer.Typer) -> None:
    root.command("demo")(demo)
