"""The restricted unpickler loads data pickles and refuses anything that could run code."""

from __future__ import annotations

import os
import pickle
from collections import OrderedDict, defaultdict

import numpy as np
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.safe_pickle import safe_load, safe_loads


class _Evil:
    def __init__(self, cmd: str):
        self.cmd = cmd

    def __reduce__(self):
        return (os.system, (self.cmd,))


def test_round_trip_numpy_and_containers(tmp_path):
    dd = defaultdict(list)
    dd["a"].append(1)
    obj = {
        "f64": np.arange(6, dtype=np.float64).reshape(2, 3),
        "f32": np.ones(3, np.float32),
        "bool": np.array([True, False]),
        "str": np.array(["a", "bc"]),
        "scalar": np.float64(2.5),
        "int_scalar": np.int32(7),
        "od": OrderedDict([("x", 1), ("y", [1.0, (2, 3)])]),
        "dd": dd,
        "set": {1, 2},
        "none": None,
    }
    for protocol in (3, 4, 5):
        path = tmp_path / f"ok{protocol}.pkl"
        path.write_bytes(pickle.dumps(obj, protocol=protocol))
        got = safe_load(path)
        assert got["f64"].shape == (2, 3) and np.array_equal(got["f64"], obj["f64"])
        assert got["f32"].dtype == np.float32
        assert got["str"].tolist() == ["a", "bc"]
        assert got["scalar"] == 2.5 and got["int_scalar"] == 7
        assert isinstance(got["od"], OrderedDict) and got["od"]["y"] == [1.0, (2, 3)]
        assert isinstance(got["dd"], defaultdict) and got["dd"]["a"] == [1]
        assert got["set"] == {1, 2}


def test_legacy_numpy_core_name_is_accepted():
    # Pickles written by numpy < 2 name numpy.core.multiarray; protocol 3 spells globals as text.
    data = pickle.dumps({"a": np.arange(3.0)}, protocol=3)
    if b"numpy._core.multiarray\n" in data:
        data = data.replace(b"numpy._core.multiarray\n", b"numpy.core.multiarray\n")
    assert b"numpy.core.multiarray\n" in data
    assert np.array_equal(safe_loads(data)["a"], np.arange(3.0))


def test_os_system_is_refused_without_running(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"x": _Evil(f"echo pwned > {marker}")}))
    with pytest.raises(Rad2InputError) as err:
        safe_load(path)
    msg = str(err.value)
    assert "forbidden class" in msg and "system" in msg and str(path) in msg
    assert not marker.exists()


@pytest.mark.parametrize(
    "module,name",
    [("builtins", "eval"), ("subprocess", "Popen"), ("numpy", "load"), ("numpy.testing", "assert_"),
     ("builtins", "getattr"), ("collections", "namedtuple")],
)
def test_other_globals_are_refused(module, name, tmp_path):
    # Protocol-0 GLOBAL opcode naming module.name, called with no arguments.
    path = tmp_path / "g.pkl"
    path.write_bytes(f"c{module}\n{name}\n(tR.".encode())
    with pytest.raises(Rad2InputError, match=f"forbidden class {module}.{name}"):
        safe_load(path)


def test_truncated_pickle(tmp_path):
    data = pickle.dumps({"a": np.arange(100.0)}, protocol=4)
    path = tmp_path / "cut.pkl"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(Rad2InputError) as err:
        safe_load(path)
    assert "pickle" in str(err.value) and str(path) in str(err.value)


def test_garbage_and_missing_file(tmp_path):
    path = tmp_path / "junk.pkl"
    path.write_bytes(b"not a pickle at all")
    with pytest.raises(Rad2InputError, match="junk.pkl"):
        safe_load(path)
    with pytest.raises(Rad2InputError, match="absent.pkl"):
        safe_load(tmp_path / "absent.pkl")
