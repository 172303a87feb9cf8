"""Batched arithmetic shared by the core: products per run, and rows of batched dataclasses.

Every quantity of the closed loop is an array over the runs of a batch (a
single run is a batch of one). Two rules keep a run's numbers independent
of the batch it is in, bit for bit:

- products are :func:`rowdot` (``einsum``'s own loops): a BLAS product
  (``@``) may round a row differently with the number of rows (measured
  here: it does);
- nothing mixes rows: every operation is elementwise or per row.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

T = TypeVar("T")


def rowdot(A: FloatArray, X: FloatArray) -> FloatArray:
    """``X @ A.T``: row ``b`` of the result is ``A x_b``, and depends on row ``b`` of ``X`` alone."""
    out: FloatArray = np.einsum("bk,mk->bm", X, A)
    return out


def take(obj: T, rows: IntArray) -> T:
    """The batched dataclass ``obj`` restricted to ``rows`` (every array field indexed; other fields kept)."""
    values = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}  # type: ignore[arg-type]
    return type(obj)(**{k: (v[rows] if isinstance(v, np.ndarray) else v) for k, v in values.items()})


def put(dst: Any, rows: IntArray, src: Any) -> None:
    """Write the batched dataclass ``src`` into rows ``rows`` of ``dst`` (same type; array fields only)."""
    for f in dataclasses.fields(dst):
        value = getattr(dst, f.name)
        if isinstance(value, np.ndarray):
            value[rows] = getattr(src, f.name)


def concat(parts: list[T]) -> T:
    """Batched dataclasses of one type stacked along the runs (non-array fields from the first)."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    out: dict[str, Any] = {}
    for f in dataclasses.fields(first):  # type: ignore[arg-type]
        v = getattr(first, f.name)
        out[f.name] = np.concatenate([getattr(p, f.name) for p in parts]) if isinstance(v, np.ndarray) else v
    return type(first)(**out)
