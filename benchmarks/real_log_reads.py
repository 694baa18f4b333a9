"""Reading the real-log samples: TFRecord CRC-32C (wheel vs pure Python), WOMD Scenario
decoding through protobuf, and an AV2 sensor log. Prints JSON.

    python benchmarks/real_log_reads.py [--data ../shared/data] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from rad2cli.data.sources import av2_sensor, womd


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    default = os.environ.get("RAD2_SHARED_DATA") or str(Path(__file__).resolve().parents[2] / "shared" / "data")
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=Path(default))
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    out: dict = {"benchmark": "real_log_reads", "crc32c_backend": "google-crc32c" if womd._google_crc32c else "python"}
    mb = os.urandom(1 << 20)
    out["crc32c_s_per_mb"] = _best(lambda: womd.crc32c(mb), a.repeat)
    out["crc32c_python_s_per_mb"] = _best(lambda: womd.crc32c_python(mb), 1)
    tfrecord = a.data / "womd" / "womd_scenario_input.tfrecord"
    if tfrecord.is_file():
        out["womd_record_mb"] = round(tfrecord.stat().st_size / 1e6, 3)
        out["womd_read_s"] = _best(lambda: list(womd.read(tfrecord)), a.repeat)
        out["womd_read_no_crc_s"] = _best(lambda: list(womd.read(tfrecord, verify_data_crc=False)), a.repeat)
    logs = a.data / "av2" / "sensor_logs"
    if logs.is_dir():
        out["av2_sensor_log_read_s"] = _best(lambda: list(av2_sensor.read(logs)), a.repeat)
    print(json.dumps({k: round(v, 6) if isinstance(v, float) else v for k, v in out.items()}, indent=2))


if __name__ == "__main__":
    main()
