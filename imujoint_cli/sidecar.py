"""The JSON sidecar ``OUT.json`` beside an output file: what a run chose, merged key by key, written atomically."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["sidecar_path", "merge_sidecar"]


def sidecar_path(output: str | Path) -> Path:
    """``OUT.json`` for the output ``OUT.csv`` (same folder, same stem)."""
    return Path(output).with_suffix(".json")


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return _plain(v.item())
    if isinstance(v, float) and not np.isfinite(v):
        return None  # JSON has no NaN / inf
    return v


def merge_sidecar(path: str | Path, updates: dict[str, Any]) -> Path:
    """Merge ``updates`` (top-level keys) into the JSON document at ``path`` and write it atomically.

    Keys already in the document and not in ``updates`` are kept; a document that is not
    a JSON object is replaced. Arrays become lists, NaN becomes null. The document is
    written to a temporary file in the same folder and moved over ``path`` (never half
    written).
    """
    p = Path(path)
    doc: dict[str, Any] = {}
    if p.exists():
        try:
            old = json.loads(p.read_text())
            doc = old if isinstance(old, dict) else {}
        except ValueError:
            doc = {}
    doc.update(_plain(updates))
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(doc, fh, indent=2, sort_keys=True)
            fh.write("\n")
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p
