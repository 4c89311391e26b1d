"""Every stage's content hash for the demo and the shared CMU/HDM05 trials, recorded or checked.

    .venv/bin/python bench/output_hashes.py --record bench/output_hashes.json
    .venv/bin/python bench/output_hashes.py --check bench/output_hashes.json

A refactoring that must not change behaviour keeps these hashes equal. Each trial runs the whole
pipeline from an empty cache (`marionette run`, default settings); per stage of its
`run.lock.json`, the hash covers the artifact bytes and the exported files only (the engine's
`output_hash`), not the cache key, so settings that do not change results may come and go.
Outputs are bit-identical from run to run on one machine and library set, but not across CPUs
or library versions: record on the machine you check on. Trials under
`../shared/data` that are absent are skipped with a note.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.cli import main as cli_main  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
# (run name, marker file, extra `marionette run` arguments)
RUNS: tuple[tuple[str, Path, tuple[str, ...]], ...] = (
    ("demo", ROOT / "examples/data/cmu/01_01.c3d", ("--character", "toon")),
    ("cmu_01_01", SHARED / "cmu_mocap/01_01.c3d", ()),
    ("cmu_85_02", SHARED / "cmu_mocap/85_02.c3d", ()),
    ("hdm_bd", SHARED / "hdm05/HDM_bd_05-01_01_120.c3d", ()),
    ("hdm_mm", SHARED / "hdm05/HDM_mm_01-02_03_120.c3d", ()),
)


def stage_hashes(markers: Path, extra: tuple[str, ...], tmp: Path) -> dict[str, str]:
    out = tmp / "out"
    with contextlib.redirect_stdout(io.StringIO()):
        code = cli_main(["run", "--markers", str(markers), "--out", str(out),
                         "--cache", str(tmp / "cache"), *extra])
    if code != 0:
        raise SystemExit(f"marionette run on {markers} failed with exit code {code}")
    lock = json.loads((out / "run.lock.json").read_text())
    return {s["name"]: content_hash(tmp / "cache", s["name"], s["key"]) for s in lock["stages"]}


def content_hash(cache: Path, stage: str, key: str) -> str:
    """sha256 of what a stage computed: its artifact's bytes and its files (by their sha256).

    Read from the entry's meta.json, so that the figure does not depend on how the engine of
    the code under test defines `output_hash` (once it also covered the cache key).
    """
    meta = json.loads((cache / stage / key[:2] / key / "meta.json").read_text())
    content = {"artifact_sha256": meta["artifact_sha256"], "files": meta.get("files", {})}
    return hashlib.sha256(json.dumps(content, sort_keys=True,
                                     separators=(",", ":")).encode()).hexdigest()


def collect(only: set[str] | None) -> dict[str, dict[str, str]]:
    hashes = {}
    for name, markers, extra in RUNS:
        if only and name not in only:
            continue
        if not markers.is_file():
            print(f"{name}: skipped, {markers} is absent")
            continue
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            hashes[name] = stage_hashes(markers, extra, Path(tmp))
        print(f"{name}: {len(hashes[name])} stages in {time.perf_counter() - t0:.1f} s")
    return hashes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--record", metavar="FILE.json")
    what.add_argument("--check", metavar="FILE.json")
    parser.add_argument("--only", nargs="+", metavar="RUN",
                        help=f"only these runs ({', '.join(r[0] for r in RUNS)})")
    args = parser.parse_args()
    only = set(args.only) if args.only else None
    hashes = collect(only)
    if args.record:
        Path(args.record).write_text(json.dumps(hashes, indent=2, sort_keys=True) + "\n")
        print(f"wrote {args.record}")
        return 0
    want = json.loads(Path(args.check).read_text())
    changed = 0
    for run_name, stages in hashes.items():
        for stage, got in stages.items():
            expected = want.get(run_name, {}).get(stage)
            same = expected == got
            changed += not same
            print(f"{run_name:<10} {stage:<13} {'same' if same else 'CHANGED'}  {got[:12]}"
                  + ("" if same else f" (was {str(expected)[:12]})"))
    print(f"{changed} output hash(es) changed")
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())
