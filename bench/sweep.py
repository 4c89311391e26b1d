"""The physical mapping over the shared full-body trials x five characters, physics and IK.

Run: .venv/bin/python bench/sweep.py [--quick] [--frames N] [--trials NAME ...]
     [--characters NAME ...] [--rows TRIAL:CHARACTER ...] [--force STAGE] [--work DIR]
     [--json FILE]

Every trial runs `marionette run` (default settings; `export.preview=false`) onto each
character (0.5x and 2.0x uniform TOML scalings of the actor, `child`, `giant`, `toon`), once
with the physical mapping and once with `--set simulate.method=ik`, all on one cache, so each
trial's estimate runs once and each retarget once for both methods. Per run, from the run's
own files (`character.xml`, `motion.npz`, `report.json`):

- failed: the run's error (the stage gave up), or "";
- recovered: the simulate report's `recovered_frames` count;
- sole depth max / p95 [mm]: how far the lowest bottom corner of a foot's contact boxes
  (`<segment>_contact`, foot and toe) is below the floor, over foot-frames (0 when above);
- body depth max [mm]: the deepest point of any segment capsule below the floor (hands,
  knees, hips, back: the whole body; the segments with a contact box stand on it instead);
- skate [mm/frame]: the issue's sole-corner skate: the bottom corners of the contact boxes,
  posed by `qpos`, within 5 mm of the floor in two consecutive frames, their mean horizontal
  movement; `skate ik` the same of the IK run, `ratio` physics / IK;
- float p95 [mm]: on the frames `motion.npz` marks `planted`, that foot's lowest sole corner
  height above the floor, 95th percentile;
- err [mm]: the simulate report's mean marker error; fps: its frames/s (the frame loop).

The numediart rolling trial runs with its own marker set
(`examples/markers/numediart.markers.toml`) and `--up z`. `--rows` runs only the rows named;
`--force STAGE` recomputes that stage of every run (the cache keys hold settings, not code).

`--quick` cuts every trial to its first 1,200 frames (`--frames`; a C3D slice written with
`mocap.io.c3d.write_c3d`, so its estimate is of the slice) for a fast check. Trials their
marker set cannot read are listed as skipped with the reason. The issue's targets (sole depth
max <= 10 mm, body depth max <= 10 mm, ratio <= 0.5, float p95 <= 5 mm, no failure) are
marked per row.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from pipeline.cli import main as cli_main  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
TRIALS: dict[str, Path] = {
    "cmu_01_01": SHARED / "cmu_mocap/01_01.c3d",
    "cmu_85_02": SHARED / "cmu_mocap/85_02.c3d",
    "hdm_bd": SHARED / "hdm05/HDM_bd_05-01_01_120.c3d",
    "hdm_mm": SHARED / "hdm05/HDM_mm_01-02_03_120.c3d",
    "numediart_03_rolling": SHARED / "numediart/03_rolling.c3d",
}
# Trials not in the `cmu` set's names: their marker set, and the run's other options (the
# rolling subject lies on the floor, where the up-axis guess says Y; the file is Z-up).
MARKER_SETS: dict[str, str] = {
    "numediart_03_rolling": str(ROOT / "examples" / "markers" / "numediart.markers.toml"),
}
TRIAL_OPTIONS: dict[str, tuple[str, ...]] = {"numediart_03_rolling": ("--up", "z")}
# name -> a built-in character, or the uniform scale of a TOML written for the sweep.
CHARACTERS: dict[str, str | float] = {"half": 0.5, "double": 2.0, "child": "child",
                                      "giant": "giant", "toon": "toon"}
QUICK_FRAMES = 1200
# Corners within this of the floor count as on it [m] (the definition).
ON_FLOOR_M = 0.005
# The targets.
MAX_DEPTH_MM = 10.0
MAX_SKATE_RATIO = 0.5
MAX_FLOAT_P95_MM = 5.0


@dataclass
class Row:
    trial: str
    character: str
    failed: str = ""
    recovered: int = 0
    sole_depth_max_mm: float = float("nan")
    sole_depth_p95_mm: float = float("nan")
    body_depth_max_mm: float = float("nan")
    skate_mm_per_frame: float = float("nan")
    skate_ik_mm_per_frame: float = float("nan")
    float_p95_mm: float = float("nan")
    marker_error_mm: float = float("nan")
    marker_error_ik_mm: float = float("nan")
    frames_per_s: float = float("nan")
    frames_per_s_ik: float = float("nan")
    n_frames: int = 0

    @property
    def ratio(self) -> float:
        return self.skate_mm_per_frame / self.skate_ik_mm_per_frame \
            if self.skate_ik_mm_per_frame > 0 else float("nan")

    def misses(self) -> list[str]:
        """The issue's targets this row misses."""
        if self.failed:
            return ["failed"]
        out = []
        if not self.sole_depth_max_mm <= MAX_DEPTH_MM:
            out.append("sole depth")
        if not self.body_depth_max_mm <= MAX_DEPTH_MM:
            out.append("body depth")
        if not self.ratio <= MAX_SKATE_RATIO:
            out.append("skate")
        if not self.float_p95_mm <= MAX_FLOAT_P95_MM:
            out.append("float")
        return out


