"""``verify``: CRCs, completeness, duplicate and missing capture indices."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from recordings.leftovers import find_leftovers
from recordings.mcapio import DamageKind
from recordings.survey import Survey, survey


@dataclass
class VerifyResult:
    """Verdict on one session directory or segment file."""

    path: Path
    survey: Survey
    problems: list[str] = field(default_factory=list)  # any problem: the recording is damaged
    notes: list[str] = field(default_factory=list)  # informational (unfinished, failed poses)

    @property
    def ok(self) -> bool:
        return not self.problems


def _fmt_indices(indices: list[int], limit: int = 20) -> str:
    shown = ", ".join(str(i) for i in indices[:limit])
    return shown + (f", ... ({len(indices)} in all)" if len(indices) > limit else "")


def verify(path: Path) -> VerifyResult:
    """Verify with CRC validation; every problem found is listed in the result."""
    s = survey(path, validate_crcs=True)
    res = VerifyResult(path=Path(path), survey=s)
    if not s.segments:
        res.problems.append(f"{path}: no segment files")
        return res
    if s.meta is None:
        res.problems.append(f"{path}: no readable session metadata")
    for seg in s.segments:
        for d in seg.damage:
            hint = ""
            if d.kind in (DamageKind.NO_FOOTER, DamageKind.TRUNCATED):
                hint = " (writer died or still writing; `nbv-rec recover` rebuilds the file)"
            res.problems.append(d.describe() + hint)
        for inc in seg.incomplete:
            if inc.index is not None:
                which = f"capture {inc.index}"
            elif inc.claimed_index is not None:
                which = f"capture {inc.claimed_index}? (the index its damaged chunk claims)"
            else:
                which = "capture of unknown index"
            res.problems.append(f"{seg.path}: incomplete {which} at byte {inc.offset}: "
                                f"{inc.reason}")
        if seg.statistics_mismatch:
            res.problems.append(f"{seg.path}: {seg.statistics_mismatch}")
    for index, paths in s.duplicates().items():
        names = ", ".join(p.name for p in paths)
        res.problems.append(f"capture {index} recorded {len(paths)} times ({names})")
    missing = s.missing()
    if missing:
        res.problems.append(f"missing capture indices: {_fmt_indices(missing)}")
    if s.n_failed:
        failed = [c.index for c in s.captures if not c.ok]
        res.notes.append(f"{s.n_failed} capture(s) recorded as FAILED: {_fmt_indices(failed)}")
    if not s.is_file:
        for x in find_leftovers(Path(path)):
            res.notes.append(f"leftover {x.describe()}"
                             + ("; `nbv-rec clean` removes it once the segment is checked"
                                if x.kind.value != "other" else ""))
    if s.meta is not None and not s.is_file and s.captures:
        recorded = max(c.index for c in s.captures) + 1
        if recorded < s.meta.planned_poses:
            res.notes.append(f"unfinished: {recorded} of {s.meta.planned_poses} planned poses "
                             "recorded")
    return res
