"""The RL recipe: a discriminator update on a toy batch, the CLI end to end on a tiny budget,
``--resume`` continuing exactly, and bad input."""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.rl.losses import clipped_objective

runner = CliRunner()


@pytest.fixture
def toy_decisions(clip_factory):
    """(observations of 4 decisions on one clip, a small D, a fast and a slow plan (Tp, 2))."""
    from rad2cli.models.discriminator import Discriminator
    from rad2cli.models.encoders import ModelConfig
    from rad2cli.sim.bev import RasterProvider
    from rad2cli.sim.env import EnvConfig, observe_at
    from rad2cli.sim.scene import ego_motion_from_log, pack_scenes

    torch.manual_seed(0)
    scene = pack_scenes([clip_factory("toy")])
    cfg = EnvConfig()
    s, t = np.zeros(4, np.int64), np.array([0, 8, 16, 24])
    obs = observe_at(scene, RasterProvider(cfg.bev), s, t, scene.ego_log[s, t], ego_motion_from_log(scene, s, t), cfg.obs)
    disc = Discriminator(ModelConfig(d_model=32, num_heads=4, bev_stem_channels=(8, 16)))
    tp = np.arange(1, 9) * 0.5
    return obs, disc, np.stack([10.0 * tp, np.zeros(8)], -1), np.stack([2.0 * tp, np.zeros(8)], -1)


def test_a_discriminator_update_raises_the_score_of_positive_advantage_choices(toy_decisions):
    obs, disc, fast, slow = toy_decisions
    traj = torch.from_numpy(np.stack([fast, slow, fast, slow])[:, None].astype(np.float32))
    adv = torch.tensor([1.0, -1.0, 1.0, -1.0])
    with torch.no_grad():
        before = disc(obs, traj)[:, 0]
    opt = torch.optim.AdamW(disc.parameters(), lr=1e-3)
    for _ in range(5):
        new = disc(obs, traj)[:, 0]
        out = clipped_objective(new, before, adv, clip_eps=0.2)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
    with torch.no_grad():
        after = disc(obs, traj)[:, 0]
    assert torch.all(after[adv > 0] > before[adv > 0]) and torch.all(after[adv < 0] < before[adv < 0])


TINY = ["--group-size", 2, "-M", 4, "-K", 1, "--clips-per-batch", 2, "--val-clips", 1, "--eval-every", 2,
        "--disc-steps", 1, "--no-baselines", "--filter-std", 0, "--scorer-steps", 3, "--scorer-clips", 2]


def _rl(curated, monkeypatch, *args):
    monkeypatch.setenv("RAD2_HOME", str(curated["home"]))
    return runner.invoke(app, ["rl", *[str(a) for a in args]])


def _runs(home, kind="-rl-"):
    return sorted(p for p in (home / "runs").iterdir() if kind in p.name)


def _weights(run):
    from safetensors.torch import load_file

    return {k: v for k, v in load_file(run / "checkpoints" / "discriminator_last.safetensors").items()}


