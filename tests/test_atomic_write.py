"""Outputs appear whole or not at all: imujoint.io.atomic_write and every writer built on it."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

import imujoint
from imujoint.io import atomic_write, atomic_write_text


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_atomic_write_replaces_whole(tmp_path):
    p = tmp_path / "out.csv"
    p.write_text("old\n")
    with atomic_write(p, newline="") as fh:
        fh.write("new\n")
        assert p.read_text() == "old\n"  # the old file is untouched until the block ends
    assert p.read_text() == "new\n"
    assert _leftovers(tmp_path) == []


def test_atomic_write_failure_keeps_old_file_and_no_temp(tmp_path):
    p = tmp_path / "out.csv"
    p.write_text("old\n")
    with pytest.raises(RuntimeError, match="disk full"), atomic_write(p) as fh:
        fh.write("half of the new")
        raise RuntimeError("disk full")
    assert p.read_text() == "old\n"
    assert _leftovers(tmp_path) == []
    q = tmp_path / "fresh.csv"
    with pytest.raises(KeyboardInterrupt), atomic_write(q) as fh:
        fh.write("x")
        raise KeyboardInterrupt
    assert not q.exists() and _leftovers(tmp_path) == []


def test_atomic_write_permissions(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("old")
    os.chmod(p, 0o640)
    atomic_write_text(p, "new")
    assert stat.S_IMODE(p.stat().st_mode) == 0o640
    q = tmp_path / "new.txt"
    atomic_write_text(q, "x")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(q.stat().st_mode) == 0o666 & ~umask  # as open() would have created it
    with pytest.raises(ValueError, match='invalid mode "a"'), atomic_write(q, "a"):
        pass


@pytest.mark.parametrize("ext", [".npz", ".csv"])
def test_save_failure_keeps_old_recording(tmp_path, ext, monkeypatch):
    p = tmp_path / f"rec{ext}"
    rec = imujoint.Recording(t=np.arange(5) * 0.01, gyr1=np.ones((5, 3)))
    imujoint.io.save(p, rec)
    before = p.read_bytes()
    bigger = imujoint.Recording(t=np.arange(50) * 0.01, gyr1=np.zeros((50, 3)))

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", boom)
    monkeypatch.setattr(np, "hstack", boom)
    with pytest.raises(OSError, match="No space"):
        imujoint.io.save(p, bigger)
    assert p.read_bytes() == before and _leftovers(tmp_path) == []


def test_save_figure_failure_leaves_nothing(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eval.plots import save_figure

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    p = save_figure(fig, tmp_path / "sub" / "f.png")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fig, ax = plt.subplots()
    with pytest.raises(ValueError):
        save_figure(fig, tmp_path / "f.notaformat")
    assert not (tmp_path / "f.notaformat").exists() and _leftovers(tmp_path) == []


def test_replace_marked_keeps_the_rest_and_names_missing_markers(tmp_path) -> None:
    from imujoint.io import replace_marked
    from imujoint.recording import InputError

    p = tmp_path / "doc.md"
    p.write_text("# title\n<!-- a -->\nold\n<!-- /a -->\n\nafter\n")
    replace_marked(p, "<!-- a -->", "<!-- /a -->", "new table")
    assert p.read_text() == "# title\n<!-- a -->\nnew table\n<!-- /a -->\n\nafter\n"
    p.write_text("no markers\n")
    with pytest.raises(InputError, match="expected the markers <!-- a --> and <!-- /a -->"):
        replace_marked(p, "<!-- a -->", "<!-- /a -->", "x")
    assert p.read_text() == "no markers\n"
