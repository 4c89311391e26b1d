"""A batch's outcome: `BatchResult`, the summary files DIR/summary.csv and .json, and what
`marionette batch` prints and exits with."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mocap.io.atomic import atomic_write
from pipeline.batch.worker import FAILED, NOT_RUN, OK
from pipeline.cache import jsonable

__all__ = [
    "EXIT_TRIALS_FAILED",
    "SUMMARY_CSV",
    "SUMMARY_JSON",
    "BatchResult",
    "exit_status",
    "format_result",
    "summary_csv_text",
    "write_summary",
]

SUMMARY_CSV = "summary.csv"
SUMMARY_JSON = "summary.json"
# 2: rows hold "headline" (the stages' headline figures) where schema 1 had "metrics".
SUMMARY_SCHEMA = 2
# Exit status of `marionette batch` when one or more trials failed (2 means bad arguments,
# as for every command; the count of failures is printed and is in the summary).
EXIT_TRIALS_FAILED = 1


@dataclass(frozen=True)
class BatchResult:
    """The outcome of `run_batch`.

    Attributes:
        rows: one row per trial (see `run_trial`), sorted by trial name.
        summary_csv, summary_json: the summary files written.
        wall_s: wall time of the batch [s].
        workers: local worker processes used (None on a cluster).
        scheduler: the scheduler address (None for the local pool).
        calibrations: one row per subject calibrated (`batch --subject`, see
            `run_calibration`), in subject order; empty without --subject.
    """

    rows: tuple[Mapping[str, Any], ...]
    summary_csv: Path
    summary_json: Path
    wall_s: float
    workers: int | None
    scheduler: str | None
    calibrations: tuple[Mapping[str, Any], ...] = ()

    @property
    def failed(self) -> tuple[Mapping[str, Any], ...]:
        return tuple(r for r in self.rows if r["status"] != OK)

    @property
    def frames(self) -> int:
        return sum(int(r["frames"] or 0) for r in self.rows if r["status"] == OK)

    @property
    def trials_per_min(self) -> float:
        return len(self.rows) / self.wall_s * 60.0 if self.wall_s > 0 else math.inf

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else math.inf


def _csv_columns(rows: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[str], list[str]]:
    """The stages, headline figures (both in order of first appearance) and report scalars
    (sorted) of the rows; a report scalar with a headline figure's name is left to that."""
    stages: dict[str, None] = {}
    figures: dict[str, None] = {}
    reports: set[str] = set()
    for row in rows:
        stages.update(dict.fromkeys(row.get("stages", {})))
        figures.update(dict.fromkeys(row.get("headline", {})))
        reports.update(row.get("reports", {}))
    return list(stages), list(figures), sorted(reports - set(figures))


def _cell(value: Any) -> Any:
    return "" if value is None else value


def summary_csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    """The CSV form of the rows: trial, status, frames, seconds, executed (stages computed,
    joined by '+'), cache_hits, `<stage>_s` per stage, the headline figures
    (`<stage>.<figure>`), error_stage, error_type, error, file, out, worker, then the flattened
    report scalars (dotted names)."""
    stages, figures, reports = _csv_columns(rows)
    header = ["trial", "status", "frames", "seconds", "executed", "cache_hits",
              *[f"{s}_s" for s in stages], *figures, "error_stage", "error_type", "error",
              "file", "out", "worker", *reports]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        st = row.get("stages", {})
        err = row.get("error") or {}
        writer.writerow([_cell(v) for v in [
            row["trial"], row["status"], row.get("frames"), row.get("seconds"),
            "+".join(row.get("executed", [])),
            sum(1 for s in st.values() if s.get("cache_hit")) if st else None,
            *[st[s]["seconds"] if s in st else None for s in stages],
            *[row.get("headline", {}).get(f) for f in figures],
            err.get("stage"), err.get("type"), err.get("message"),
            row.get("file"), row.get("out"), row.get("worker"),
            *[row.get("reports", {}).get(r) for r in reports]]])
    return buf.getvalue()


def write_summary(out_dir: str | Path, rows: Sequence[Mapping[str, Any]],
                  info: Mapping[str, Any] | None = None) -> tuple[Path, Path]:
    """Write DIR/summary.csv and DIR/summary.json atomically; returns their paths.

    summary.json is `{"schema": 2, "trials": M, "ok": K, "failed": N, "not_run": R,
    "frames": F, ...info, "rows": [...]}` with the rows as `run_trial` returns them, one
    compact line per row (a database's summary stays a fraction of its indented size).
    """
    out = Path(out_dir)
    counts = {s: sum(1 for r in rows if r["status"] == s) for s in (OK, FAILED, NOT_RUN)}
    head = {"schema": SUMMARY_SCHEMA, "trials": len(rows), **counts,
            "frames": sum(int(r.get("frames") or 0) for r in rows if r["status"] == OK),
            **dict(info or {})}
    json_path = out / SUMMARY_JSON
    head_text = json.dumps(jsonable(head, str(json_path)), indent=2, sort_keys=True,
                           allow_nan=False)
    lines = [json.dumps(jsonable(r, f"{json_path} row {r.get('trial')}"), sort_keys=True,
                        allow_nan=False) for r in rows]
    text = (head_text[:-2] + ',\n  "rows": [\n    ' + ",\n    ".join(lines) + "\n  ]\n}\n")
    atomic_write(json_path, text.encode("utf-8"))
    csv_path = out / SUMMARY_CSV
    atomic_write(csv_path, summary_csv_text(rows).encode("utf-8"))
    return csv_path, json_path


def format_result(result: BatchResult) -> str:
    """What `marionette batch` prints: counts, throughput, each failure, the summary files."""
    rows = result.rows
    ok = [r for r in rows if r["status"] == OK]
    cached = sum(1 for r in ok if not r["executed"])
    where = (f"on {result.scheduler}" if result.scheduler
             else f"on {result.workers} local worker{'s' if result.workers != 1 else ''}")
    lines = [f"{len(rows)} trials {where} in {result.wall_s:.1f} s: {len(ok)} ok "
             f"({cached} entirely from the cache), {len(result.failed)} failed; "
             f"{result.trials_per_min:.1f} trials/min, {result.frames_per_s:,.0f} frames/s"]
    if result.calibrations:
        cals = result.calibrations
        cal_ok = [c for c in cals if c["status"] == OK]
        lines.append(f"{len(cals)} subjects calibrated: {len(cal_ok)} ok "
                     f"({sum(1 for c in cal_ok if not c['executed'])} from the cache), "
                     f"{len(cals) - len(cal_ok)} failed")
        for c in cals:
            if c["status"] != OK:
                err = c.get("error") or {}
                lines.append(f"  failed  subject {c['subject']}  ({c['out']})  "
                             f"{err.get('stage') or 'before any stage'}: "
                             f"{err.get('type', '')}: {err.get('message', '')}")
    for r in result.failed:
        err = r.get("error") or {}
        stage = err.get("stage") or ("not run" if r["status"] == NOT_RUN else "before any stage")
        lines.append(f"  failed  {r['trial']}  ({r['file']})  {stage}: "
                     f"{err.get('type', '')}: {err.get('message', '')}")
    if result.failed:
        lines.append(f"{len(result.failed)} of {len(rows)} trials failed")
    lines.append(f"wrote {result.summary_csv} and {result.summary_json}")
    return "\n".join(lines)


def exit_status(result: BatchResult) -> int:
    """0 when every trial succeeded, else EXIT_TRIALS_FAILED (1)."""
    return EXIT_TRIALS_FAILED if result.failed else 0
