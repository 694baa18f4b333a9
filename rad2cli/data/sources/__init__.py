"""Log sources. Each module exposes ``read(path, **params) -> Iterator[Clip]`` (real logs)
or ``generate(...)`` (synthetic); all return :class:`rad2cli.data.clip.Clip`."""
