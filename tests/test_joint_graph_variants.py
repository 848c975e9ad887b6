"""eval.joint_graph_variants: variant parsing and the table on the simulated families."""

from __future__ import annotations

import pytest

from eval.joint_graph_variants import FAMILIES, parse_variant, table


def test_parse_variant() -> None:
    assert parse_variant("fast:keyframe_stride=20, round_iterations=2") == (
        "fast", {"keyframe_stride": 20, "round_iterations": 2})
    assert parse_variant("plain:") == ("plain", {})
    with pytest.raises(ValueError, match="expected key=value"):
        parse_variant("x:keyframe_stride")
    with pytest.raises(ValueError, match="Python literal"):
        parse_variant("x:robust=huber")
    with pytest.raises(ValueError, match="keyframe_stride"):
        parse_variant("x:keyframe_stride=0")


def test_table_on_the_simulated_families(tmp_path) -> None:
    text = table([("defaults", {}), ("stride 20", {"keyframe_stride": 20})], runs=1, shared=str(tmp_path))
    rows = [r for r in text.splitlines() if r.startswith("| defaults") or r.startswith("| stride 20")]
    assert len(rows) == 2 and "rig" not in text.splitlines()[0]  # no rig trials in an empty folder
    for r in rows:
        cells = [float(c) for c in r.strip("|").split("|")[1:]]
        assert len(cells) == len(FAMILIES)
        # measured 0.02-0.5 deg (seed 0); the bound only says the estimator ran and converged
        assert all(0.0 < c < 2.0 for c in cells)
