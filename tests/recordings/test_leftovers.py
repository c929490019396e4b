"""Issue 19, item 9 (recordings): ``ls``/``verify`` report leftovers, ``clean`` removes
them only after checking the recovered segment holds every capture."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from click.testing import CliRunner

from recordings.cli import main
from recordings.layout import list_segments
from recordings.leftovers import LeftoverKind, clean_session, find_leftovers
from recordings.reader import open_session
from recordings.recover import recover_file
from tests.recordings.conftest import demo_captures, write_session


def run(*args: str, code: int = 0) -> str:
    res = CliRunner().invoke(main, list(args))
    assert res.exit_code == code, res.output
    return res.output


def _repaired_session(tmp_path: Path) -> tuple[Path, Path]:
    """A session whose last segment died mid-capture and was repaired the daemon's way
    (recovered copy renamed over it, the original kept as .torn)."""
    d = tmp_path / "rec" / "demo" / "s1"
    write_session(d, demo_captures(7), captures_per_segment=4)
    last = list_segments(d)[-1]
    last.write_bytes(last.read_bytes()[: last.stat().st_size * 2 // 3])  # torn
    tmp = last.with_name(last.name + ".recovering")
    recover_file(last, tmp, fsync=False)
    os.link(last, last.with_name(last.name + ".torn"))
    tmp.replace(last)
    return d, last


def test_ls_and_verify_report_leftovers_and_clean_removes_checked_ones(tmp_path: Path) -> None:
    d, last = _repaired_session(tmp_path)
    before = [c.index for c in open_session(d).captures()]
    torn = last.with_name(last.name + ".torn")
    stray = d / "notes.txt"
    stray.write_text("mine")
    (d / ".session.lock").write_text("")  # a live session's lock: not a leftover
    kinds = {x.path.name: x.kind for x in find_leftovers(d)}
    assert kinds == {torn.name: LeftoverKind.TORN, "notes.txt": LeftoverKind.OTHER}

    doc = json.loads(run("ls", "--json", str(tmp_path / "rec")))
    (s,) = doc["sessions"]
    assert s["leftover_bytes"] == torn.stat().st_size + 4
    assert {x["kind"] for x in s["leftovers"]} == {"torn", "other"}
    assert doc["totals"]["leftover_bytes"] == s["leftover_bytes"]
    text = run("ls", str(tmp_path / "rec"))
    assert "leftovers: 2 file(s)" in text and torn.name in text
    out = run("verify", str(d))  # leftovers are notes, not damage
    assert f"note: leftover {torn.name}" in out

    out = run("clean", "--dry-run", str(tmp_path / "rec"))
    assert f"would remove {torn}" in out and torn.exists()
    out = run("clean", str(tmp_path / "rec"))
    assert f"removed {torn}" in out and f"kept {stray}" in out
    assert not torn.exists() and stray.exists() and (d / ".session.lock").exists()
    assert [c.index for c in open_session(d).captures()] == before
    assert json.loads(run("verify", "--json", str(d)))["ok"] is True


def test_clean_keeps_a_torn_original_holding_more_than_its_segment(tmp_path: Path) -> None:
    d, last = _repaired_session(tmp_path)
    torn = last.with_name(last.name + ".torn")
    # pretend the recovered segment lost a capture the original holds
    first = list_segments(d)[0]
    torn.unlink()
    shutil.copyfile(first, first.with_name(first.name + ".torn"))
    first.write_bytes(first.read_bytes()[: first.stat().st_size // 2])
    res = clean_session(d)
    assert res.removed == [] and len(res.refused) == 1
    assert "not in segment-00000.mcap" in res.refused[0][1]
    out = run("clean", str(tmp_path / "rec"), code=1)
    assert "kept because a check failed" in out


def test_clean_removes_only_an_old_recovering_copy(tmp_path: Path) -> None:
    d, last = _repaired_session(tmp_path)
    rec = last.with_name(last.name + ".recovering")
    rec.write_bytes(b"partial copy")
    res = clean_session(d)
    assert [x.path for x, _ in res.kept] == [rec]  # fresh: a repair may be writing it
    assert [x.kind for x in res.removed] == [LeftoverKind.TORN]
    old = time.time() - 3600
    os.utime(rec, (old, old))
    res = clean_session(d)
    assert [x.path for x in res.removed] == [rec]
    assert not rec.exists() and last.exists()
