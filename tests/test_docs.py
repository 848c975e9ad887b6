"""The user guide runs: every Python block, study file and command of docs/guide.md, in order, in a scratch folder.

Blocks after a ``<!-- long ... -->`` comment are not run; the block after them must be
marked ``<!-- shortened -->`` (the variant that is run instead).
"""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from imujoint_cli.main import main

REPO = Path(__file__).resolve().parents[1]
GUIDE = REPO / "docs" / "guide.md"
_FENCE = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```\s*$", re.S | re.M)
_MARK = re.compile(r"<!--\s*(long|shortened)\b[^>]*-->\s*$")


def blocks(text):
    """``(line, lang, attrs, body, mark)`` of every fenced block; mark: "long", "shortened" or ""."""
    out = []
    for m in _FENCE.finditer(text):
        before = text[:m.start()].rstrip().splitlines()
        mark = _MARK.search(before[-1]) if before else None
        out.append((text.count("\n", 0, m.start()) + 1, m.group(1), m.group(2).strip(), m.group(3),
                    mark.group(1) if mark else ""))
    return out


def test_every_long_block_has_a_shortened_variant():
    bl = blocks(GUIDE.read_text())
    assert len(bl) > 10
    for i, b in enumerate(bl):
        if b[4] == "long":
            ok = i + 1 < len(bl) and bl[i + 1][4] == "shortened"
            assert ok, f"guide.md:{b[0]}: long block without a shortened one"


def _command(line_no, cmd, env, capsys):
    argv = shlex.split(cmd, comments=True)
    if not argv:
        return
    if argv[0] == "imujoint":
        rc = main(argv[1:])
        err = capsys.readouterr().err
    elif argv[0] == "python":
        p = subprocess.run([sys.executable, *argv[1:]], env=env, capture_output=True, text=True, timeout=300)
        rc, err = p.returncode, p.stderr
    else:
        raise AssertionError(f"guide.md:{line_no}: a command the test does not know how to run: {cmd!r}")
    assert rc == 0, f"guide.md:{line_no}: {cmd!r} exited {rc}: {err[-2000:]}"


@pytest.mark.slow
def test_guide_runs(tmp_path, monkeypatch, capsys):
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "data").symlink_to(REPO / "tests" / "data")
    (tmp_path / "benchmarks").symlink_to(REPO / "benchmarks")
    monkeypatch.chdir(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg"}
    ns: dict = {"__name__": "guide"}
    for line_no, lang, attrs, body, mark in blocks(GUIDE.read_text()):
        if mark == "long":
            continue
        if lang == "python":
            exec(compile(body, f"guide.md:{line_no}", "exec"), ns)
        elif lang == "toml":
            name = dict(a.split("=", 1) for a in attrs.split() if "=" in a).get("file")
            assert name, f"guide.md:{line_no}: a toml block needs file=NAME"
            Path(name).write_text(body)
        elif lang == "bash":
            for cmd in body.splitlines():
                _command(line_no, cmd, env, capsys)
        else:
            raise AssertionError(f"guide.md:{line_no}: unknown block language {lang!r}")
    # what the guide says it writes is there
    for f in ("out/data_1D_01.csv", "out/trial.mot", "out/recs_angles/summary.csv",
              "out/my_study/my_study_error_vs_inclination.png", "out/my_study/my_study_heading_offset_run3.png",
              "out/reproduction/table1.md"):
        assert Path(f).stat().st_size > 0, f
