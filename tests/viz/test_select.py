"""``rad2cli/viz/select.py``: the clips a recording holds, and one clip cut out of it (every
other clip's entities dropped, the rest as they were); an unknown clip is one line naming it."""

from __future__ import annotations

import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.viz.inspect import summary
from rad2cli.viz.recording import Recorder
from rad2cli.viz.scene import log_rollout
from rad2cli.viz.select import clip_keys, filter_clip


@pytest.fixture
def rrd(tmp_path, make_trace):
    path = tmp_path / "recording.rrd"
    with Recorder(path, "sim-1", "sim") as rec:
        for clip_id in ("c0", "c1", "c10"):
            log_rollout(rec, make_trace(clip_id))
    return path


def test_clip_keys_are_the_scenes_of_the_recording(rrd):
    assert clip_keys(rrd) == ["c0", "c1", "c10"]


def test_filter_keeps_one_clip_only(rrd, tmp_path):
    out = filter_clip(rrd, "c1", tmp_path / "c1.rrd")
    assert out == tmp_path / "c1.rrd" and clip_keys(out) == ["c1"]  # not c10: whole keys match
    before, after = summary(rrd)["entities"], summary(out)["entities"]
    assert {k: v for k, v in before.items() if "/c1/" in k or k.endswith("/c1")} == \
        {k: v for k, v in after.items() if k.split("/")[0] in ("sim", "bev", "metrics", "events")}
    assert after["sim/c1/0/ego"] == before["sim/c1/0/ego"]


def test_unknown_clip_names_the_clip_and_what_there_is(rrd, tmp_path):
    with pytest.raises(Rad2InputError) as e:
        filter_clip(rrd, "c2", tmp_path / "x.rrd")
    assert "recording has no clip 'c2' (it has c0, c1, c10)" in str(e.value)
    assert e.value.clip == "c2" and e.value.file == str(rrd) and not (tmp_path / "x.rrd").exists()