@dataclass(frozen=True)
class SoleFigures:
    sole_depth_max_mm: float
    sole_depth_p95_mm: float
    body_depth_max_mm: float
    skate_mm_per_frame: float
    float_p95_mm: float


def sole_figures(out: Path) -> SoleFigures:
    """The sole and body figures of one run's folder (see the module docstring)."""
    motion = np.load(out / "motion.npz")
    return sole_figures_of(mujoco.MjModel.from_xml_path(str(out / "character.xml")),
                           motion["qpos"], motion["planted"])


def sole_figures_of(model: mujoco.MjModel, qpos: np.ndarray, planted: np.ndarray
                    ) -> SoleFigures:
    """The sole and body figures of (T, nq) `qpos` of `model` (a run's `character.xml`) with
    its (T, 2) `planted` tags."""
    data = mujoco.MjData(model)
    floor = float(model.geom("floor").pos[2])
    boxes = [(g, 0 if model.geom(g).name.startswith("l_") else 1) for g in range(model.ngeom)
             if model.geom(g).name.endswith("_contact")]
    # The feet meet the floor with their boxes; their capsules (the template's shape) are
    # not what stands on it.
    shod = {int(model.geom_bodyid[g]) for g, _ in boxes}
    capsules = [g for g in range(model.ngeom) if model.geom(g).name.endswith("_shape")
                and int(model.geom_bodyid[g]) not in shod]
    bottom = np.array([[sx, sy, -1.0] for sx in (-1, 1) for sy in (-1, 1)])
    n = qpos.shape[0]
    corners = np.empty((n, len(boxes), 4, 3))
    body_low = np.empty(n)
    for t in range(n):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        for b, (g, _) in enumerate(boxes):
            rot = data.geom_xmat[g].reshape(3, 3)
            corners[t, b] = data.geom_xpos[g] + (bottom * model.geom_size[g]) @ rot.T
        low = np.inf
        for g in capsules:
            r, half = model.geom_size[g, 0], model.geom_size[g, 1]
            axis_z = data.geom_xmat[g, 8]  # the capsule's local z in world z
            z = data.geom_xpos[g, 2] - abs(axis_z) * half - r
            low = min(low, z)
        body_low[t] = low
    height = corners[..., 2] - floor  # (T, B, 4)
    side = np.array([s for _, s in boxes])
    lowest = np.stack([height[:, side == s].reshape(n, -1).min(axis=1) for s in (0, 1)], 1)
    depth_mm = np.maximum(0.0, -lowest) * 1000.0
    on = height < ON_FLOOR_M
    both = on[1:] & on[:-1]
    moved = np.linalg.norm(np.diff(corners[..., :2], axis=0), axis=-1)
    skate = float(moved[both].mean() * 1000.0) if both.any() else 0.0
    floating = lowest[planted] * 1000.0
    return SoleFigures(
        sole_depth_max_mm=float(depth_mm.max()),
        sole_depth_p95_mm=float(np.percentile(depth_mm, 95)),
        body_depth_max_mm=float(np.maximum(0.0, floor - body_low).max() * 1000.0),
        skate_mm_per_frame=skate,
        float_p95_mm=float(np.percentile(np.maximum(floating, 0.0), 95)) if floating.size
        else 0.0)


