"""JSON that never holds NaN: NaN and infinity become null; numpy values become plain JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from core.errors import InputError


def parse_json(text: str, what: str):
    """JSON text as Python values, or InputError naming `what`: not JSON, a number too long to be one (more
    than 4300 digits), or nesting too deep to be a real file."""
    try:
        return json.loads(text)
    except RecursionError:
        raise InputError(f"{what} nests too deeply to be a real file") from None
    except ValueError as exc:  # JSONDecodeError, and the integer length limit
        raise InputError(f"{what} is not valid JSON ({exc})") from None


def jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj
