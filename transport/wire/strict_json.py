"""JSON as RFC 8259 has it, for every payload and file asv-slam writes: no NaN or Infinity,
which Python's json writes by default and JavaScript's, Go's and Rust's parsers refuse.

`dumps` is the one writer. A non-finite number that reaches it anyway is a bug upstream (a
field with no value yet should be null): it is written as null, and logged as an error with
where it was, rather than sent as something a client cannot parse or taking the daemon down.
"""

from __future__ import annotations

import json
import logging
import math
from typing import Any

log = logging.getLogger(__name__)


def dumps(value: Any, **options) -> str:
    try:
        return json.dumps(value, allow_nan=False, **options)
    except ValueError:
        places: list[str] = []
        cleaned = _finite(value, "$", places)
        log.error("non-finite numbers written as null at %s", ", ".join(places[:10]))
        return json.dumps(cleaned, allow_nan=False, **options)


def loads(text: str | bytes) -> Any:
    """A strict reader: NaN, Infinity and -Infinity are errors, as in JSON.parse."""

    def refuse(constant: str):
        raise ValueError(f"{constant} is not JSON")

    return json.loads(text, parse_constant=refuse)


def _finite(value: Any, path: str, places: list[str]) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        places.append(path)
        return None
    if isinstance(value, dict):
        return {k: _finite(v, f"{path}.{k}", places) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v, f"{path}[{i}]", places) for i, v in enumerate(value)]
    return value
