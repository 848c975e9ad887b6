"""Studies of many simulation runs: one run = simulate, estimate with every method, score.

A run is described by a plain, picklable :class:`RunSpec`; :func:`run_one` turns it
into a flat dict of metrics, so runs can go to a process pool (:func:`run_study`)
and results can be stored row by row.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimators.graph.threads import ENV as KERNEL_THREADS
from estimators.registry import make
from imujoint import Estimate, Recording
from imujoint.angles import correct, joint_angle

from .metrics import binned_sse_deg, rmse_deg, split_rmse_deg

__all__ = ["RunSpec", "oracle", "score", "run_one", "run_study", "summarize", "ORACLE", "BASELINES"]

#: Name of the pseudo-method that corrects with the true heading offset (the floor of any heading correction).
ORACLE = "oracle"


@dataclass(frozen=True, kw_only=True)
class RunSpec:
    """One simulation run and the methods to score on it.

    Attributes
    ----------
    sim : dict
        Keyword arguments of :func:`sim.simulate` (scenario, disturbance, es_deg, ej_deg, seed, orientation ...);
        ``orientation="auto"``: each method with the orientation stage ``--orientation auto`` gives it
        (:func:`run_one`).
    methods : tuple of str
        Estimator names (see ``estimators.registry.METHODS``) and/or ``"oracle"``.
    params : dict
        Per-method keyword parameters, ``{name: {param: value}}``.
    tags : dict
        Labels copied into every result row (cell name, ...).
    variants : dict
        Method labels that stand for a registry estimator with other parameters,
        ``{label: registry name}`` (e.g. ``{"filter_slow": "filter"}`` with
        ``params={"filter_slow": {"tau": 0.5}}``); the label is the row's ``method``.
    """

    sim: dict[str, Any]
    methods: tuple[str, ...] = ("none", "filter", ORACLE)
    params: dict[str, dict[str, Any]] = field(default_factory=dict)
    tags: dict[str, Any] = field(default_factory=dict)
    variants: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from estimators.registry import METHODS

        if isinstance(self.methods, str) or not all(isinstance(m, str) for m in self.methods):
            raise ValueError(f"RunSpec.methods: expected a sequence of method names, got {self.methods!r}")
        object.__setattr__(self, "methods", tuple(self.methods))
        if not self.methods:
            raise ValueError("RunSpec.methods: expected at least one method, got none")
        bad_v = [k for k, v in self.variants.items() if k in (*METHODS, ORACLE) or v not in METHODS]
        if bad_v:
            raise ValueError(f'RunSpec.variants: expected new labels of registry estimators ({", ".join(METHODS)}), '
                             f'got "{bad_v[0]}" -> "{self.variants[bad_v[0]]}"')
        valid = (*METHODS, ORACLE, *self.variants)
        bad = [m for m in self.methods if m not in valid]
        if bad:
            raise ValueError(f'RunSpec.methods: invalid method "{bad[0]}" (valid: {", ".join(valid)})')
        extra = [k for k in self.params if k not in self.methods]
        if extra:
            raise ValueError(f"RunSpec.params: expected parameters of the methods {list(self.methods)}, "
                             f"got parameters for {extra}")
        if not isinstance(self.sim, dict):
            raise ValueError(f"RunSpec.sim: expected a dict of sim.simulate arguments, got {type(self.sim).__name__}")


def oracle(rec: Recording) -> Estimate:
    """Correction with the true heading offset ``truth.delta``: the floor of heading correction on this data."""
    if rec.truth is None or rec.truth.delta is None:
        raise ValueError("oracle: the recording has no truth.delta")
    rec.require("quat1", "quat2", "axis1", "axis2", who="oracle")
    d = rec.truth.delta
    return Estimate(t=rec.t, angle=joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, d), delta=np.array(d),
                    quat1=np.array(rec.quat1), quat2=correct(rec.quat2, d), info={"method": ORACLE})


def score(rec: Recording, est: Estimate) -> dict[str, Any]:
    """Joint-angle RMSE (deg) overall / near vertical / other, heading-offset RMSE (deg), inclination bins.

    ``incl_sse``/``incl_n``: squared joint-angle errors (deg^2) summed and samples
    counted per bin of :data:`eval.metrics.INCLINATION_BINS_DEG` (lists; pooled over runs by a report).
    """
    truth = rec.truth
    if truth is None or truth.angle is None:
        raise ValueError("score: the recording has no truth.angle")
    out: dict[str, float] = {}
    if truth.axis_inclination is not None:
        s = split_rmse_deg(est.angle, truth.angle, truth.axis_inclination)
        out.update(rmse=s["all"], rmse_near=s["near_vertical"], rmse_other=s["other"],
                   near_fraction=s["near_fraction"])
        sse, n = binned_sse_deg(np.asarray(est.angle) - truth.angle, truth.axis_inclination)
        out.update(incl_sse=sse.tolist(), incl_n=n.tolist())
    else:
        out["rmse"] = rmse_deg(est.angle, truth.angle)
    if truth.delta is not None:
        out["delta_rmse"] = rmse_deg(est.delta, truth.delta)
    return out


#: Methods scored as baselines: with ``orientation="auto"``, once with each orientation stage the estimators use.
BASELINES = ("none", ORACLE)


def _auto_stages(spec: RunSpec, raw: Recording) -> dict[str, str]:
    """``orientation="auto"``: the stage of each estimator of ``spec`` (:func:`imujoint.orientation.auto_method`
    on the simulated raw signals, by ``estimators.registry.is_causal``), and under ``None`` the online stage."""
    from estimators.registry import is_causal
    from imujoint.orientation import auto_method

    stages = {m: str(auto_method(raw, causal=is_causal(spec.variants.get(m, m)))) for m in spec.methods
              if m not in BASELINES}
    return {**stages, None: str(auto_method(raw, causal=True))}  # type: ignore[dict-item]


def run_one(spec: RunSpec) -> list[dict[str, Any]]:
    """Simulate ``spec.sim`` and score every method; one flat row per method.

    ``sim["orientation"] = "auto"``: every estimator gets the orientation stage ``--orientation auto`` gives it
    (vqf's offline fusion for a batch smoother, the online one for a causal estimator; the same seed gives the same
    raw signals), and the baselines (none, oracle) are scored once with each stage in use. ``orientation_used``
    in each row names the stage. Besides the tags, the ``sim_*`` arguments and the scores (:func:`score`), each
    row holds ``method_s`` (s, wall time of the method's ``run``) and ``run_s`` (s, the whole run).
    """
    import sim

    t0 = time.perf_counter()
    auto = spec.sim.get("orientation") == "auto"
    recs: dict[Any, Recording] = {}

    def recording(o: Any) -> Recording:
        if o not in recs:
            recs[o] = sim.simulate(**{**spec.sim, "orientation": o}) if auto else sim.simulate(**spec.sim)
        return recs[o]

    stages = _auto_stages(spec, recording(None)) if auto else {}
    online = stages.pop(None, None)  # type: ignore[call-overload]
    used = sorted(set(stages.values())) or [online]

    rows = []
    for name in spec.methods:
        for o in ((used if name in BASELINES else [stages[name]]) if auto else [None]):
            rec = recording(o)
            t1 = time.perf_counter()
            if name == ORACLE:
                est = oracle(rec)
            else:
                est = make(spec.variants.get(name, name), **spec.params.get(name, {})).run(rec)
            row: dict[str, Any] = {**spec.tags, **{f"sim_{k}": v for k, v in spec.sim.items()}, "method": name,
                                   "orientation_used": rec.meta.get("orientation"),
                                   "method_s": time.perf_counter() - t1}
            row.update(score(rec, est))
            rows.append(row)
    run_s = time.perf_counter() - t0
    for row in rows:
        row["run_s"] = run_s
    return rows


_BLAS_LIMIT: Any = None


def _init_worker() -> None:
    """One BLAS/OpenMP/kernel thread per worker process (the pool provides the parallelism)."""
    global _BLAS_LIMIT
    from threadpoolctl import threadpool_limits

    os.environ.setdefault("OMP_NUM_THREADS", "1")  # for libraries that start their pools later
    os.environ[KERNEL_THREADS] = "1"  # the joint graph's kernel pairs in one thread (estimators.graph.threads)
    _BLAS_LIMIT = threadpool_limits(limits=1)  # the pools already running (numpy's BLAS in a forked child)


def run_study(specs: Sequence[RunSpec], *, workers: int | None = None, progress: bool = True,
              desc: str = "runs", client: Any = None) -> list[dict[str, Any]]:
    """Run many specs, in parallel over processes (``workers`` = 1: in this process) or on a Dask cluster.

    Results keep the order of ``specs``. ``workers`` defaults to the number of CPUs.
    ``client``: a ``dask.distributed.Client``; when given, runs go to its cluster.
    Rows stay in memory; :func:`eval.runner.run_stored` keeps them in a resumable store.
    A run that raises stops the study with a ``RuntimeError`` naming it.
    """
    from .runner import check_workers, execute

    check_workers(workers)
    out: dict[int, list[dict[str, Any]]] = {}
    for i, ok, res in execute(run_one, list(specs), workers=workers, client=client, progress=progress, desc=desc,
                              unit="run"):
        if not ok:
            raise RuntimeError(f"run {i} ({specs[i].sim}) failed: {res}")
        out[i] = res
    return [r for i in range(len(specs)) for r in out[i]]


def summarize(rows: Iterable[dict[str, Any]], by: Sequence[str], metric: str = "rmse") -> list[dict[str, Any]]:
    """Mean, standard deviation and count of ``metric`` grouped by the keys ``by``."""
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        if metric in r:
            groups.setdefault(tuple(r.get(k) for k in by), []).append(float(r[metric]))
    res = []
    for key, vals in groups.items():
        v = np.asarray(vals)
        v = v[np.isfinite(v)]
        res.append({**dict(zip(by, key)), "mean": float(np.mean(v)) if v.size else float("nan"),
                    "std": float(np.std(v)) if v.size else float("nan"), "n": int(v.size)})
    return res

