"""Test helpers for dataset files on disk: a small dataset in ``$RAD2_HOME``, a bit flipped
in a file, the middle of a Parquet column chunk, and the CLI's one-line exit-2 error."""

from __future__ import annotations

import pyarrow.parquet as pq

from rad2cli.data.store import write_dataset


def small_dataset(clip_factory, n: int = 3, name: str = "d"):
    """``n`` straight clips ``c0``.. written as dataset ``name``, two clips per row group."""
    return write_dataset(name, [clip_factory(f"c{i}") for i in range(n)], source="test", chunk_clips=2)


def one_line_exit_2(res) -> str:
    """The CLI result's single stderr line, after asserting exit code 2 and ``error:``."""
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:"), (res.exit_code, res.output)
    return lines[0]


def flip_bit(path, offset: int, bit: int = 3) -> None:
    b = bytearray(path.read_bytes())
    b[offset] ^= 1 << bit
    path.write_bytes(bytes(b))


def chunk_middle(path, column: str, row_group: int = 0) -> int:
    """A byte offset in the middle of a column chunk's pages (past the page header)."""
    cc = pq.ParquetFile(path).metadata.row_group(row_group)
    col = next(cc.column(i) for i in range(cc.num_columns) if cc.column(i).path_in_schema == column)
    start = col.dictionary_page_offset or col.data_page_offset
    return start + col.total_compressed_size // 2 + 8
