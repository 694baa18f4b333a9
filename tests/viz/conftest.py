"""Fixtures for the Rerun tests: the hand-built clip and trace of ``tiny_scenes.py``; Rerun in strict mode."""

from __future__ import annotations

import os

import pytest

os.environ["RERUN_STRICT"] = "1"  # mis-logged data raises instead of warning

from tiny_scenes import BEV_SHAPE, M, STEPS, TP, small_clip, small_trace  # noqa: E402,F401


@pytest.fixture
def make_clip():
    """The :func:`small_clip` builder (tests import nothing from conftest)."""
    return small_clip


@pytest.fixture
def make_trace():
    """The :func:`small_trace` builder."""
    return small_trace
