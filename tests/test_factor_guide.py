"""docs/factors.md runs as written: its toy factor file is loaded as factors.compass (as the guide's step 2
registers it), then every other code block of the guide is executed in order."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

GUIDE = Path(__file__).resolve().parent.parent / "docs" / "factors.md"


def test_the_guide_runs(tmp_path, monkeypatch) -> None:
    blocks = re.findall(r"```python\n(.*?)```", GUIDE.read_text(), flags=re.S)
    assert len(blocks) == 4, "the guide has the factor file, its check, its use and the gtsam path"
    path = tmp_path / "compass.py"  # step 1: the file of factors/compass.py
    path.write_text(blocks[0])
    import factors
    from factors.registry import FACTORS

    spec = importlib.util.spec_from_file_location("factors.compass", path)
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "factors.compass", mod)
    monkeypatch.setattr(factors, "compass", mod, raising=False)
    monkeypatch.delitem(FACTORS, "compass", raising=False)
    try:
        spec.loader.exec_module(mod)  # step 2: importing it registers the factor
        assert "compass" in FACTORS
        ns: dict = {}
        for code in blocks[1:]:
            exec(compile(code, str(GUIDE), "exec"), ns)  # noqa: S102 - the guide's own code
        assert ns["info"].converged
    finally:
        FACTORS.pop("compass", None)
