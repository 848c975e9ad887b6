"""JointGraphSmoother variants (parameter choices) on the rig trials and on simulated families, in one table.

For a parameter whose value is a trade of speed against accuracy (``keyframe_stride``,
``round_iterations``, ``cost_rtol``), the table shows what each value costs: the hinge-angle RMSE
(deg, offset removed; rig: reference alignment of :mod:`eval.alignment`, online fusion ``vqf6d``) on the
five rig 1-DOF trials (skipped without ``../shared``) and the mean over ``--runs`` seeds of four
simulated families (horizontal axis without and with 5 deg of joint play, knee without play, knee with
5 deg of play and accelerometer biases of 0.15 m/s^2), and the CPU time of the rig trials.

Run ``python -m eval.joint_graph_variants [--runs 3] [--variant 'name:key=value,...' ...] [--out FILE]``;
without ``--variant``: the defaults against :data:`VARIANTS`. With ``--out``, the table replaces the part of
``FILE`` between ``<!-- graph-variants:begin -->`` and ``<!-- graph-variants:end -->``.
"""

from __future__ import annotations

import argparse
import ast
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from tqdm import tqdm

from estimators import JointGraphSmoother
from eval.metrics import rmse_deg
from eval.rig import prepare_trial, trial_paths
from imujoint.io import replace_marked

__all__ = ["VARIANTS", "FAMILIES", "parse_variant", "recordings", "table", "main"]

BEGIN, END = "<!-- graph-variants:begin -->", "<!-- graph-variants:end -->"

#: (label, JointGraphSmoother parameters) compared by default
VARIANTS: list[tuple[str, dict[str, Any]]] = [
    ("defaults", {}),
    ("keyframe_stride=5", {"keyframe_stride": 5}),
    ("keyframe_stride=20", {"keyframe_stride": 20}),
    ("round_iterations=2", {"round_iterations": 2}),
    ("keyframe_stride=5, round_iterations=2", {"keyframe_stride": 5, "round_iterations": 2}),
    ("cost_rtol=1e-5", {"cost_rtol": 1e-5}),
]

#: simulated families: (label, scenario, EJ deg, accelerometer bias std m/s^2)
FAMILIES = [("horizontal", "horizontal", 0.0, 0.0), ("horizontal, EJ 5", "horizontal", 5.0, 0.0),
            ("knee", "knee", 0.0, 0.0), ("knee, EJ 5, acc. bias 0.15", "knee", 5.0, 0.15)]


def parse_variant(text: str) -> tuple[str, dict[str, Any]]:
    """``"name:key=value,key=value"`` -> ``(name, {key: value})`` (values as Python literals)."""
    name, _, body = text.partition(":")
    params: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in body.split(","))):
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"invalid variant item {item!r} in {text!r} (expected key=value)")
        try:
            params[key.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError) as err:
            raise ValueError(f"invalid value {value!r} of {key!r} in {text!r} (expected a Python literal)") from err
    JointGraphSmoother(**params)  # a bad name or value fails here, naming it
    return name.strip() or text, params


def recordings(runs: int, shared: str | None = None) -> list[tuple[str, Any, Any]]:
    """(family, oriented recording, scoring mask or None) for the rig trials and the simulated families."""
    from sim.imu import ImuParams
    from sim.scenario import simulate

    out = []
    for p in trial_paths(shared):
        _, _, o, ok = prepare_trial(p)
        out.append(("rig", o, ok))
    for label, scen, ej, ab in FAMILIES:
        for seed in range(runs):
            rec = simulate(scen, disturbance=None, orientation="vqf6d", seed=seed, ej_deg=ej,
                           imu=ImuParams(acc_bias_std=ab))
            out.append((label, rec, None))
    return out


def table(variants: Sequence[tuple[str, dict[str, Any]]], runs: int, shared: str | None = None) -> str:
    """The markdown table: a row per variant, the rig trials' mean and per-trial RMSEs, the families' means."""
    data = recordings(runs, shared)
    JointGraphSmoother().run(data[0][1])  # the compiled kernels loaded before any time is taken
    fams = [f for f, *_ in FAMILIES]
    has_rig = any(f == "rig" for f, *_ in data)
    head = (["rig mean", "rig trials", "rig CPU (s)"] if has_rig else []) + fams
    lines = ["| variant | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
    with tqdm(total=len(variants) * len(data), desc="graph variants", file=sys.stderr) as bar:
        for name, params in variants:
            err: dict[str, list[float]] = {}
            cpu = 0.0
            for fam, rec, ok in data:
                c0 = time.process_time()
                est = JointGraphSmoother(**params).run(rec)
                if fam == "rig":
                    cpu += time.process_time() - c0
                err.setdefault(fam, []).append(rmse_deg(est.angle, rec.truth.angle, mask=ok, remove_mean=True))
                bar.update()
            cells = []
            if has_rig:
                rig = err["rig"]
                cells += [f"{np.mean(rig):.4f}", " / ".join(f"{x:.3f}" for x in rig), f"{cpu:.2f}"]
            cells += [f"{np.mean(err[f]):.4f}" for f in fams]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.joint_graph_variants", description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="seeds per simulated family (default 3)")
    ap.add_argument("--variant", action="append", default=None, metavar="NAME:KEY=VALUE,...",
                    help="a variant to compare (repeatable); default: the defaults and VARIANTS")
    ap.add_argument("--shared", default=None, help="shared directory (default: $IMUJOINT_SHARED or ../shared)")
    ap.add_argument("--out", default=None, help="markdown file with the markers to write the table into")
    args = ap.parse_args(argv)
    if args.runs < 1:
        print(f"error: expected --runs >= 1, got {args.runs}", file=sys.stderr)
        return 2
    try:
        variants = [parse_variant(v) for v in args.variant] if args.variant else VARIANTS
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    text = table(variants, args.runs, args.shared)
    print(text)
    if args.out:
        cmd = f"python -m eval.joint_graph_variants --runs {args.runs} --out {args.out}"
        replace_marked(args.out, BEGIN, END, f"Generated by `{cmd}`; simulated families: mean of seeds "
                       f"0-{args.runs - 1}; rig CPU: the five trials, one after the other.\n\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