def run(markers: Path, character: str, out: Path, cache: Path, extra: tuple[str, ...]
        ) -> tuple[int, str]:
    """`marionette run` in this process: (exit code, its error output)."""
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = cli_main(["run", "--markers", str(markers), "--character", character,
                         "--out", str(out), "--cache", str(cache),
                         "--set", "export.preview=false", *extra])
    lines = [ln for ln in err.getvalue().strip().splitlines() if "error" in ln.lower()]
    return code, lines[-1] if lines else ""


def readable(trial_name: str, markers: Path) -> str:
    """"" when the trial's marker set (`MARKER_SETS`, else `cmu`) reads the trial, else why
    not."""
    from mocap.io.trial import read_trial
    from mocap.markers import load_marker_set
    trial = read_trial(markers)
    marker_set = MARKER_SETS.get(trial_name, "cmu")
    missing = [m.name for m in load_marker_set(marker_set).markers if m.name not in trial.names]
    if len(missing) > len(trial.names) // 2 or len(missing) > 20:
        return (f"the marker set {marker_set} names {len(missing)} markers the trial lacks "
                f"(it has {', '.join(trial.names[:4])}, ...)")
    return ""


def sliced(markers: Path, frames: int, work: Path) -> Path:
    """The first `frames` frames of a C3D file, written once into `work`."""
    from mocap.io.c3d import write_c3d
    from mocap.io.trial import read_trial
    path = work / "slices" / f"{markers.stem}_{frames}.c3d"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        trial = read_trial(markers)
        import mocap
        write_c3d(path, mocap.MarkerTrial(trial.names, trial.positions_m[:frames],
                                          trial.rate_hz, str(path), trial.metadata))
    return path


def character_arg(name: str, work: Path) -> str:
    spec = CHARACTERS[name]
    if isinstance(spec, str):
        return spec
    path = work / f"{name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'name = "{name}"\ndescription = "the actor at {spec}x"\n\n'
                    f"[scale]\nall = {spec}\n")
    return str(path)


def sweep_row(trial: str, markers: Path, character: str, work: Path, cache: Path,
              force: tuple[str, ...] = ()) -> Row:
    row = Row(trial, character)
    arg = character_arg(character, work)
    results = {}
    for method in ("physics", "ik"):
        out = work / "runs" / f"{trial}__{character}__{method}"
        extra: tuple[str, ...] = ("--set", "simulate.method=ik") if method == "ik" else ()
        extra += tuple(a for stage in force for a in ("--force", stage))
        if trial in MARKER_SETS:
            extra += ("--marker-set", MARKER_SETS[trial])
        extra += TRIAL_OPTIONS.get(trial, ())
        code, message = run(markers, arg, out, cache, extra)
        if code != 0:
            row.failed = f"{method}: {message}"
            return row
        report = json.loads((out / "report.json").read_text())["simulate"]
        results[method] = (report, sole_figures(out))
    (phys, figures), (ik, ik_figures) = results["physics"], results["ik"]
    row.recovered = int(phys.get("recovered_frames", {}).get("count", 0))
    row.sole_depth_max_mm = figures.sole_depth_max_mm
    row.sole_depth_p95_mm = figures.sole_depth_p95_mm
    row.body_depth_max_mm = figures.body_depth_max_mm
    row.skate_mm_per_frame = figures.skate_mm_per_frame
    row.skate_ik_mm_per_frame = ik_figures.skate_mm_per_frame
    row.float_p95_mm = figures.float_p95_mm
    row.marker_error_mm = phys["marker_error_mm"]["mean"]
    row.marker_error_ik_mm = ik["marker_error_mm"]["mean"]
    row.frames_per_s = phys["frames_per_s"]
    row.frames_per_s_ik = ik["frames_per_s"]
    row.n_frames = phys["n_frames"]
    return row