@pytest.mark.slow
def test_rl_end_to_end_and_resume_is_exact(curated, monkeypatch):
    home = curated["home"]
    base = ["--dataset", curated["curated"], "--generator", curated["pretrain"], *TINY]
    res = _rl(curated, monkeypatch, *base, "--batches", 3)
    assert res.exit_code == 0, res.output
    full = _runs(home)[-1]
    for f in ("checkpoints/generator_last.safetensors", "checkpoints/discriminator_best.safetensors",
              "checkpoints/training_state.pt", "results/headline.md", "results/closed_loop.parquet",
              "learning_curves.png", "recording.rrd"):
        assert (full / f).exists(), f
    from rad2cli.tracking.runs import read_metrics

    names = set(read_metrics(full).name)
    for k in ("rollout/reward_mean", "rollout/filtered_share", "adv/abs_mean", "disc/ratio_mean", "disc/clip_fraction",
              "disc/approx_kl", "disc/entropy", "disc/beta", "disc/lambda", "rollout/env_steps_per_s",
              "time/collect_s", "val/composite", "eval/all/CR"):
        assert k in names, k
    # the same run cut after 2 batches and resumed for the third ends with the same weights
    res = _rl(curated, monkeypatch, *base, "--batches", 2)
    assert res.exit_code == 0, res.output
    cut = _runs(home)[-1]
    # the cut run loaded the first run's supervised scorer instead of training it again; the
    # equal weights below show that reuse changes nothing
    assert f"reusing the one of run {full.name}" in res.stderr
    assert json.loads((cut / "run.json").read_text())["scorer_from"] == full.name
    res = _rl(curated, monkeypatch, "--resume", cut.name, "--batches", 3)
    assert res.exit_code == 0, res.output
    resumed = _runs(home)[-1]

    info = json.loads((resumed / "run.json").read_text())
    assert info["config"]["group_size"] == 2 and info["config"]["batches"] == 3  # kept / overridden
    a, b = _weights(full), _weights(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the best checkpoint so far travels with the resumed run (its best score refers to it)
    assert (resumed / "checkpoints" / "discriminator_best.safetensors").is_file()
    # a run made --no-baselines, resumed at its last batch with --baselines, trains nothing more
    # and adds the baseline rows
    res = _rl(curated, monkeypatch, "--resume", full.name, "--baselines")
    assert res.exit_code == 0, res.output
    added = _runs(home)[-1]
    assert json.loads((added / "run.json").read_text())["config"]["baselines"] is True
    c = _weights(added)
    assert all(torch.equal(a[k], c[k]) for k in a)
    methods = set(pd.read_parquet(added / "results" / "headline.parquet").method)
    assert {"rad2 (last)", "IL (random candidate)", "G + supervised scorer", "pdm"} <= methods, methods
    # rad2 eval works on an rl run (generator + discriminator, argmax) on the eval subsets
    monkeypatch.setenv("RAD2_HOME", str(home))
    res = runner.invoke(app, ["eval", full.name, "-M", "4", "-K", "1", "--record", "0", "--baseline", "pdm"])
    assert res.exit_code == 0, res.output
    assert "rad2" in res.output and "IL (random candidate)" in res.output


@pytest.mark.parametrize("args, needle", [
    (["--dataset", "tiny"], "no curated subsets"),
    (["--group-size", 1], "group-size"),
    (["-M", 2, "--group-size", 4], "at least the group size"),
])
def test_bad_input(curated, monkeypatch, args, needle):
    base = {"--dataset": curated["curated"], "--generator": curated["pretrain"], "--batches": 1}
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v
    res = _rl(curated, monkeypatch, *[x for kv in base.items() for x in kv])
    assert res.exit_code == 2 and needle in res.stderr, res.output
    assert len([l for l in res.stderr.splitlines() if l.strip()]) == 1


def test_generator_must_be_a_pretrain_run(curated, monkeypatch):
    ingest = _runs(curated["home"], "-ingest-")[0].name
    res = _rl(curated, monkeypatch, "--dataset", curated["curated"], "--generator", ingest, "--batches", 1)
    assert res.exit_code == 2 and "not a pretrain run" in res.stderr


def test_a_selection_ratio_update_ranks_the_positive_advantage_candidate_first(toy_decisions):
    """--ratio selection: D learns which of a decision's candidates was the better choice."""
    from rad2cli.rl.losses import selection_probability

    obs, disc, fast, slow = toy_decisions
    cand = torch.from_numpy(np.stack([np.stack([fast, slow])] * 4).astype(np.float32))  # (4, 2, Tp, 2)
    chosen = torch.tensor([0, 1, 1, 0])
    base = copy.deepcopy(disc.state_dict())
    for sign in (1.0, -1.0):  # +: fast was chosen and failed, slow succeeded; −: the other way round
        disc.load_state_dict(base)
        adv = sign * torch.tensor([-1.0, 1.0, 1.0, -1.0])
        with torch.no_grad():
            old = selection_probability(disc(obs, cand), chosen, 0.05)
        opt = torch.optim.AdamW(disc.parameters(), lr=1e-3)
        for _ in range(20):
            out = clipped_objective(selection_probability(disc(obs, cand), chosen, 0.05), old, adv, clip_eps=0.2)
            opt.zero_grad()
            out.loss.backward()
            opt.step()
        with torch.no_grad():
            after = disc(obs, cand)
        assert torch.all(sign * (after[:, 1] - after[:, 0]) > 0)  # the better candidate outranks the other everywhere


def test_scorer_init_runs_from_the_cli_and_removed_options_are_refused(curated, monkeypatch):
    from rad2cli.tracking.runs import read_metrics

    home = curated["home"]
    base = ["--dataset", curated["curated"], "--generator", curated["pretrain"], *TINY, "--batches", 1, "--no-disc-rl",
            "--no-ogo", "--rule-mix", 0]
    res = _rl(curated, monkeypatch, *base, "--disc-init", "head")
    assert res.exit_code == 0, res.output
    head = _weights(_runs(home)[-1])
    res = _rl(curated, monkeypatch, *base, "--disc-init", "scorer", "--scorer-steps", 3, "--scorer-clips", 2,
              "--reward-mix", "objective")
    assert res.exit_code == 0, res.output
    run = _runs(home)[-1]
    # progress goes to stderr as plain lines when it is not a terminal (a log stays readable)
    assert "] packing" in res.stderr and "supervised scorer" in res.stderr and "] rl: 1/1" in res.stderr
    assert "scorer/loss_first" in set(read_metrics(run).name)
    # without RL updates D keeps its initialisation: the scorer's, not the generator's head
    scorer = _weights(run)
    assert any(not torch.equal(head[k], scorer[k]) for k in head)
    for gone in (["--branch"], ["--adv-scale", "none"], ["--credit-window", "2"], ["--segment-s", "4"],
                 ["--reward-ttc", "front"], ["--ogo-targets", "retimed"], ["--extend-efficiency-only"]):
        res = _rl(curated, monkeypatch, *base, *gone)
        assert res.exit_code == 2 and "No such option" in res.stderr, gone
    res = _rl(curated, monkeypatch, *base, "--set", "branch=true")
    assert res.exit_code == 2 and "branch" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_the_rule_anchor_trains_d_without_rl_and_is_logged(curated, monkeypatch):
    """--rule-mix with --no-disc-rl: the anchor alone moves D off its head init (the scorer
    refreshed at the policy's own states); a negative weight is one line, exit 2."""
    from rad2cli.tracking.runs import read_metrics

    home = curated["home"]
    base = ["--dataset", curated["curated"], "--generator", curated["pretrain"], *TINY, "--batches", 1, "--no-disc-rl",
            "--no-ogo", "--disc-init", "head", "--no-filter"]
    res = _rl(curated, monkeypatch, *base, "--rule-mix", 0)
    assert res.exit_code == 0, res.output
    head = _weights(_runs(home)[-1])
    res = _rl(curated, monkeypatch, *base, "--rule-mix", 1.0)
    assert res.exit_code == 0, res.output
    run = _runs(home)[-1]
    m = read_metrics(run)
    bce = m[m.name == "disc/rule_bce"].value
    assert len(bce) and (bce > 0).all()
    anchored = _weights(run)
    assert any(not torch.equal(head[k], anchored[k]) for k in head)
    res = _rl(curated, monkeypatch, *base, "--rule-mix", -1)
    assert res.exit_code == 2 and "rule_mix" in res.stderr


def test_extra_parent_runs_are_recorded(curated, monkeypatch):
    import json

    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl

    monkeypatch.setenv("RAD2_HOME", str(curated["home"]))
    ingest = _runs(curated["home"], "-ingest-")[0].name
    cfg = RLConfig(group_size=2, candidates=4, sample_steps=1, clips_per_batch=2, val_clips=1, eval_every=1,
                   disc_steps=1, baselines=False, filter_std=0.0, scorer_steps=2, scorer_clips=2, batches=1)
    run_id, _, _ = train_rl(curated["curated"], curated["pretrain"], cfg, parent_runs=(ingest,))
    info = json.loads((curated["home"] / "runs" / run_id / "run.json").read_text())
    assert info["parents"]["runs"] == [curated["pretrain"], ingest]


def test_the_scorer_key_names_what_the_scorer_depends_on(tmp_path):
    from dataclasses import replace

    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.scorer import scorer_key

    ck = tmp_path / "g.safetensors"
    ck.write_bytes(b"weights")
    cfg = RLConfig()
    key = scorer_key(ck, "d@v1", ["a", "b"], cfg, 0)
    # RL-only settings leave it alone: ablation cells over them share one scorer
    for same in (replace(cfg, disc_lr=3e-5), replace(cfg, batches=3, group_size=8), replace(cfg, disc_init="random"),
                 replace(cfg, rule_mix=0.0)):
        assert scorer_key(ck, "d@v1", ["a", "b"], same, 0) == key
    changed = [scorer_key(ck, "d@v2", ["a", "b"], cfg, 0), scorer_key(ck, "d@v1", ["b", "a"], cfg, 0),
               scorer_key(ck, "d@v1", ["a", "b"], cfg, 1), scorer_key(ck, "d@v1", ["a", "b"], replace(cfg, h_reuse=4), 0),
               scorer_key(ck, "d@v1", ["a", "b"], replace(cfg, scorer_steps=10), 0),
               scorer_key(ck, "d@v1", ["a", "b"], replace(cfg, disc_init="head"), 0),  # fitted from the head-initialised D
               scorer_key(ck, "d@v1", ["a", "b"], replace(cfg, disc_encoder="shared"), 0),
               scorer_key(ck, "d@v1", ["a", "b"], replace(cfg, off_road="fail"), 0)]  # its labels veto off-road
    ck.write_bytes(b"other weights")
    changed.append(scorer_key(ck, "d@v1", ["a", "b"], cfg, 0))
    assert key not in changed and len(set(changed)) == len(changed)


def test_ogo_fine_tunes_on_every_buffer_decision(curated, monkeypatch):
    """With no decision retimed (γ_safe 0 s: nothing compressed; an unreachable lag: nothing
    extended), OGO still fine-tunes G on every decision's executed plan."""
    from safetensors.torch import load_file

    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import read_metrics

    home = curated["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    pre = load_file(str(home / "runs" / curated["pretrain"] / "checkpoints" / "best.safetensors"))
    cfg = RLConfig(group_size=2, candidates=4, sample_steps=1, clips_per_batch=2, val_clips=1, eval_every=1,
                   disc_steps=1, baselines=False, filter_std=0.0, scorer_steps=2, scorer_clips=2, batches=1,
                   buffer_batches=1, ogo=True, gamma_safe_s=0.0, lag_m=1e9)
    run_id, _, _ = train_rl(curated["curated"], curated["pretrain"], cfg)
    m = read_metrics(home / "runs" / run_id).set_index("name").value
    assert m["ogo/compressed_share"] == 0 and m["ogo/extended_share"] == 0
    gen = load_file(str(home / "runs" / run_id / "checkpoints" / "generator_last.safetensors"))
    assert any(not torch.equal(gen[k], pre[k]) for k in pre)
    assert 0 < m["ogo/targets"] <= m["rollout/decisions"]


# --------------------------------------------------------------------------- --device
# Every command that runs the networks puts them on --device. No GPU here, so the device is
# faked: resolve_device hands out torch's "meta" device (shapes without data) for cuda. A
# command whose models really went there fails on the first value read back from them
# (.item() or the copy back to the CPU), never on a device mismatch; one that left them on
# the CPU would succeed, and fail the test. (Here, beside the rl tests, to share their
# curated fixture on one pytest worker.)

META_ERRORS = ("Cannot copy out of meta tensor", "cannot be called on meta tensors")


@pytest.fixture
def fake_cuda(monkeypatch):
    import rad2cli.models.device as device

    real = device.resolve_device
    monkeypatch.setattr(device, "resolve_device", lambda name: torch.device("meta") if name != "cpu" else real(name))


@pytest.mark.parametrize("cmd", ["pretrain", "eval", "curate", "rl"])
def test_the_models_run_on_the_chosen_device(cmd, curated, fake_cuda, monkeypatch):
    monkeypatch.setenv("RAD2_HOME", str(curated["home"]))
    pre = curated["pretrain"]
    args = {
        "pretrain": ["pretrain", "--dataset", "tiny", "--max-steps", "1", "--batch-size", "4", "--val-clips", "2",
                     "--model", "d_model=16", "--model", "dit_layers=1"],
        "eval": ["eval", pre, "--clips", "1", "-M", "2", "-K", "1", "--record", "0", "--baseline", "log_replay"],
        "curate": ["curate", "--dataset", "tiny", "--generator", pre, "--clips", "2", "--rollouts", "2", "-M", "2",
                   "-K", "1", "--eval-clips", "1", "--record", "0", "--name", "devcur"],
        "rl": ["rl", "--dataset", curated["curated"], "--generator", pre, "--batches", "1", "--group-size", "2",
               "-M", "2", "-K", "1", "--clips-per-batch", "2", "--val-clips", "1", "--no-baselines",
               "--scorer-steps", "1", "--scorer-clips", "1"],
    }[cmd]
    res = runner.invoke(app, args + ["--device", "cuda"])
    assert res.exit_code != 0 and res.exception is not None, res.output
    assert any(m in str(res.exception) for m in META_ERRORS), repr(res.exception)


def test_runs_record_their_device(curated):
    """The chain's runs (made without --device) say they ran on the CPU."""
    info = json.loads((curated["home"] / "runs" / curated["pretrain"] / "run.json").read_text())
    assert info["config"]["device"] == "cpu"


@pytest.mark.parametrize("agents,encoder,floor", [("log", "own", 0.0), ("idm", "own", 0.0), ("log", "shared", 0.0),
                                                  ("log", "own", 0.05)])
def test_a_fresh_batch_re_observes_to_selection_ratio_one(curated, monkeypatch, agents, encoder, floor):
    """Before D's first step on a batch, every decision's re-created observation gives the
    probability it was drawn with: the ratio is 1 (up to the rounding of another batch
    composition). With reactive agents this needs the agent inputs the decisions recorded
    (tests/sim/test_rollout.py shows the logged agents' differ once agents react). A
    shared-encoder D's update recomputes G's tokens, which must give the planner's scores.
    With ``z_std_floor`` the exploration and the ratio use the same floored spread."""
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import read_metrics

    home = curated["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    cfg = RLConfig(group_size=2, candidates=4, sample_steps=1, clips_per_batch=2, val_clips=1, eval_every=1,
                   disc_steps=1, disc_minibatch=4096, baselines=False, filter=False, batches=1, disc_init="head",
                   rule_mix=0.0, agents=agents, disc_encoder=encoder,
                   **(dict(explore="softmax-z", temperature=0.25, z_std_floor=floor) if floor else
                      dict(explore="softmax", temperature=1.0)))
    run_id, _, _ = train_rl(curated["curated"], curated["pretrain"], cfg)
    m = read_metrics(home / "runs" / run_id).set_index("name").value
    assert m["rollout/decisions"] > 4
    assert m["disc/ratio_max_dev"] < 1e-4 and m["disc/clip_fraction"] == 0
    assert m["disc/age0/ratio_mean"] == pytest.approx(1.0, abs=1e-5)
    assert 0 < m["disc/score_spread"] < 0.5  # scores in [0, 1]


@pytest.mark.slow  # two tiny RL runs, 14 s
def test_a_run_saves_its_config_and_re_runs_from_it(curated, monkeypatch):
    """config.toml holds the resolved settings; --config re-runs them; --set and named
    options win over the file; bad keys and values in a file are one line naming it."""
    home = curated["home"]
    base = ["--dataset", curated["curated"], "--generator", curated["pretrain"], *TINY, "--batches", 1, "--no-ogo",
            "--set", "rule_mix=0", "--set", "dual_clip=3"]
    res = _rl(curated, monkeypatch, *base)
    assert res.exit_code == 0, res.output
    first = _runs(home)[-1]
    text = (first / "config.toml").read_text()
    assert "dual_clip = 3.0" in text and "rule_mix = 0.0" in text and "# c > 1 of dual clipping" in text
    assert f'dataset = "{curated["curated"]}' in text
    res = _rl(curated, monkeypatch, "--config", first / "config.toml", "--set", "disc_steps=2")
    assert res.exit_code == 0, res.output
    second = _runs(home)[-1]
    a = json.loads((first / "run.json").read_text())["config"]
    b = json.loads((second / "run.json").read_text())["config"]
    assert b["disc_steps"] == 2 and {k: v for k, v in a.items() if k not in ("disc_steps", "scorer_key")} == \
        {k: v for k, v in b.items() if k not in ("disc_steps", "scorer_key")}
    bad = home / "bad.toml"
    bad.write_text("no_such_knob = 1\n")
    res = _rl(curated, monkeypatch, "--config", bad)
    assert res.exit_code == 2 and "no_such_knob" in res.stderr and "bad.toml" in res.stderr
    bad.write_text("dual_clip = 0.5\n")
    res = _rl(curated, monkeypatch, *base[:4], "--config", bad)
    assert res.exit_code == 2 and "dual_clip" in res.stderr and len(res.stderr.strip().splitlines()) == 1


class _FakeRec:
    """An RLRecipe's surface as RLTraining drives it, recording the calls."""

    def __init__(self):
        self.batch, self.best, self.history, self.calls = 0, float("-inf"), [], []

    def collect(self):
        self.calls.append(("collect", self.batch))
        return {"time/collect_s": 1.0, "rollout/reward_mean": 0.5}

    def update_discriminator(self):
        self.calls.append(("disc", self.batch))
        return {"time/disc_s": 2.0}

    def update_generator(self):
        self.calls.append(("gen", self.batch))
        return {"time/gen_s": 0.25}

    def periodic_eval(self):
        self.calls.append(("eval", self.batch))
        self.history.append({"batch": self.batch})
        return {"val/composite": float(self.batch), "time/eval_s": 0.5}

    def save_state(self):
        self.calls.append(("save_state", self.batch))

    def load_state(self, folder, state=None):
        self.calls.append(("load_state", folder, state))
        self.batch, self.history = 2, [{"batch": 2}]


class _FakeRun:
    def __init__(self, path):
        self.checkpoints_dir, self.logged = path, []

    def log_metrics(self, step, values):
        self.logged.append((step, dict(values)))


def _training(tmp_path, state=None, **cfg):
    from dataclasses import replace

    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import RLTraining

    live = []
    live_fn = lambda step, values: live.append(step)  # noqa: E731
    live_fn.close = lambda: live.append("closed")
    (tmp_path / "ck").mkdir(exist_ok=True)
    rec, run = _FakeRec(), _FakeRun(tmp_path / "ck")
    return RLTraining(rec, run, replace(RLConfig(), **cfg), None, live_fn, state=state), rec, run, live


def test_rl_training_batches_evaluated_every_eval_every_and_at_the_last(tmp_path):
    from rad2cli.recipes.loop import run_recipe

    events = []
    tr, rec, run, live = _training(tmp_path, batches=5, eval_every=2, minutes=None)
    run_recipe(tr, lambda k, i: events.append((k, i)))
    assert [c for c in rec.calls if c[0] == "eval"] == [("eval", 2), ("eval", 4), ("eval", 5)]
    assert rec.calls[:3] == [("collect", 0), ("disc", 0), ("gen", 0)]  # collect → D → G, then the batch counts
    assert [s for s, _ in run.logged] == [1, 2, 3, 4, 5] and live == [1, 2, 3, 4, 5, "closed"]
    assert run.logged[0][1]["time/batch_s"] == pytest.approx(3.25)  # collect + D + G
    assert run.logged[1][1]["time/batch_s"] == pytest.approx(3.75) and run.logged[1][1]["val/composite"] == 2.0
    # after every batch, and not once more at the end: the last batch's state had its evaluation
    assert [c[1] for c in rec.calls if c[0] == "save_state"] == [1, 2, 3, 4, 5]
    assert events[0] == ("start", {"total": 5, "done": 0}) and [i["batch"] for k, i in events[1:]] == [1, 2, 3, 4, 5]


def test_rl_training_minutes_budget_ends_between_evaluations_with_one_more(tmp_path, monkeypatch):
    import rad2cli.rl.train as train
    from rad2cli.recipes.loop import run_recipe

    clock = iter(range(0, 10_000, 25))  # each look at the clock: 25 s later
    monkeypatch.setattr(train.time, "perf_counter", lambda: float(next(clock)))
    tr, rec, run, _ = _training(tmp_path, batches=None, minutes=1.0, eval_every=4)
    run_recipe(tr)
    assert rec.batch == 2  # the clock starts at 25 s (start()); 50 and 75 s are within the minute, 100 s is not
    assert [c for c in rec.calls if c[0] == "eval"] == [("eval", 2)]  # not due at 2: the final evaluation
    assert run.logged[-1] == (2, {"val/composite": 2.0, "time/eval_s": 0.5})
    assert [c[1] for c in rec.calls if c[0] == "save_state"] == [1, 2, 2]  # again: the final evaluation is in it


def test_rl_training_resume_loads_the_state_and_copies_the_best_checkpoints(tmp_path):
    read = {"batch": 2}  # the state train_rl read already (checked before packing): not read again
    tr, rec, run, _ = _training(tmp_path, state=read, batches=3, eval_every=2)
    old = tmp_path / "old"
    old.mkdir()
    (old / "generator_best.safetensors").write_bytes(b"g")
    tr.resume(old)
    assert rec.calls == [("load_state", old, read)] and rec.batch == 2 and tr.state is None
    assert (run.checkpoints_dir / "generator_best.safetensors").read_bytes() == b"g"
    assert not (run.checkpoints_dir / "discriminator_best.safetensors").exists()  # none saved: none copied
    assert tr.start() == {"total": 3, "done": 2} and not tr.done()  # one batch left of 3


def test_resume_refuses_turning_the_rule_anchor_on_or_off(curated, monkeypatch):
    """The buffer of a run without the anchor holds no rule labels (a KeyError in the first
    D step before): switching rule_mix across 0 on --resume is one line naming it, exit 2."""
    home = curated["home"]
    base = ["--dataset", curated["curated"], "--generator", curated["pretrain"], *TINY, "--no-ogo", "--no-filter"]
    res = _rl(curated, monkeypatch, *base, "--batches", 1, "--rule-mix", 0)
    assert res.exit_code == 0, res.output
    off = _runs(home)[-1]
    before = _runs(home)
    for args in (["--set", "rule_mix=1.0"], ["--rule-mix", "2"]):
        res = _rl(curated, monkeypatch, "--resume", off.name, "--batches", 2, *args)
        assert res.exit_code == 2, res.output
        line = [l for l in res.stderr.splitlines() if l.strip()]
        assert len(line) == 1 and "rule_mix" in line[0] and f"--resume {off.name}" in line[0], res.stderr
    assert _runs(home) == before  # refused before any run starts (the same side of 0: test_check_resumed_buffer_…)


def test_check_resumed_buffer_known_cases():
    from dataclasses import replace

    from rad2cli.errors import Rad2InputError
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import check_resumed_buffer

    on, off = RLConfig(), replace(RLConfig(), rule_mix=0.0)
    labelled, bare = {"buffer": [{"rule_label": 1, "step": 0}]}, {"buffer": [{"step": 0}]}
    for state, cfg in ((labelled, on), (bare, off), ({"buffer": []}, on), ({"buffer": []}, off), ({}, on)):
        check_resumed_buffer(state, cfg, "r")  # same side of 0, or nothing buffered
    for state, cfg, was in ((bare, on, "off (rule_mix = 0)"), (labelled, off, "on (rule_mix > 0)")):
        with pytest.raises(Rad2InputError, match=r"rule anchor " + re.escape(was)):
            check_resumed_buffer(state, cfg, "r")


def test_rl_training_resumed_with_nothing_left_saves_its_own_state(tmp_path):
    """A run resumed at its budget trains no batch: finish saves the state once, into the new run."""
    from rad2cli.recipes.loop import run_recipe

    tr, rec, run, _ = _training(tmp_path, batches=2, eval_every=2)
    run_recipe(tr, resume=tmp_path)
    assert [c[0] for c in rec.calls] == ["load_state", "save_state"] and run.logged == []
def test_a_shared_encoder_run_scores_with_its_generator_and_evaluates(curated, monkeypatch):
    """--disc-encoder shared end to end: the scorer (read from the pretrained G), the RL
    update, the baselines and ``rad2 eval`` of the run, which pairs each saved D with the
    generator saved beside it (recorded in the D checkpoint)."""
    from rad2cli.models.checkpoint import checkpoint_extra, load_discriminator

    home = curated["home"]
    res = _rl(curated, monkeypatch, "--dataset", curated["curated"], "--generator", curated["pretrain"],
              *[a for a in TINY if a != "--no-baselines"], "--batches", 1, "--disc-encoder", "shared",
              "--disc-init", "scorer", "--rule-mix", 1.0)
    assert res.exit_code == 0, res.output
    run = _runs(home)[-1]
    ck = run / "checkpoints"
    d = load_discriminator(ck / "discriminator_last.safetensors")
    assert d.shared and not any(k.startswith(("map_enc", "bev_enc")) for k in d.state_dict())
    assert checkpoint_extra(ck / "discriminator_last.safetensors")["scene_encoder"] == "generator_last.safetensors"
    assert checkpoint_extra(ck / "scorer.safetensors")["scene_encoder"].endswith(".safetensors")
    table = pd.read_parquet(run / "results" / "closed_loop.parquet")
    assert {"G + supervised scorer", "G + untrained D", "rad2 (last)"} <= set(table.planner)
    res = runner.invoke(app, ["eval", run.name, "-M", "4", "-K", "1", "--clips", "2"])
    assert res.exit_code == 0, res.output
    res = _rl(curated, monkeypatch, "--dataset", curated["curated"], "--generator", curated["pretrain"], *TINY,
              "--batches", 1, "--disc-encoder", "theirs")
    assert res.exit_code == 2 and "disc_encoder" in res.stderr


@pytest.mark.parametrize("credit", ["oracle", "oracle_gap"])
def test_oracle_credit_buffers_the_teachers_verdict_and_every_run_logs_the_signal(curated, monkeypatch, credit):
    """``credit=oracle``: the buffered advantage of each decision is the z-score of its
    chosen candidate's rule label among its M (the labels the anchor buffers beside it);
    ``oracle_gap`` the label less the M's mean; every run logs how its advantages
    correlate with that verdict."""
    from rad2cli.models.checkpoint import read_training_state
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.credit import chosen_label_z
    from rad2cli.rl.recipe import RLRecipe
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import read_metrics

    home = curated["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    cfg = RLConfig(group_size=2, candidates=4, sample_steps=1, clips_per_batch=2, val_clips=1, eval_every=1,
                   disc_steps=1, baselines=False, filter=False, batches=1, disc_init="head", rule_mix=1.0,
                   credit=credit)
    run_id, _, _ = train_rl(curated["curated"], curated["pretrain"], cfg)
    st = read_training_state(home / "runs" / run_id / "checkpoints" / "training_state.pt", RLRecipe.STATE_KEYS)
    (b,) = st["buffer"]
    assert len(b["advantage"]) > 4
    want = chosen_label_z(b["rule_label"], b["chosen"], standardise=credit == "oracle")
    np.testing.assert_allclose(b["advantage"], want, atol=1e-4)  # labels buffered in float32
    assert np.abs(np.asarray(b["advantage"])).max() > 0
    m = read_metrics(home / "runs" / run_id).set_index("name").value
    assert m["adv/chosen_label_z"] <= m["adv/best_label_z"] and "time/targets_s" in m


def test_branch_credit_buffers_the_informative_branched_decisions(curated, monkeypatch):
    """``credit=branch``: at most ``branch_decisions`` decisions a batch are branched, each
    buffered one carries its branch advantage (not 0: the uninformative are dropped) at
    weight 1, and the run logs the branches' env-steps; the rollouts' env-steps stay
    those of the rollouts."""
    from rad2cli.models.checkpoint import read_training_state
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.recipe import RLRecipe
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import read_metrics

    home = curated["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    cfg = RLConfig(group_size=2, candidates=4, sample_steps=1, clips_per_batch=2, val_clips=1, eval_every=1,
                   disc_steps=1, baselines=False, batches=1, disc_init="head", rule_mix=0.0, credit="branch",
                   branch_decisions=12, branch_group=3, branch_steps=20)
    run_id, _, _ = train_rl(curated["curated"], curated["pretrain"], cfg)
    st = read_training_state(home / "runs" / run_id / "checkpoints" / "training_state.pt", RLRecipe.STATE_KEYS)
    m = read_metrics(home / "runs" / run_id).set_index("name").value
    assert m["branch/decisions"] == 12
    assert 12 * 3 <= m["branch/env_steps"] <= 12 * 3 * 20
    (b,) = st["buffer"]
    assert 0 < len(b["advantage"]) <= 12
    assert np.all(np.asarray(b["advantage"]) != 0) and np.all(np.asarray(b["weight"]) == 1)
    assert len(b["advantage"]) == round(12 * m["branch/informative_share"])


def test_group_branch_objective_trains_every_branched_candidate(curated, monkeypatch):
    """``branch_objective=group``: each buffered decision carries its K branched candidates
    (the chosen one first), their behaviour probabilities (column 0 the one the rollout
    drew it with), masses summing to 1 and advantages whose mass-weighted mean is 0; on
    the first step, before any update, every candidate's ratio is 1 (nothing clipped)."""
    from rad2cli.models.checkpoint import read_training_state
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.recipe import RLRecipe
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import read_metrics

    home = curated["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    cfg = RLConfig(group_size=2, candidates=4, sample_steps=1, clips_per_batch=2, val_clips=1, eval_every=1,
                   disc_steps=1, baselines=False, batches=1, disc_init="head", rule_mix=0.0, credit="branch",
                   branch_decisions=12, branch_group=3, branch_steps=20, branch_objective="group")
    run_id, _, _ = train_rl(curated["curated"], curated["pretrain"], cfg)
    st = read_training_state(home / "runs" / run_id / "checkpoints" / "training_state.pt", RLRecipe.STATE_KEYS)
    m = read_metrics(home / "runs" / run_id).set_index("name").value
    (b,) = st["buffer"]
    idx, old, mass, adv = (np.asarray(b[k]) for k in ("branch_idx", "branch_old_prob", "branch_mass", "branch_adv"))
    assert idx.shape == old.shape == mass.shape == adv.shape == (len(b["chosen"]), 3)
    np.testing.assert_array_equal(idx[:, 0], b["chosen"])
    np.testing.assert_allclose(old[:, 0], b["old_prob"], rtol=1e-9)
    np.testing.assert_allclose(mass.sum(1), 1.0)
    np.testing.assert_allclose((mass * adv).sum(1), 0.0, atol=1e-9)
    assert np.abs(adv).max() > 0
    # float32 rescoring, amplified by softmax-z's 1/τ = 10: far inside the clip range of 0.2
    assert m["disc/clip_fraction"] == 0.0 and m["disc/ratio_max_dev"] < 1e-3


def test_proximal_ratio_starts_every_update_inside_the_trust_region(curated, monkeypatch):
    """``ratio_ref=proximal``: in the second batch's update the decisions of the first (one
    batch old, collected by D before its first update) start at ratio 1, nothing clipped."""
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import read_metrics

    home = curated["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    cfg = RLConfig(group_size=2, candidates=4, sample_steps=1, clips_per_batch=2, val_clips=1, eval_every=2,
                   disc_steps=1, disc_minibatch=512, baselines=False, batches=2, disc_init="head", rule_mix=0.0,
                   credit="branch", branch_decisions=12, branch_group=3, branch_steps=20, branch_objective="group",
                   ratio_ref="proximal", disc_lr=1e-2)
    run_id, _, _ = train_rl(curated["curated"], curated["pretrain"], cfg)
    m = read_metrics(home / "runs" / run_id)
    last = m[m.step == m.step.max()].set_index("name").value
    assert last["disc/age1/clip_fraction"] == 0.0 and last["disc/age1/ratio_mean"] == 1.0
    assert last["disc/clip_fraction"] == 0.0 and last["disc/ratio_max_dev"] == 0.0
