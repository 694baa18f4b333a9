"""Where the models run (``--device``): the CPU, or a CUDA GPU.

Only the networks move. Simulation, rewards and tables stay numpy on the CPU, and the
models' entry points (:meth:`Generator.sample`, :meth:`Generator.loss`,
:meth:`Discriminator.logits`) take their inputs on any device, run on their own and hand
results back on the device of the observation they were given, so callers never move a
tensor themselves. Results on CUDA differ from CPU ones in the last digits (other kernels
round differently), and a seed fixes them on one machine only up to cuBLAS's own
determinism; the CPU is the reference.
"""

from __future__ import annotations

import re

from rad2cli.errors import Rad2InputError

DEVICES = "cpu, cuda or cuda:N"
_PATTERN = re.compile(r"cpu|cuda(:\d+)?")


def check_device_name(name: str) -> None:
    """Refuse a device string that is neither ``cpu`` nor ``cuda[:N]`` (no torch import:
    configs call this when they are built)."""
    if not isinstance(name, str) or not _PATTERN.fullmatch(name):
        raise Rad2InputError(f"--device must be {DEVICES}, not {name!r}", field="device")


def resolve_device(name: str):
    """``name`` as a ``torch.device``, after checking that this machine has it: a CUDA
    device must be visible to torch (a CUDA build, a driver, the index in range)."""
    import torch

    check_device_name(name)
    dev = torch.device(name)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch is a CPU build" if torch.version.cuda is None else "no CUDA device is visible"
            raise Rad2InputError(f"--device {name}: {why} (torch {torch.__version__}); use --device cpu",
                                 field="device")
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise Rad2InputError(f"--device {name}: this machine has {n} CUDA device(s), cuda:0..cuda:{n - 1}",
                                 field="device")
    return dev


def to_device(device, *xs):
    """Each of ``xs`` (tensors, Observations or None) on ``device``: the models' entry points
    move their inputs with it. Already there, a value is returned as it is (no copy, no new
    Observation), so the CPU path is untouched."""
    return tuple(x if x is None or _device_of(x) == device else x.to(device) for x in xs)


def _device_of(x):
    from rad2cli.sim.types import Observation

    return x.bev.device if isinstance(x, Observation) else x.device
