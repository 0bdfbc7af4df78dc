"""Benchmarks print each figure as it is measured (one JSON line, flushed), then the whole report."""

from __future__ import annotations

import json
from typing import Any


class Report(dict):
    """``report[key] = value`` also prints ``{"key": value}`` at once, so a slow run shows progress."""

    def __setitem__(self, key: str, value: Any) -> None:
        super().__setitem__(key, value)
        print(json.dumps({key: value}, default=str), flush=True)