def print_table(rows: list[Row]) -> None:
    print(f"{'trial':<21} {'character':<7} {'frames':>6} {'rec':>3} {'sole max/p95':>12} "
          f"{'body':>5} {'skate':>5} {'ik':>5} {'ratio':>5} {'float':>5} {'err':>4} "
          f"{'fps':>6} {'fps ik':>6}  misses")
    for r in rows:
        if r.failed:
            print(f"{r.trial:<21} {r.character:<7} FAILED {r.failed}")
            continue
        print(f"{r.trial:<21} {r.character:<7} {r.n_frames:>6} {r.recovered:>3} "
              f"{r.sole_depth_max_mm:>5.1f}/{r.sole_depth_p95_mm:<6.1f} "
              f"{r.body_depth_max_mm:>5.1f} {r.skate_mm_per_frame:>5.3f} "
              f"{r.skate_ik_mm_per_frame:>5.3f} {r.ratio:>5.2f} {r.float_p95_mm:>5.1f} "
              f"{r.marker_error_mm:>4.1f} {r.frames_per_s:>6.0f} {r.frames_per_s_ik:>6.0f}  "
              f"{', '.join(r.misses()) or '-'}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"the first {QUICK_FRAMES} frames of every trial")
    parser.add_argument("--frames", type=int, default=None, help="cut every trial to N frames")
    parser.add_argument("--trials", nargs="+", choices=sorted(TRIALS), default=None)
    parser.add_argument("--characters", nargs="+", choices=list(CHARACTERS), default=None)
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "sweep",
                        help="runs, cache and slices (default runs/sweep)")
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    parser.add_argument("--rows", nargs="+", default=None, metavar="TRIAL:CHARACTER",
                        help="only these rows (e.g. cmu_85_02:giant hdm_mm:toon)")
    parser.add_argument("--force", action="append", default=[], metavar="STAGE",
                        help="recompute this stage of every run (after a code change: the "
                             "cache keys hold settings, not code); repeatable")
    args = parser.parse_args()
    frames = args.frames or (QUICK_FRAMES if args.quick else None)
    work = args.work.resolve()
    cache = work / "cache"
    rows: list[Row] = []
    skipped: list[str] = []
    t0 = time.perf_counter()
    for trial in args.trials or list(TRIALS):
        markers = TRIALS[trial]
        if not markers.is_file():
            skipped.append(f"{trial}: {markers} is absent")
            continue
        why = readable(trial, markers)
        if why:
            skipped.append(f"{trial}: {why}")
            continue
        if frames is not None:
            markers = sliced(markers, frames, work)
        for character in args.characters or list(CHARACTERS):
            if args.rows and f"{trial}:{character}" not in args.rows:
                continue
            rows.append(sweep_row(trial, markers, character, work, cache, tuple(args.force)))
            print(f"  {trial} x {character}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    print_table(rows)
    for line in skipped:
        print(f"skipped {line}")
    ok = [r for r in rows if not r.failed]
    if ok:
        print(f"{len(rows) - len(ok)} of {len(rows)} runs failed; rows missing a target: "
              f"{sum(bool(r.misses()) for r in rows)}; worst sole depth "
              f"{max(r.sole_depth_max_mm for r in ok):.1f} mm, body depth "
              f"{max(r.body_depth_max_mm for r in ok):.1f} mm, skate ratio "
              f"{max(r.ratio for r in ok):.2f}, float p95 {max(r.float_p95_mm for r in ok):.1f}"
              f" mm; {time.perf_counter() - t0:.0f} s")
    if args.json:
        args.json.write_text(json.dumps([asdict(r) | {"ratio": r.ratio} for r in rows],
                                        indent=1))
    return 0 if all(not r.misses() for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
