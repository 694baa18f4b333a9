"""Parquet with page checksums (``data/parquet_io``): files written carry a CRC per page, reads
verify it, a flipped bit inside a page is refused as a one-line error naming the file, files
without checksums still read, and damage that is not a checksum is "corrupt"."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dataset_files import chunk_middle, flip_bit

from rad2cli.data.parquet_io import open_parquet, parquet_error, read_table, write_table
from rad2cli.errors import Rad2InputError


def test_pyarrow_refuses_a_bit_flipped_inside_a_data_page(tmp_path):
    """Uncompressed PLAIN doubles: without verification the flip reads back as a changed
    value (silently); with it, pyarrow refuses the page. Older files without CRCs open."""
    t = pa.table({"x": np.arange(4096, dtype=np.float64)})
    p, old = tmp_path / "a.parquet", tmp_path / "old.parquet"
    write_table(t, p, compression="none", use_dictionary=False)
    pq.write_table(t, old, compression="none", use_dictionary=False)
    assert read_table(old).equals(t)  # no checksums: still opens with verification on
    flip_bit(p, chunk_middle(p, "x"))
    silent = pq.read_table(p)  # what readers saw before
    assert not silent.equals(t) and (silent["x"].to_numpy() != t["x"].to_numpy()).sum() == 1
    with pytest.raises(OSError, match="CRC"):
        pq.read_table(p, page_checksum_verification=True)
    with pytest.raises(Rad2InputError, match=r"page checksum mismatch .*a\.parquet"):
        read_table(p)
    flip_bit(old, chunk_middle(old, "x"))  # the same flip in a file without checksums: nothing to verify
    assert not read_table(old).equals(t)


def test_truncated_and_missing_files(tmp_path):
    p = tmp_path / "t.parquet"
    write_table(pa.table({"x": np.arange(100.0)}), p)
    assert open_parquet(p).metadata.num_rows == 100 and read_table(p, columns=["x"]).num_rows == 100
    p.write_bytes(p.read_bytes()[:40])
    with pytest.raises(Rad2InputError, match=r"^corrupt tracks table: ") as e:
        open_parquet(p, "tracks table")
    assert e.value.file == str(p) and "\n" not in str(e.value)
    with pytest.raises(Rad2InputError, match="corrupt Parquet"):
        read_table(p)
    with pytest.raises(FileNotFoundError):  # the callers name what is missing
        read_table(tmp_path / "none.parquet")


def test_parquet_error_tells_checksums_from_other_damage():
    crc = parquet_error(OSError("Could not read page: CRC checksum verification failed\nmore"), "f.parquet")
    assert crc.field == "page_checksum" and "page checksum mismatch" in crc.message and "more" not in crc.message
    other = parquet_error(ValueError(""), "f.parquet", "map table")
    assert other.message == "corrupt map table: ValueError" and other.field is None

