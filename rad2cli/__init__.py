"""rad2: a workbench for closed-loop RL of driving planners (RAD-2)."""

__version__ = "0.1.0"
