"""What commands print: data on stdout (one JSON document with ``--json``), never logs."""

from __future__ import annotations

import json
import sys
from typing import Any

import yaml


def emit(data: Any, as_json: bool, text: str | None = None) -> None:
    """Print a result: JSON on request, else ``text`` (or YAML of the data)."""
    if as_json:
        sys.stdout.write(json.dumps(data, indent=2, sort_keys=False) + "\n")
    else:
        sys.stdout.write(text if text is not None else yaml.safe_dump(data, sort_keys=False))
        if text is not None and not text.endswith("\n"):
            sys.stdout.write("\n")
    sys.stdout.flush()
