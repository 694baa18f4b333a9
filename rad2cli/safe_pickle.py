"""Restricted unpickling: plain containers and numpy arrays only.

A pickle can name any importable callable and have the loader call it (e.g.
``os.system``). ScenarioNet scenarios are pickles of dicts, lists and numpy arrays, so
the loader resolves only the few globals numpy array/scalar reconstruction needs and
refuses every other name *before* anything is imported or called.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

from rad2cli.errors import Rad2InputError

# (module, name) pairs a data pickle may reference. numpy.core was renamed numpy._core
# in numpy 2; both spellings appear in the wild.
ALLOWED_GLOBALS = frozenset(
    {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"),  # protocol-5 (out-of-band capable) arrays
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("collections", "defaultdict"),
        ("collections", "OrderedDict"),
    }
    # Plain value types: a defaultdict's default_factory (list, dict, ...) and the
    # protocol < 4 spellings of set/frozenset. Calling them cannot run foreign code.
    | {("builtins", n) for n in ("list", "dict", "set", "frozenset", "tuple", "int", "float", "complex", "str", "bool")}
)


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler whose find_class resolves only :data:`ALLOWED_GLOBALS`."""

    def __init__(self, file, *, source: object = None):
        super().__init__(file)
        self._source = source

    def find_class(self, module: str, name: str):
        if (module, name) not in ALLOWED_GLOBALS:
            raise Rad2InputError(f"pickle names a forbidden class {module}.{name}", file=self._source)
        if module.startswith("numpy.core"):
            module = "numpy._core" + module[len("numpy.core"):]  # avoid numpy 2's deprecation shim
        if module.startswith("numpy._core"):
            try:
                return super().find_class(module, name)
            except (ImportError, AttributeError):  # numpy < 2 has only numpy.core
                return super().find_class("numpy.core" + module[len("numpy._core"):], name)
        return super().find_class(module, name)

    def persistent_load(self, pid):
        raise Rad2InputError("pickle uses persistent ids, which data files never need", file=self._source)


def safe_loads(data: bytes, *, source: object = None) -> object:
    """Unpickle bytes through :class:`RestrictedUnpickler`; errors name ``source``."""
    try:
        return RestrictedUnpickler(io.BytesIO(data), source=source).load()
    except Rad2InputError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, KeyError, IndexError,
            AttributeError, ImportError, MemoryError, OverflowError) as err:
        detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise Rad2InputError(f"corrupt or truncated pickle: {detail}", file=source) from None


def safe_load(path: Path | str) -> object:
    """Unpickle a file, refusing any global outside :data:`ALLOWED_GLOBALS`."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise Rad2InputError(f"cannot read pickle: {err.strerror or err}", file=path) from None
    return safe_loads(data, source=path)
