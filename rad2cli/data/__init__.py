"""Clip datasets: schema, in-memory clips, the versioned Parquet store and log sources."""
