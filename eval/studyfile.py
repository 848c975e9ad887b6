"""Studies described in TOML files: a grid of simulation settings, the methods and their parameters, the seeds.

A study file (read with :mod:`tomllib`)::

    [study]
    name = "fig7"                      # names the results store NAME.parquet
    description = "..."                # optional
    seeds = 100                        # runs 0..99 per grid point; or a list [0, 5, 9]
    methods = ["filter", "oracle"]     # registry names and/or "oracle"; default: every estimator + oracle
    drop_methods = ["none"]            # optional: left out of the methods

    [sim]                              # simulate() arguments shared by every run
    disturbance = "recorded"           # "none" stands for None (TOML has no null)
    duration = 22.0

    [[grid]]                           # one block per sub-grid; the study is their union, in order
    es_deg = [0, 1, 2, 3]              # a list: one value per run group (cartesian product of all lists)
    tags = { kind = "es" }             # labels copied into every row (report cells)

    [[grid]]
    ej_deg = [0, 1, 2, 3]
    tags = { kind = "ej" }

    [params.filter]                    # keyword parameters of an estimator
    tau = 0.05

    [variants.filter_slow]             # an estimator with other parameters, under its own name
    method = "filter"                  # (list it in [study] methods)
    tau = 0.5

Grid keys are :func:`sim.simulate` arguments (``scenario``, ``disturbance``,
``es_deg``, ``ej_deg``, ``orientation``, ``rate``, ``duration``, ``warmup``);
``tags`` values may be lists too. Without ``[[grid]]`` the study is ``[sim]``
over the seeds. Run order: grid block, then grid point, then seed.
"""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from imujoint import InputError
from imujoint.checks import is_integer

from .study import ORACLE, RunSpec

__all__ = ["Study", "load_study", "parse_study", "builtin_studies", "builtin_study", "SIM_KEYS"]

#: Arguments of :func:`sim.simulate` a study file may set (the parameter objects are not expressible in TOML).
SIM_KEYS = ("scenario", "disturbance", "es_deg", "ej_deg", "orientation", "rate", "duration", "warmup")
_NULLABLE = ("disturbance", "orientation")
_FLOATS = ("es_deg", "ej_deg", "rate", "duration", "warmup")
_SECTIONS = ("study", "sim", "grid", "params", "variants")
_STUDY_KEYS = ("name", "description", "seeds", "methods", "drop_methods")


@dataclass(frozen=True, kw_only=True)
class Study:
    """A parsed study: its name, description, runs and where it came from.

    Attributes
    ----------
    name : str
        Names the results store (``OUT/NAME.parquet``).
    specs : tuple of RunSpec
        Every run, in study order.
    description : str
    source : str
        The file it was read from (or ``"<string>"``).
    """

    name: str
    specs: tuple[RunSpec, ...]
    description: str = ""
    source: str = "<string>"
    doc: dict[str, Any] = field(default_factory=dict, repr=False)


def _err(where: str, msg: str) -> InputError:
    return InputError(f"{where}: {msg}")


def _sim_value(where: str, key: str, v: Any) -> Any:
    if key in _NULLABLE and v == "none":
        return None
    if key in _FLOATS:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise _err(where, f"expected {key} as a number, got {v!r}")
        if key in ("duration", "warmup") and not (v > 0 if key == "duration" else v >= 0):
            raise _err(where, f"expected {key} {'> 0' if key == 'duration' else '>= 0'} s, got {v!r}")
        return float(v)
    return v


def _seeds(where: str, v: Any) -> list[int]:
    if is_integer(v) and v >= 1:
        return list(range(int(v)))
    if isinstance(v, list) and v and all(is_integer(s) and s >= 0 for s in v):
        if len(set(v)) != len(v):
            raise _err(where, f"expected distinct seeds, got {v}")
        return [int(s) for s in v]
    raise _err(where, f"expected seeds as an integer >= 1 (seeds 0..n-1) or a list of integers >= 0, got {v!r}")


def _check_keys(where: str, got: dict[str, Any], valid: Sequence[str]) -> None:
    bad = [k for k in got if k not in valid]
    if bad:
        raise _err(where, f'unknown key "{bad[0]}" (valid: {", ".join(valid)})')


