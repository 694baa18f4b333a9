"""Run registry: every command that computes something is a run under ``runs/``."""
