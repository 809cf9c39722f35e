"""JSON without NaN or infinity: every float that leaves the server goes through here.

JSON has no NaN or infinity; Python's json module writes them anyway (as bare `NaN`), which breaks
`JSON.parse` in the browser. Non-finite values become null on purpose, at the model boundary, so
the schema says `number | null` and a client knows to expect it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Any

import numpy as np
from pydantic import BeforeValidator, Field

from agent.command import MAX_COMMAND_VALUE


def finite_or_none(value: Any) -> float | None:
    """`value` as a float, or None if it is NaN, infinite or missing."""
    if value is None:
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def finite_list(values: Sequence[float] | np.ndarray) -> list[float | None]:
    """A vector as a list of floats with non-finite entries as None."""
    return [finite_or_none(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def finite_vectors(*arrays: Sequence[float] | np.ndarray) -> list[list[float | None]]:
    """Several vectors as lists (non-finite entries None) in one numpy pass, at a fraction of
    `finite_list`'s cost per vector (the reference `Step` a test holds the streamed JSON to)."""
    flat = np.concatenate([np.asarray(a, dtype=np.float64).ravel() for a in arrays])
    values: list[float | None] = flat.tolist()
    if not np.isfinite(flat).all():
        values = [v if v is not None and math.isfinite(v) else None for v in values]
    vectors, start = [], 0
    for array in arrays:
        size = int(np.size(array))
        vectors.append(values[start : start + size])
        start += size
    return vectors


def finite_json(value: Any) -> Any:
    """A JSON-like structure with every non-finite float replaced by None (dict keys kept)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(key): finite_json(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(item) for item in value]
    return value


JsonFloat = Annotated[float | None, BeforeValidator(finite_or_none)]
"""An outgoing float: NaN and infinities are stored (and so serialised) as null."""

MAX_SEED = 2**31 - 1
"""Largest seed a client may pass (numpy and Gymnasium take 32-bit seeds)."""
MAX_OBJECTIVES = 64
"""Most desired-return entries a request may carry (every environment here has far fewer)."""

CommandValue = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COMMAND_VALUE, le=MAX_COMMAND_VALUE)]
"""An incoming desired-return entry: finite and small enough to stay finite in float32."""


def _no_bool(value: Any) -> Any:
    if isinstance(value, bool):
        raise ValueError("expected a number, not a boolean")
    return value


Horizon = Annotated[
    int, Field(ge=1, description="desired horizon: a positive integer number of steps"), BeforeValidator(_no_bool)
]
"""An incoming desired horizon (6 and 6.0 are accepted, 6.5 and true are not)."""
