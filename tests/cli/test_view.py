"""``rad2 view RL_RUN``: training curves in panels (the whole metrics table, final/ included),
``--eval`` for the evaluation rollouts, one-line refusals, and a headless screenshot."""

from __future__ import annotations

from pathlib import Path

import pytest
from blueprints import RL_METRICS, blueprint_views
from fake_runs import make_run
from tiny_scenes import small_trace
from cli_run import err_line, rad2

from rad2cli.viz.recording import Recorder
from rad2cli.viz.scene import log_rollout


@pytest.fixture
def rl_run(rad2_home) -> Path:
    metrics = [(b, n, v * (1 + 0.1 * b)) for b in range(4) for n, v in RL_METRICS.items()
               if not n.startswith("final/")]
    metrics += [(3, f"final/{p}/{c}/{k}", 0.5) for p in ("pdm", "G + supervised scorer") for c in ("safety", "efficiency")
                for k in ("CR", "EP@1.0")]
    run = make_run(rad2_home, "rl-1", "rl", metrics=metrics)
    with Recorder(run / "eval_recording.rrd", "rl-1", "sim") as rec:
        log_rollout(rec, small_trace())
    return run


@pytest.fixture
def shown(stand_in):
    """Stand in for the viewer: note what it would show (read before the temp folder goes)."""
    seen = {}

    def fake(rrd, **kw):
        seen["rrd"] = Path(rrd)
        seen["views"] = blueprint_views(Path(rrd))
        return 0

    stand_in("rad2cli.viz.viewer.open_viewer", fake)
    return seen


def test_rl_run_shows_panels_per_group_from_the_metrics_table(rl_run, shown):
    res = rad2("view", "rl-1")
    assert res.exit_code == 0, res.output
    assert "rad2 view rl-1 --eval" in res.stdout  # the rollouts are one flag away (a hint: not on stderr)
    assert "--eval" not in res.stderr
    names = [v["name"] for v in shown["views"]]
    plots = [v for v in shown["views"] if v["class"] == "TimeSeries"]
    groups = {q.removeprefix("+ /train/").split("/")[0] for v in plots for q in v["queries"]}
    assert groups == {"rollout", "adv", "disc", "ogo", "eval", "val", "time", "scorer", "my_probe", "lr"}
    assert "rollout rates" in names
    # final/ (logged after the live stream closed, once, planner × clips × metric) is a table
    assert {v["name"]: v["class"] for v in shown["views"]}["final evaluation"] == "TextDocument"
    for v in plots:  # every panel holds one group
        assert len({q.removeprefix("+ /train/").split("/")[0] for q in v["queries"]}) == 1


def test_eval_flag_shows_the_evaluation_rollouts(rl_run, shown):
    res = rad2("view", "rl-1", "--eval")
    assert res.exit_code == 0, res.output
    assert shown["rrd"] == rl_run / "eval_recording.rrd"
    res = rad2("view", "rl-1", "--eval", "--clip", "c0")  # one clip of them
    assert res.exit_code == 0, res.output
    assert shown["rrd"].name == "clip.rrd"


@pytest.mark.parametrize("args, needle", [
    (["view", "pre-1", "--eval"], "recorded no evaluation rollouts"),
    (["view", "rl-1", "--clip", "c0"], "add --eval"),
    (["view", "demo@abc", "--eval"], "--eval needs an rl run"),
])
def test_bad_requests_are_one_line_exit_2(rl_run, rad2_home, shown, args, needle):
    make_run(rad2_home, "pre-1", "pretrain")
    res = rad2(*args)
    assert res.exit_code == 2, res.output
    assert needle in err_line(res)


def test_screenshot_of_rl_training_panels(rl_run, tmp_path):
    out = tmp_path / "rl.png"
    res = rad2("view", "rl-1", "--screenshot", out)
    if res.exit_code == 2 and "mesa-vulkan-drivers" in res.stderr:
        pytest.skip(f"no software Vulkan renderer for the headless viewer: {err_line(res)}")
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 10_000


def test_a_run_shows_its_recording_and_clip_cuts_one_clip_out(rad2_home, stand_in):
    from rad2cli.viz.select import clip_keys

    run = make_run(rad2_home, "sim-1", "sim run")
    with Recorder(run / "recording.rrd", "sim-1", "sim") as rec:
        for clip_id in ("ca", "cb"):
            log_rollout(rec, small_trace(clip_id))
    seen = []
    stand_in("rad2cli.viz.viewer.open_viewer",
             lambda rrd, **kw: seen.append((Path(rrd), clip_keys(Path(rrd)), kw)) or 0)
    res = rad2("view", "sim-1")
    assert res.exit_code == 0, res.output
    assert seen[-1][:2] == (run / "recording.rrd", ["ca", "cb"])
    assert seen[-1][2] == {"web": False, "port": 9090, "screenshot": None, "at_s": None}
    res = rad2("view", "sim-1", "--clip", "cb", "--web", "--port", 9999)
    assert res.exit_code == 0, res.output
    assert seen[-1][0].name == "clip.rrd" and seen[-1][1] == ["cb"] and seen[-1][2]["port"] == 9999
    assert "http://127.0.0.1:9999" in res.stderr


def test_a_run_without_a_recording_and_an_unknown_target(rad2_home, shown):
    make_run(rad2_home, "pre-1", "pretrain")
    res = rad2("view", "pre-1")
    assert res.exit_code == 2 and "run has no recording" in err_line(res) and "recording.rrd" in err_line(res)
    res = rad2("view", "nothing-here")
    assert res.exit_code == 2 and "nothing-here" in err_line(res)
    assert "rrd" not in shown  # the viewer never opened
