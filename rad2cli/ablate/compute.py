"""The inference-compute columns of an ablation: best-of-M ADE and decisions/s per cell.

A grid over how the policy samples or scores (:data:`COMPUTE_KEYS`: the steps K, the
sampler, D's scene encoder) is an inference-compute curve: what each cell's quality costs.
Its cells get two more columns beside the closed-loop ones, written by
:func:`write_policy_compute` into the child eval run's ``results/policy_compute.json`` and
read back by :func:`read_policy_compute`:

- ``minADE``: open-loop ADE of the best of M candidates (the child's open-loop table, row
  ``generator best-of-M``), the coverage a selector chooses from;
- ``decisions_per_s``: the child's policy (its generator, with its discriminator for an rl
  run, at the cell's M, K and sampler) planning :data:`TIMING_BATCH` seeded random
  observations at once, median of :data:`TIMING_REPEATS` timed calls after one warm-up,
  in this process's torch threads. On a shared CPU it moves with the load: compare cells
  of one ablation, not machines.

Other grids (``M``, the RL presets) are unchanged: no timing, no extra columns.
"""

from __future__ import annotations

import json
from pathlib import Path

COMPUTE_KEYS = frozenset({"sample_steps", "sampler", "rl.sample_steps", "rl.sampler", "rl.disc_encoder"})
"""Grid keys whose cells get the compute columns."""
TIMING_BATCH = 64
"""Observations (decisions) per timed call (generator_throughput.py's B)."""
TIMING_REPEATS = 3
"""Timed calls per cell (median)."""
FILE = "policy_compute.json"


def wants_compute(cell) -> bool:
    """Whether a cell (:class:`~rad2cli.ablate.grid.Cell`) varies a :data:`COMPUTE_KEYS` key."""
    return any(a.partition("=")[0] in COMPUTE_KEYS for a in cell.assignments)


def random_observation(batch: int, obs_cfg, bev_cfg, seed: int = 0):
    """A seeded random :class:`~rad2cli.sim.types.Observation` of the models' shapes (timing
    does not depend on the values)."""
    import torch

    from rad2cli.sim.types import AGENT_FEATURES, Observation

    g = torch.Generator().manual_seed(seed)
    o, b = obs_cfg, batch
    return Observation(
        bev=torch.rand(b, len(bev_cfg.channels), bev_cfg.height_px, bev_cfg.width_px, generator=g),
        map_pts=torch.randn(b, o.num_map, o.map_points, 2, generator=g) * 20,
        map_kind=torch.randint(0, 4, (b, o.num_map), generator=g),
        map_mask=torch.rand(b, o.num_map, generator=g) < 0.8,
        agents=torch.randn(b, o.num_agents, o.history_steps, len(AGENT_FEATURES), generator=g) * 5,
        agent_kind=torch.randint(0, 4, (b, o.num_agents), generator=g),
        agent_mask=torch.rand(b, o.num_agents, o.history_steps, generator=g) < 0.7,
        route=torch.cumsum(torch.rand(b, o.route_points, 2, generator=g) * 3, 1),
        route_mask=torch.ones(b, o.route_points, dtype=torch.bool),
        ego=torch.rand(b, 3, generator=g) * torch.tensor([15.0, 2.0, 0.2]),
    )


def decisions_per_s(planner, obs_cfg, bev_cfg, batch: int = TIMING_BATCH, repeats: int = TIMING_REPEATS) -> float:
    """Median decisions/s of ``planner.plan`` on ``batch`` random observations."""
    import statistics
    import time

    import numpy as np

    obs, idx = random_observation(batch, obs_cfg, bev_cfg), np.arange(batch)
    planner.plan(obs, None, idx)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        planner.plan(obs, None, idx)
        times.append(time.perf_counter() - t0)
    return batch / statistics.median(times)


def write_policy_compute(info: dict) -> dict:
    """Measure and write the compute columns of a finished child eval run (``info``: its
    run.json); returns them."""
    import pandas as pd

    from rad2cli.engine.checkpoints import run_discriminator
    from rad2cli.models.checkpoint import load_generator
    from rad2cli.models.planner import GeneratorPlanner
    from rad2cli.tracking.runs import find_run

    c = info["config"]
    gen = load_generator(c["checkpoint"])
    disc = run_discriminator(find_run(c["run"]), Path(c["checkpoint"]))
    planner = GeneratorPlanner(gen, c["candidates"], c["sample_steps"], discriminator=disc, sampler=c["sampler"])
    ol = pd.read_parquet(Path(info["path"]) / "results" / "open_loop.parquet")
    best = ol[ol.planner.str.startswith("generator best-of-")]
    out = {"minADE": float(best["ADE"].iloc[0]) if len(best) else float("nan"),
           "decisions_per_s": decisions_per_s(planner, gen.obs_cfg, gen.bev_cfg)}
    (Path(info["path"]) / "results" / FILE).write_text(json.dumps(out))
    return out


def read_policy_compute(info: dict) -> dict:
    """The compute columns a child run holds ({} where it was not measured)."""
    p = Path(info["path"]) / "results" / FILE
    return {k: float(v) for k, v in json.loads(p.read_text()).items()} if p.is_file() else {}
