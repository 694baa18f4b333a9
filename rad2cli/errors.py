"""User-facing errors: one line naming the file, the clip and the field; CLI exit code 2."""

from __future__ import annotations


class Rad2InputError(Exception):
    """Bad input from the user (file, dataset, run, argument).

    The CLI prints ``str(err)`` on one line and exits with code 2. Raise it with as
    much location as is known, e.g.
    ``Rad2InputError("missing column", file=p, clip="c1", field="x")``.
    """

    def __init__(self, message: str, *, file: object = None, clip: object = None, field: object = None):
        self.message = message
        self.file = None if file is None else str(file)
        self.clip = None if clip is None else str(clip)
        self.field = None if field is None else str(field)
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = []
        if self.file is not None:
            where.append(f"file {self.file}")
        if self.clip is not None:
            where.append(f"clip {self.clip}")
        if self.field is not None:
            where.append(f"field {self.field}")
        loc = (" (" + ", ".join(where) + ")") if where else ""
        return (self.message + loc).replace("\n", " ")
