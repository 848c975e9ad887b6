"""The JSON sidecar of a command-line output: ``OUT.json`` beside ``OUT.csv``, holding what the run chose.

Each part of a run merges its keys into the one document (:func:`update_sidecar`); every write goes to a
temporary file in the same folder, then replaces the sidecar by a rename, so a reader never sees half a document.
Arrays become lists, numpy scalars numbers, and NaN/inf ``null`` (JSON has neither).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from imujoint.io import atomic_write_text

__all__ = ["sidecar_path", "update_sidecar", "clear_sidecar"]


def sidecar_path(output: str | Path) -> Path:
    """``OUT.json`` for the output ``OUT.csv`` (the output's suffix replaced, or ``.json`` appended; an output
    that is itself ``.json`` gets ``OUT.json.json``, never itself)."""
    p = Path(output)
    side = p.with_suffix(".json")
    return side if side != p else p.with_name(p.name + ".json")


def _plain(x: Any) -> Any:
    """``x`` with numpy arrays/scalars, paths and non-finite floats made JSON values; TypeError for the rest."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        return _plain(x.item())
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if x is None or isinstance(x, bool | int | str):
        return x
    raise TypeError(f"sidecar: expected JSON-serialisable values, got {type(x).__name__} {x!r}")


def update_sidecar(output: str | Path, entries: Mapping[str, Any]) -> Path:
    """Merge ``entries`` (top-level keys) into the sidecar of ``output`` and write it atomically; its path.

    Keys already in the document and not in ``entries`` are kept; a sidecar that is not a JSON object raises
    ``ValueError`` naming the file.
    """
    path = sidecar_path(output)
    new = _plain(entries)  # before touching the file: an unserialisable value leaves it as it was
    doc: dict[str, Any] = {}
    if path.exists():
        try:
            doc = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: expected a JSON sidecar, got unreadable JSON ({e})") from None
        if not isinstance(doc, dict):
            raise ValueError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    doc.update(new)
    atomic_write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return path


def clear_sidecar(output: str | Path) -> None:
    """Remove the sidecar of ``output`` left by an earlier run, so that the new run's document holds its own
    choices only."""
    sidecar_path(output).unlink(missing_ok=True)
