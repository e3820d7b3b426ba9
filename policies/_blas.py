"""Best-effort control of the OpenBLAS thread count (no dependency): the solver's matrix products are small,
and BLAS threads only compete with the two levels solved in parallel. A no-op where OpenBLAS is not found."""

from __future__ import annotations

import contextlib
import ctypes
import sys
from collections.abc import Iterator

_SET = ("scipy_openblas_set_num_threads64_", "openblas_set_num_threads64_", "openblas_set_num_threads")
_GET = ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_", "openblas_get_num_threads")


def _openblas_handles() -> list[tuple[ctypes._CFuncPtr, ctypes._CFuncPtr]]:
    if not sys.platform.startswith("linux"):
        return []
    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            paths = {line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line}
    except OSError:
        return []
    out = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        set_fn = next((getattr(lib, n) for n in _SET if hasattr(lib, n)), None)
        get_fn = next((getattr(lib, n) for n in _GET if hasattr(lib, n)), None)
        if set_fn is not None and get_fn is not None:
            get_fn.restype = ctypes.c_int
            out.append((set_fn, get_fn))
    return out


@contextlib.contextmanager
def blas_threads(n: int = 1) -> Iterator[None]:
    """Limit OpenBLAS to n threads inside the block, restoring the previous count after."""
    handles = _openblas_handles()
    previous = []
    for set_fn, get_fn in handles:
        try:
            previous.append((set_fn, int(get_fn())))
            set_fn(ctypes.c_int(n))
        except (OSError, ValueError):  # pragma: no cover - defensive
            continue
    try:
        yield
    finally:
        for set_fn, count in previous:
            with contextlib.suppress(OSError, ValueError):
                set_fn(ctypes.c_int(count))
