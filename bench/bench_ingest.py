"""Benchmark of the VIBXPERT ingest (``make bench``): parser against numpy.loadtxt on the same files.

Targets (issue 3): a 40,961-sample file parses in well under 50 ms; the
36-file practice folder in under 1 s. Needs nothing outside the repository:
the single file is generated with the writer, the folders come from
tests/data/*.tar.xz.
"""

from __future__ import annotations

import io
import statistics
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

from rig.vibxpert.parser import parse_export
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.sweep_folder import read_sweep
from rig.vibxpert.writer import write_export

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"
SAMPLES = 40_961
FILE_TARGET_S = 0.050
FOLDER_TARGET_S = 1.0


def _median_time(fn, repeats: int) -> float:
    fn()  # warm up (imports, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _loadtxt(path: Path) -> np.ndarray:
    """numpy.loadtxt with the least help it needs: skip the header, turn a decimal comma into a point."""
    text = path.read_bytes().decode("utf-8-sig", errors="replace")
    start = text.index("[Data]")
    body = text[text.index("\n", text.index("\n", start) + 1) + 1 :]
    if "," in body:
        body = body.replace(",", ".")
    return np.loadtxt(io.StringIO(body), delimiter=";", comments=None, ndmin=2)


def _line(label: str, ours: float, ref: float, target: float | None = None) -> str:
    verdict = "" if target is None else ("  PASS" if ours < target else "  FAIL") + f" (target < {target * 1e3:g} ms)"
    return (
        f"  {label:<44} parse_export {ours * 1e3:8.2f} ms   numpy.loadtxt {ref * 1e3:8.2f} ms   "
        f"ratio {ours / ref:5.2f}x{verdict}"
    )


def _accuracy_vs_baseline(sweep) -> None:
    """The measurement chain's accuracy: practice_none against the baseline model, run by run."""
    from rig.model import load_params, run_spec, simulate_batch
    from rig.vibxpert.sweep_folder import run_harmonics

    p = load_params(overrides={"output_conversion_time": 0.0})  # practice_none: an ideal-hold rig
    model = simulate_batch([run_spec(p, r.frequency_hz, r.command_pct, r.valves, r.periods) for r in sweep.runs])
    amp = max(abs(run_harmonics(r).amplitude() / h.amplitude() - 1) for r, h in zip(sweep.runs, model))
    ph = max(abs((run_harmonics(r).phase_deg() - h.phase_deg() + 180) % 360 - 180) for r, h in zip(sweep.runs, model))
    print(f"  practice_none vs the baseline model, worst of {len(sweep.runs)} runs: amplitude {amp * 100:.3f} %, "
          f"phase {ph:.3f}° (data README: within 0.15 % and 0.05°)")


def run() -> None:
    print("VIBXPERT ingest (median of repeats)")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rng = np.random.default_rng(0)
        t = np.arange(SAMPLES) / 25600.0
        values = 5.0 * np.sin(2 * np.pi * 5.0 * t) + rng.normal(scale=0.01, size=SAMPLES)
        rec = ExportRecord("acceleration", "g", 25600.0, values, metadata={"Comment": "bench"})
        for decimal in (".", ","):
            path = write_export(tmp / f"bench{'_comma' if decimal == ',' else ''}.txt", rec, decimal=decimal)
            assert parse_export(path).values.size == SAMPLES and _loadtxt(path).shape == (SAMPLES, 2)
            ours = _median_time(lambda: parse_export(path), 15)
            ref = _median_time(lambda: _loadtxt(path), 15)
            print(_line(f"{SAMPLES:,}-sample file, decimal {decimal!r} (writer)", ours, ref, FILE_TARGET_S))

        for name in ("practice_none", "practice_junction"):
            archive = DATA / f"{name}.tar.xz"
            if not archive.is_file():
                print(f"  {name}: {archive} not found, skipped")
                continue
            with tarfile.open(archive, "r:xz") as tf:
                tf.extractall(tmp, filter="data")
            folder = tmp / name
            files = sorted(folder.glob("*.txt"))
            big = folder / "0001_f5_c20_single.txt"
            ours = _median_time(lambda: parse_export(big), 15)
            ref = _median_time(lambda: _loadtxt(big), 15)
            print(_line(f"{name}/{big.name}", ours, ref, FILE_TARGET_S))
            ours = _median_time(lambda: read_sweep(folder), 5)
            ref = _median_time(lambda: [_loadtxt(p) for p in files], 5)
            print(_line(f"{name}/ ({len(files)} files, read_sweep)", ours, ref, FOLDER_TARGET_S))
            if name == "practice_none":
                _accuracy_vs_baseline(read_sweep(folder))
    print("  (numpy.loadtxt only converts numbers; parse_export also decodes, validates every rule and")
    print("   converts to SI. The loadtxt column includes reading the file and the decimal-comma fix.)")


if __name__ == "__main__":
    run()
