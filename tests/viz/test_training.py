"""``rad2cli/viz/training.py``: training scalars and a metrics table on the ``train_step`` timeline."""

from __future__ import annotations

import pandas as pd
from tiny_scenes import column

from rad2cli.viz.inspect import summary
from rad2cli.viz.recording import Recorder
from rad2cli.viz.training import log_metrics_table, log_training_scalars


def test_training_scalars_and_metrics_table(tmp_path):
    with Recorder(tmp_path, "train-1", "train") as rec:
        for step in range(5):
            log_training_scalars(rec, step, {"loss/policy": 1.0 / (step + 1), "entropy": 0.5})
        df = pd.DataFrame({"step": [3, 1, 2, 1, 7], "name": ["eval/ttc", "eval/ttc", "eval/ttc", "lr", "lr"],
                           "value": [1.0, 2.0, 3.0, 4.0, 5.0]})
        assert log_metrics_table(rec, df) == 2
    rrd = tmp_path / "recording.rrd"
    s = summary(rrd)
    assert s["timelines"] == ["train_step"]
    e = s["entities"]
    assert e["train/loss/policy"]["rows"] == 5 and e["train/entropy"]["rows"] == 5
    assert e["train/eval/ttc"]["rows"] == 3 and e["train/lr"]["rows"] == 2
    assert [v[0] for v in column(rrd, "train/eval/ttc", "scalars")] == [2.0, 3.0, 1.0]  # sorted by step
