"""rad2: a workbench for closed-loop RL of driving planners (RAD-2)."""

__version__ = "0.1.0"

import os as _os

# Busy-waiting OpenMP threads stall every torch op when the other core is busy (measured:
# a denoiser step 410 ms → 85 ms); passive waiting costs nothing measurable on a quiet machine.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