def parse_study(doc: dict[str, Any], *, source: str = "<string>", seeds: int | None = None,
                methods: Sequence[str] | None = None, overrides: dict[str, Any] | None = None) -> Study:
    """A :class:`Study` from a parsed TOML document; every error names the file and the key.

    ``seeds`` (runs 0..seeds-1), ``methods`` and ``overrides`` (``{sim key: value or list}``)
    replace what the file says; an override replaces its key wherever the file sets it
    (``[sim]`` or a grid block) and joins ``[sim]`` if the file sets it nowhere.
    """
    from estimators.registry import METHODS

    _check_keys(source, doc, _SECTIONS)
    head = doc.get("study", {})
    if not isinstance(head, dict):
        raise _err(source, "expected a [study] table")
    _check_keys(f"{source} [study]", head, _STUDY_KEYS)
    name = head.get("name", Path(source).stem)
    if not isinstance(name, str) or not name or any(c in name for c in "/\\") or name.startswith("."):
        raise _err(f"{source} [study] name", f"expected a plain file name, got {name!r}")
    seed_list = _seeds(f"{source} [study] seeds", head.get("seeds", 1) if seeds is None else seeds)
    if methods is None:
        from .reproduce import default_methods

        meth = tuple(head["methods"]) if "methods" in head else default_methods()
    else:
        meth = tuple(methods)
    variants: dict[str, str] = {}
    vparams: dict[str, dict[str, Any]] = {}
    for label, v in doc.get("variants", {}).items():
        where = f"{source} [variants.{label}]"
        if not isinstance(v, dict) or v.get("method") not in METHODS:
            got = v.get("method") if isinstance(v, dict) else v
            raise _err(where, f'expected method = one of {", ".join(METHODS)}, got {got!r}')
        if label in METHODS or label == ORACLE:
            raise _err(where, f'expected a new name, got the estimator name "{label}"')
        variants[label] = v["method"]
        vparams[label] = {k: x for k, x in v.items() if k != "method"}
    valid = (*METHODS, ORACLE, *variants)
    drop = head.get("drop_methods", [])
    bad = [m for m in (*meth, *drop) if not isinstance(m, str) or m not in valid]
    if bad:
        raise _err(f"{source} [study] methods", f'invalid method "{bad[0]}" (valid: {", ".join(valid)})')
    meth = tuple(m for m in meth if m not in drop)
    if not meth:
        raise _err(f"{source} [study] methods", f"expected at least one method other than {', '.join(drop)}")
    params = doc.get("params", {})
    _check_keys(f"{source} [params]", params, (*METHODS, ORACLE))
    for m, p in params.items():
        if not isinstance(p, dict):
            raise _err(f"{source} [params.{m}]", f"expected a table of parameters, got {p!r}")
    params = {m: p for m, p in {**params, **vparams}.items() if m in meth}
    variants = {k: v for k, v in variants.items() if k in meth}
    for m, p in params.items():  # construct once now, so a bad parameter fails before any run
        if m != ORACLE:
            try:
                METHODS[variants.get(m, m)](**p)
            except (TypeError, ValueError) as e:
                sect = f"variants.{m}" if m in variants else f"params.{m}"
                raise _err(f"{source} [{sect}]", str(e)) from e
    over = dict(overrides or {})
    _check_keys(f"{source} overrides", over, SIM_KEYS)
    base = dict(doc.get("sim", {}))
    _check_keys(f"{source} [sim]", base, SIM_KEYS)
    if "seed" in base:
        raise _err(f"{source} [sim]", "seeds are given by [study] seeds")
    grids = doc.get("grid", [{}])
    if not isinstance(grids, list) or not all(isinstance(g, dict) for g in grids):
        raise _err(source, "expected [[grid]] blocks (an array of tables)")
    specs: list[RunSpec] = []
    for gi, g in enumerate(grids or [{}]):
        where = f"{source} [[grid]] {gi + 1}"
        _check_keys(where, g, (*SIM_KEYS, "tags"))
        tags = dict(g.get("tags", {}))
        block = {**base, **{k: v for k, v in g.items() if k != "tags"}}
        for k, v in over.items():  # an override replaces the key where the file sets it, else joins [sim]
            if k in block or not any(k in gg for gg in grids):
                block[k] = v
        axes: list[tuple[str, str, list[Any]]] = []  # (kind, key, values)
        for k, v in block.items():
            vals = v if isinstance(v, list) else [v]
            if not vals:
                raise _err(f"{where} {k}", "expected at least one value, got []")
            axes.append(("sim", k, [_sim_value(f"{where} {k}", k, x) for x in vals]))
        for k, v in tags.items():
            axes.append(("tag", k, v if isinstance(v, list) else [v]))
        for combo in itertools.product(*(a[2] for a in axes)):
            simkw = {a[1]: x for a, x in zip(axes, combo) if a[0] == "sim"}
            tagkw = {a[1]: x for a, x in zip(axes, combo) if a[0] == "tag"}
            for s in seed_list:
                specs.append(RunSpec(sim={**simkw, "seed": s}, methods=meth, params=params, tags=tagkw,
                                     variants=variants))
    _check_sim(source, specs)
    return Study(name=name, specs=tuple(specs), description=str(head.get("description", "")), source=source,
                 doc=doc)


def _check_sim(source: str, specs: Sequence[RunSpec]) -> None:
    """Every distinct set of simulate arguments checked by :func:`sim.simulate` itself, on 0.05 s without warm-up."""
    import sim

    seen = set()
    for sp in specs:
        kw = {k: v for k, v in sp.sim.items() if k not in ("seed", "duration", "warmup")}
        sig = repr(sorted(kw.items()))
        if sig in seen:
            continue
        seen.add(sig)
        try:
            sim.simulate(**kw, seed=sp.sim["seed"], duration=0.05, warmup=0.0)
        except (TypeError, ValueError) as e:
            raise _err(source, f"run {dict(sp.sim)}: {e}") from e


def load_study(path: str | Path, **kw: Any) -> Study:
    """Read a study file (TOML); keyword arguments as :func:`parse_study`."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no such study file") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{p}: not valid TOML ({e})") from e
    return parse_study(doc, source=str(p), **kw)


def builtin_studies() -> dict[str, Path]:
    """The study files shipped with the package (``eval/studies/*.toml``), by name."""
    d = resources.files("eval") / "studies"
    return {Path(str(f)).stem: Path(str(f)) for f in d.iterdir() if str(f).endswith(".toml")}


def builtin_study(name: str, **kw: Any) -> Study:
    """A shipped study by name (``table1``, ``fig7``, ``knee``); keyword arguments as :func:`parse_study`."""
    known = builtin_studies()
    if name not in known:
        raise InputError(f'unknown study "{name}" (valid: {", ".join(sorted(known))})')
    return load_study(known[name], **kw)
