"""``rig diagnose DIR [--json] [--report FILE.html] [--config PATH] [--cause NAME ...] [--cluster ADDRESS]``."""

from __future__ import annotations

import argparse
import json
import logging
import sys

log = logging.getLogger("rig.diagnose")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "diagnose",
        help="find which model extensions explain a measured sweep, and how well",
        description=(
            "Compare every run of a sweep folder with the baseline model, search sets of up to 3 "
            "model extensions fitted jointly by simulating the runs, validate by leaving one frequency "
            "out, and give a verdict (agrees, explained, partly_explained, unexplained) with the causes, "
            "outliers and what to measure next. Exit 0 for a diagnosis, 2 for unusable data."
        ),
    )
    p.add_argument("folder", metavar="DIR", nargs="?", default=None,
                   help="the sweep folder (sweep.csv + VIBXPERT exports)")
    p.add_argument("--summary", metavar="FILE.csv", default=None,
                   help="instead of a sweep: a summary figure's peak bias gains (frequency_hz, command_pct, "
                        "peak_bias_gain, uncertainty), e.g. docs/data/paper_measured_bias_gain.csv")
    p.add_argument("--json", action="store_true", help="print only the diagnosis as JSON on stdout")
    p.add_argument("--report", metavar="FILE.html", default=None, help="also write a standalone HTML report")
    p.add_argument("--config", metavar="PATH", default=None, help="rig config file (the baseline); default: the bundled one")
    p.add_argument("--save-model", metavar="FILE.toml", default=None,
                   help="write the fitted parameters as a model overlay (for rig simulate/serve --model)")
    p.add_argument("--cause", action="append", default=None, metavar="NAME",
                   help="restrict the candidates to this cause (repeatable); default: the whole catalogue")
    p.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="run the candidate fits on this Dask scheduler (tcp://HOST:8786); default: "
                        "$RIG_DASK_SCHEDULER if set, else the local cores")
    p.set_defaults(func=run)


class TerminalProgress:
    """A line on a terminal, rewritten every ``period_s`` while the diagnosis runs: seconds so far
    and model runs done (a first diagnosis was silent for 30 s). Only when ``stream`` is a
    terminal: a log file, a pipe or ``--json``'s stdout never gets it. The line is cleared at the end."""

    def __init__(self, stream, what: str, period_s: float = 0.5):
        import threading

        self.stream, self.what, self.period_s = stream, what, period_s
        self.on = bool(getattr(stream, "isatty", lambda: False)())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="progress", daemon=True)
        self.lines = 0

    def text(self, elapsed_s: float) -> str:
        from rig.diagnose.evaluate import MODEL_RUNS_DONE

        runs = MODEL_RUNS_DONE[0] - self._runs0
        doing = f"{runs} model runs" if runs else "preparing the model (the first run in a while compiles it)"
        return f"{self.what}: {elapsed_s:.0f} s, {doing}"

    def _loop(self) -> None:
        import time

        t0 = time.monotonic()
        while not self._stop.wait(self.period_s):
            self.stream.write("\r\033[K" + self.text(time.monotonic() - t0))
            self.stream.flush()
            self.lines += 1

    def __enter__(self) -> "TerminalProgress":
        from rig.diagnose.evaluate import MODEL_RUNS_DONE

        self._runs0 = MODEL_RUNS_DONE[0]
        if self.on:
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.on:
            self._stop.set()
            self._thread.join()
            self.stream.write("\r\033[K")
            self.stream.flush()


