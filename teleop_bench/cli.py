"""``teleop-bench [CASES.json] [--out DIR] [--no-plots] [--workers N] [--check]``.

Runs the paper matrix (and the robustness rows) by default, writes ``DIR/results.json``,
``DIR/report.md`` and one PNG per scenario and delay, and prints the table. A bad case file exits
2 with a message naming the case and the field.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from tqdm import tqdm

from teleop_bench.cases import CaseError, CaseSpec, default_cases, load_cases
from teleop_bench.claims import evaluate
from teleop_bench.report import (
    CaseResult,
    claims_section,
    report_markdown,
    results_document,
    table,
    write_results,
)
from teleop_bench.run import default_workers, run_cases, total_steps
from teleop_runtime.closing import finish


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleop-bench run", description=__doc__.split("\n\n")[1])
    p.add_argument("cases", nargs="?", type=Path, help="case file (default: the paper matrix)")
    p.add_argument("--out", type=Path, default=Path("bench-out"), help="output directory")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots (for sweeps)")
    p.add_argument("--workers", type=int, default=default_workers(), help="worker processes")
    p.add_argument("--check", action="store_true", help="exit 1 when a claim does not hold")
    return p


def run(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.workers < 1:
        print("teleop-bench: --workers must be at least 1", file=sys.stderr)
        return 2
    try:
        specs: list[CaseSpec] = load_cases(args.cases) if args.cases else default_cases()
    except CaseError as exc:
        print(f"teleop-bench: {exc}", file=sys.stderr)
        return 2
    cases = [s.to_core() for s in specs]
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    with tqdm(
        total=total_steps(cases, args.workers),
        unit="step",
        unit_scale=True,
        file=sys.stderr,
        disable=None,
        desc="simulating",
    ) as bar:
        outcomes, walls, sim_wall = run_cases(cases, args.workers, bar.update)
    results = [CaseResult(s, o, w) for s, o, w in zip(specs, outcomes, walls, strict=True)]
    claims = evaluate(outcomes)
    plots: list[str] = []
    if not args.no_plots:
        from teleop_bench.plots import groups, plot_group  # matplotlib: slow to import

        for stem, members in tqdm(
            groups(outcomes).items(), desc="plotting", file=sys.stderr, disable=None
        ):
            plot_group(members, out / f"{stem}.png")
            plots.append(f"{stem}.png")
    command = "teleop-bench " + " ".join(argv) if argv else "teleop-bench"
    write_results(out / "results.json", results_document(results, claims, sim_wall))
    (out / "report.md").write_text(
        report_markdown(results, claims, sim_wall, plots, command), encoding="utf-8"
    )
    print(table(results))
    print(claims_section(claims))
    print(f"report: {out.resolve() / 'report.md'}")
    if args.check and any(c.passed is False for c in claims):
        return 1
    return 0


USAGE = """usage: teleop-bench {run,live,tick,floor,flood,fleet} ...

  teleop-bench run [CASES.json] [--out DIR] ...   the paper matrix or a case file (simulated)
  teleop-bench live [--duration S] ...            the live benchmark: station and vehicle over zenoh
  teleop-bench tick [--ticks N] ...               one live tick's cost, in process (no zenoh)
  teleop-bench floor [--duration S] ...           the live traffic over zenoh alone: its CPU
  teleop-bench flood URL RATE SECONDS [CONNS]     a REST flood of the station (used by live)
  teleop-bench fleet --cars N [N ...] ...         N cars and stations through a zenoh router

A bare ``teleop-bench [CASES.json] [--out DIR]`` is ``teleop-bench run``."""


def main(argv: Sequence[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    sub = args[0] if args else ""
    if sub in ("-h", "--help"):
        print(USAGE)
        raise SystemExit(0)
    if sub == "live":
        from teleop_bench.live import main as live_main

        raise SystemExit(live_main(args[1:]))
    if sub == "tick":
        from teleop_bench.tick import main as tick_main

        raise SystemExit(tick_main(args[1:]))
    if sub == "floor":
        from teleop_bench.floor import main as floor_main

        raise SystemExit(floor_main(args[1:]))
    if sub == "flood":
        from teleop_bench.flood import main as flood_main

        raise SystemExit(flood_main(args[1:]))
    if sub == "fleet":
        from teleop_bench.fleet import main as fleet_main

        raise SystemExit(fleet_main(args[1:]))
    if sub == "run":
        args = args[1:]
    raise SystemExit(run(args))


def entry() -> NoReturn:
    """The command line's entry point: :func:`main`, then the process ends with its exit code
    without the interpreter's finalization (:func:`~teleop_runtime.closing.finish`; the live
    and fleet benches hold zenoh sessions of their own)."""
    try:
        main()
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            finish(exc.code or 0)
        raise  # a message for the interpreter to print (exit code 1)
    finish(0)
