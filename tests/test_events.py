"""The one progress/events protocol: emit, the vocabulary, and what the long stages send."""

from __future__ import annotations

import pytest

from rad2cli.events import KINDS, emit, null


class Recorder:
    """An ``on_event`` that keeps every (kind, info) and checks it against :data:`KINDS`."""

    def __init__(self):
        self.events: list[tuple[str, dict]] = []

    def __call__(self, kind, info):
        assert kind in KINDS, kind
        assert isinstance(info, dict) and set(KINDS[kind]) <= set(info), (kind, info)
        self.events.append((kind, info))

    def kinds(self) -> list[str]:
        return [k for k, _ in self.events]


def test_emit_sends_a_dict_and_none_is_silent():
    rec = Recorder()
    emit(rec, "epoch", **{"epoch": 2, "val/ade": 1.5})  # keys need not be identifiers
    emit(rec, "status", text="x")
    emit(None, "status", text="nobody listens")
    null("status", {"text": "ignored"})
    assert rec.events == [("epoch", {"epoch": 2, "val/ade": 1.5}), ("status", {"text": "x"})]
    with pytest.raises(AssertionError):
        rec("status", {"message": "wrong key"})


def test_ingest_synthetic_sends_one_stage_and_an_advance_per_clip(rad2_home):
    from rad2cli.recipes.ingest import ingest_synthetic

    rec = Recorder()
    ds, _ = ingest_synthetic("ev", 4, 0, on_event=rec)
    assert len(ds) == 4
    assert rec.events == [("stage", {"name": "generating", "total": 4, "unit": "clips"})] + [("advance", {"n": 1})] * 4


def test_sample_source_advances_by_the_clips_of_each_chunk():
    from rad2cli.data.sources.synthetic import generate
    from rad2cli.engine.samples import SampleSource

    clips = {c.clip_id: c for c in generate(5, 1)}
    rec = Recorder()
    SampleSource(lambda ids: [clips[i] for i in ids], list(clips), 10, chunk_clips=2, on_event=rec)
    assert rec.events == [("advance", {"n": 2}), ("advance", {"n": 2}), ("advance", {"n": 1})]