def _human(d) -> str:
    out = [f"verdict: {d.verdict}"]
    for c in d.causes:
        out.append(f"cause: {c['cause']}")
        for name, v in c["parameters"].items():
            lo, hi = c["interval"][name]
            info = c["parameter_info"][name]
            out.append(f"  {name} ({info['symbol']}) = {v:.4g} {info['unit']}  95 % interval [{lo:.4g}, {hi:.4g}]")
    for a in d.ambiguous:
        out.append(f"ambiguous with (probability {a.get('probability') or 0:.2g}): " + ", ".join(
            f"{c['cause']} (" + ", ".join(f"{k} = {v:.4g}" for k, v in c["parameters"].items()) + ")" for c in a["causes"]))
    for o in d.outliers:
        out.append(f"outlier: {o['file']} ({o['frequency_hz']:g} Hz, {o['command_pct']:g} %, {o['valves']}): {o['why']}")
    for p in d.next_experiment:
        out.append(f"measure next: {p['frequency_hz']:g} Hz, {p['command_pct']:g} %, {p['valves']}: {p['why']}")
    for r in getattr(d, "next_reading", []):
        out.append(f"or read: {r['why']}")
    if getattr(d, "posterior", {}).get("odds"):
        out.append(f"probabilities (prior {d.posterior['prior']}): {d.posterior['odds']}")
    out.append(f"decision: {d.decision['rule']}")
    out.append(f"validated error reduction: {d.gain['error_reduction_pct']:.1f} %")
    if d.verdict in ("partly_explained", "unexplained"):
        out.append(f"still unexplained: {d.unexplained['text']}")
    out.append("")
    out.append(f"{'rank':>4}  {'cause':<18} {'value':>11} {'validated':>10} {'reduction':>10}  fit")
    for c in d.candidates:
        out.append(f"{c['rank']:>4}  {c['cause']:<18} {c['value']:>11.4g} {c['validated_error']:>10.3g} "
                   f"{c['validated_reduction_pct']:>9.1f}%  {c['fit']}")
    out.append("")
    out.append(d.summary)
    t = d.timing
    out.append("")
    out.append(f"time: {t['total_s']:.1f} s, {t['model_runs']} model runs in {t['batch_calls']} batch calls")
    return "\n".join(out)


def _save_model(d, args) -> None:
    """The diagnosis' fitted parameters as an overlay. With no cause named (``agrees``: the model
    needs none; ``unexplained``) there is nothing to save: said on stderr after the verdict, no
    file written (never an empty one), exit 0: the diagnosis itself is the answer."""
    from rig import __version__
    from rig.model.overlay import write_overlay

    if d.verdict not in ("explained", "partly_explained") or not d.causes:
        why = ("the baseline model agrees with the sweep: it needs no change" if d.verdict == "agrees"
               else f"the diagnosis ({d.verdict}) names no cause")
        print(f"rig diagnose: --save-model {args.save_model}: nothing to save, {why}; no file written", file=sys.stderr)
        return
    comments = [f"model overlay written by rig {__version__} diagnose {args.folder}",
                f"verdict {d.verdict}; causes: {', '.join(c['cause'] for c in d.causes)}; "
                f"validated error reduction {d.gain['error_reduction_pct']:.1f} %"]
    comments += [f"{k}: 95 % interval [{lo:.6g}, {hi:.6g}]" for k, (lo, hi) in d.interval.items()]
    path = write_overlay(args.save_model, d.parameters, comments)
    log.info("model overlay written to %s", path)


def run(args: argparse.Namespace) -> int:
    from rig.diagnose.diagnosis import diagnose
    from rig.diagnose.load import load_sweep
    from rig.model.params import load_params

    if not logging.getLogger().handlers:
        logging.basicConfig(stream=sys.stderr, level=logging.INFO, format="%(message)s")
    params = load_params(args.config)
    if args.summary is not None:
        return _run_summary(args, params)
    if args.folder is None:
        from rig.errors import ConfigError

        raise ConfigError("rig diagnose: give a sweep folder DIR or --summary FILE.csv")
    log.info("reading %s", args.folder)
    runs = load_sweep(args.folder)
    log.info("diagnosing %d runs", len(runs))
    with TerminalProgress(sys.stderr, f"diagnosing {len(runs)} runs"):
        d = diagnose(runs, params, causes=args.cause, cluster=args.cluster)
    log.info("verdict: %s, causes: %s (%.1f s)", d.verdict, ", ".join(c["cause"] for c in d.causes) or "none", d.timing["total_s"])
    if args.report:
        from rig.diagnose.report import write_report

        path = write_report(d, args.report, title=f"Diagnosis of {args.folder}")
        log.info("report written to %s", path)
    if args.json:
        sys.stdout.write(json.dumps(d.to_dict(), indent=2, allow_nan=False) + "\n")
    else:
        sys.stdout.write(_human(d) + "\n")
    sys.stdout.flush()  # the verdict first, then what --save-model did
    if args.save_model:
        _save_model(d, args)
    return 0


def _run_summary(args: argparse.Namespace, params) -> int:
    from rig.diagnose.summary import diagnose_summary, load_summary, render
    from rig.errors import ConfigError

    if args.folder is not None:
        raise ConfigError("rig diagnose: give either a sweep folder or --summary, not both")
    rows = load_summary(args.summary)
    log.info("fitting %d summary numbers from %s", len(rows), args.summary)
    d = diagnose_summary(rows, params)
    if args.json:
        sys.stdout.write(json.dumps(d, indent=2, allow_nan=False) + "\n")
    else:
        sys.stdout.write(render(d) + "\n")
    return 0
