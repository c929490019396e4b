"""The fault matrix's quick mode as a test: every recordings/trainer fault class, no
traceback, no hang, nothing lost, duplicated or silently wrong."""

from __future__ import annotations

from pathlib import Path

from bench.fault_matrix import Outcome, run_matrix, table


def test_quick_fault_matrix_is_clean(tmp_path: Path) -> None:
    results = run_matrix(quick=True, seed=7, work=tmp_path)
    assert len(results) == 5 and all(r.cases >= 6 for r in results)
    assert all(r.ok for r in results), table(results) + "\n" + "\n".join(
        f for r in results for f in r.failures)
    text = table(results)
    assert text.count("\n") == len(results) + 2 and Outcome.WRONG in text
