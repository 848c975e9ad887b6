"""The results store of a study: a Parquet dataset, one part per finished run, resumable by run key.

Layout: a folder ``NAME.parquet/`` holding ``part-<key>.parquet`` files, one per
run, each with one row per (run, method). A part is written under a temporary
name and renamed into place (atomic on POSIX), so an interruption leaves either a
whole part or none; a run is done when its part is there and reads back. The key
of a run hashes its parameters (:class:`~eval.study.RunSpec`) and the identity
of the code (:func:`code_identity`), so results of older code are never reused.

Schema (one row per run and method; documented in ``docs/guide.md``):

=================  =============  ==========================================================
column             type           meaning
=================  =============  ==========================================================
``key``            string         run key (hex), the part's name
``code``           string         code identity the run was computed with
``study``          string         study name
``run_index``      int64          position of the run in the study (rows are sorted by it)
``method_index``   int64          position of the method in the run's method list
``method``         string         estimator name or ``oracle``
``<tag>``          any            the run's tags (cell labels), one column each
``sim_<arg>``      any            the :func:`sim.simulate` arguments, one column each
``estimator``      string         the registry name behind ``method`` (differs for a study's variants)
``params_json``    string         the method's keyword parameters as JSON
``rmse``           float64, deg   joint-angle RMSE over the run
``rmse_near``      float64, deg   ... over samples with the axis < 10 deg from vertical
``rmse_other``     float64, deg   ... over the other samples
``near_fraction``  float64        fraction of samples near vertical
``delta_rmse``     float64, deg   heading-offset RMSE
``incl_sse``       list<double>   sum of squared joint-angle errors (deg^2) per inclination bin
``incl_n``         list<int64>    samples per inclination bin (bins: ``INCLINATION_BINS_DEG``)
``method_s``       float64, s     wall time of this method's ``run`` in the worker
``run_s``          float64, s     wall time of the whole run (simulation + every method) in the worker
=================  =============  ==========================================================
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from imujoint import InputError
from imujoint.io import atomic_write as io_atomic_write

__all__ = ["ResultStore", "StoreProblem", "code_identity", "run_key", "atomic_write", "CODE_PACKAGES", "PART_PREFIX",
           "CORRUPT_PREFIX", "MANIFEST"]

#: Source folders whose files define the numbers of a run (hashed into :func:`code_identity`).
CODE_PACKAGES = ("imujoint", "sim", "factors", "estimators")
#: Files of ``eval`` that define how a run is scored.
CODE_EVAL_FILES = ("eval/study.py", "eval/metrics.py")
PART_PREFIX = "part-"
_TMP_PREFIX = ".tmp-"
#: Prefix of a part set aside as unusable (its run is done again).
CORRUPT_PREFIX = "_corrupt-"
#: The study's manifest in the dataset folder: name, source text, code identity and run keys in study order.
MANIFEST = "_study.json"


def atomic_write(path: Path, write: Any) -> Path:
    """Write ``path`` through ``write(fh)`` (binary) whole or not at all (:func:`imujoint.io.atomic_write`).

    A reader sees the old file or the whole new one, never a part; an interruption leaves at most a
    ``.tmp-*`` file (reported and removed by :meth:`ResultStore.scan`).
    """
    with io_atomic_write(path, "wb", tmp_prefix=_TMP_PREFIX) as fh:
        write(fh)
    return Path(path)


@lru_cache(maxsize=1)
def code_identity() -> str:
    """Package version plus a SHA-256 of the simulation, estimator and scoring sources (and the sim data files).

    Returns ``"<version>+<first 16 hex digits>"``. Compiled caches (``__pycache__``,
    numba's ``.nbi``/``.nbc``) are left out: they follow from the sources.
    """
    from importlib.metadata import PackageNotFoundError, version

    import estimators

    try:
        ver = version("imujoint")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree that is not installed
        ver = "0+unknown"
    root = Path(estimators.__file__).resolve().parents[1]
    h = hashlib.sha256()
    files = [p for pkg in CODE_PACKAGES for p in (root / pkg).rglob("*")
             if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".nbi", ".nbc")]
    files += [root / f for f in CODE_EVAL_FILES]
    for p in sorted(files, key=lambda q: q.relative_to(root).as_posix()):
        h.update(p.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return f"{ver}+{h.hexdigest()[:16]}"


def _plain(v: Any) -> Any:
    """JSON-stable form of a parameter value (tuples as lists, floats as written)."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


def run_key(spec: Any, code: str | None = None) -> str:
    """Hex key (32 digits) of a :class:`~eval.study.RunSpec` under the code identity ``code`` (default: this code)."""
    doc = {"sim": _plain(spec.sim), "methods": list(spec.methods), "params": _plain(spec.params),
           "tags": _plain(spec.tags), "code": code_identity() if code is None else code}
    if spec.variants:
        doc["variants"] = _plain(spec.variants)
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()[:32]


@dataclass(frozen=True)
class StoreProblem:
    """A part that could not be used: its file name and why."""

    name: str
    reason: str

    def __str__(self) -> str:
        return f"{self.name}: {self.reason}"


@dataclass
class ResultStore:
    """A study's Parquet dataset at ``path`` (a folder, created on first write).

    Parameters
    ----------
    path : str or Path
        The dataset folder, conventionally ``OUT/NAME.parquet``.
    """

    path: Path
    problems: list[StoreProblem] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.path.exists() and not self.path.is_dir():
            raise InputError(f"results store: expected a folder, got the file {self.path}")

    def part_path(self, key: str) -> Path:
        return self.path / f"{PART_PREFIX}{key}.parquet"

    def write(self, key: str, rows: Sequence[dict[str, Any]]) -> Path:
        """Write the rows of one finished run as its part, atomically (temporary file, fsync, rename)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.path.mkdir(parents=True, exist_ok=True)
        table = pa.Table.from_pylist([dict(r) for r in rows])
        return atomic_write(self.part_path(key), lambda fh: pq.write_table(table, fh))

    def write_manifest(self, manifest: dict[str, Any]) -> Path:
        """Store the study's manifest (JSON) atomically."""
        self.path.mkdir(parents=True, exist_ok=True)
        data = json.dumps(manifest, indent=1).encode()
        return atomic_write(self.path / MANIFEST, lambda fh: fh.write(data))

    def manifest(self) -> dict[str, Any] | None:
        """The stored manifest, or None if there is none; ValueError naming the file if it does not parse."""
        p = self.path / MANIFEST
        if not p.exists():
            return None
        try:
            m = json.loads(p.read_text())
        except ValueError as e:
            raise InputError(f"{p}: expected the study manifest as JSON ({e})") from e
        if not isinstance(m, dict) or not isinstance(m.get("keys"), list):
            raise InputError(f"{p}: expected a JSON object with a list 'keys'")
        return m

    def _parts(self) -> list[Path]:
        if not self.path.is_dir():
            return []
        return sorted(self.path.glob(f"{PART_PREFIX}*.parquet"))

    def scan(self, *, quarantine: bool = False) -> tuple[dict[str, Any], list[StoreProblem]]:
        """Read every part: ``({key: pyarrow.Table}, problems)``.

        A part that does not read back whole (truncated, not Parquet, no ``key``
        column, or rows of another key) is a problem, named; leftovers of an
        interrupted write (``.tmp-*``) are problems too. ``quarantine``: rename each
        bad part to ``_corrupt-part-*.parquet`` and remove the leftovers, so that its run is done again.
        """
        import pyarrow.parquet as pq

        good: dict[str, Any] = {}
        problems: list[StoreProblem] = []
        if not self.path.is_dir():
            return good, problems
        for tmp in sorted(self.path.glob(f"{_TMP_PREFIX}*")):
            problems.append(StoreProblem(tmp.name, "partial write of an interrupted run (not used)"))
            if quarantine:
                tmp.unlink(missing_ok=True)
        for p in self._parts():
            key = p.name[len(PART_PREFIX):-len(".parquet")]
            try:
                t = pq.read_table(p)
                keys = set(t.column("key").to_pylist()) if "key" in t.column_names else None
            except Exception as e:  # pyarrow raises several types for damaged files
                problems.append(StoreProblem(p.name, f"unreadable Parquet ({type(e).__name__}: {e})"))
            else:
                if keys != {key}:
                    problems.append(StoreProblem(p.name, f"expected rows of key {key}, got keys {sorted(keys or [])}"))
                else:
                    good[key] = t
                    continue
            if quarantine:  # the "_" prefix keeps it out of the part glob and of pyarrow's dataset discovery
                os.replace(p, p.with_name(f"{CORRUPT_PREFIX}{p.name}"))
        return good, problems

    def keys(self) -> set[str]:
        """Keys of the runs whose parts read back whole."""
        return set(self.scan()[0])

    def table(self, keys: Iterable[str] | None = None) -> Any:
        """Every row as one ``pyarrow.Table`` (columns missing from a part are null there), sorted as :meth:`rows`.

        ``table().to_pandas()`` gives a DataFrame where pandas is installed.
        """
        import pyarrow as pa

        rows = self.rows(keys)
        return pa.Table.from_pylist(rows) if rows else pa.table({})

    def rows(self, keys: Iterable[str] | None = None) -> list[dict[str, Any]]:
        """Every row (dicts), sorted by ``run_index`` then ``method_index``; problems in ``self.problems``.

        ``keys``: only the runs with these keys.
        """
        parts, self.problems = self.scan()
        want = None if keys is None else set(keys)
        out = [r for k, t in parts.items() if want is None or k in want for r in t.to_pylist()]
        out.sort(key=lambda r: (r.get("run_index", 0), r.get("method_index", 0)))
        return out
