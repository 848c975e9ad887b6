"""The all-estimator benchmark runs end to end and writes its table where the README expects it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_bench_all_writes_table_and_readme_section(tmp_path: Path) -> None:
    pytest.importorskip("qmt")
    readme = tmp_path / "README.md"
    readme.write_text("before\n<!-- bench_all -->\nold\n<!-- /bench_all -->\nafter\n")
    out = tmp_path / "bench.md"
    out.write_text("# title\n<!-- bench_all -->\nold\n<!-- /bench_all -->\n\n## another section\n")
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_all.py"), "--sizes", "3000,6000",
                    "--repeat", "1", "--methods", "filter,smoother", "--out", str(out), "--readme", str(readme),
                    "--plot", str(tmp_path / "cost.png")], check=True, capture_output=True, text=True, cwd=ROOT)
    text = readme.read_text()
    assert text.startswith("before\n<!-- bench_all -->\n") and text.endswith("<!-- /bench_all -->\nafter\n")
    assert "old" not in text
    rows = [ln for ln in text.splitlines() if ln.startswith("| filter") or ln.startswith("| smoother")]
    assert len(rows) == 2 and all("x)" in r for r in rows)  # a ratio to qmt in every size column
    assert out.read_text().count("| filter") == 1
    assert out.read_text().endswith("<!-- /bench_all -->\n\n## another section\n")  # other sections stay
    assert (tmp_path / "cost.png").stat().st_size > 10_000
