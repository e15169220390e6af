"""Articulated replay, one message and two, in CPU seconds (each run a fresh process).

    .venv/bin/python bench/bench_articulated_split.py [--frames 1000000] [--base SRC]

Measures the fast path (``candrive replay``) on a one-message articulated log
(MACHINE_STATE every 20 ms) and on a two-message log of the same length (speed every
20 ms, joint angle every 50 ms: tests/data/articulated-split.yaml), and the reference
path on the two-message log; prints the CPU seconds, frames per CPU-second and the
ratios.  With ``--base SRC`` (another tree's ``src``, e.g. an unpacked ``git archive`` of
the commit before), the one-message fast path is also run on that code, in the same run,
so the two figures compare on one machine under one load.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import ROOT
from bench_replay import count_lines, measure, replay_args

from tests.logsynth import (
    art_log_lines,
    art_motion,
    art_split_events,
    art_split_log_lines,
    write_log,
)

ART_CFG = ROOT / "tests" / "data" / "articulated-seed.yaml"
SPLIT_CFG = ROOT / "tests" / "data" / "articulated-split.yaml"


def make_logs(tmp: Path, n: int) -> None:
    write_log(tmp / "one.log", art_log_lines(art_motion(3, round(n / 1.3), 200_000)))
    # 50 speed and 20 joint frames a second, and the same share of other traffic
    write_log(tmp / "two.log", art_split_log_lines(art_split_events(5, n / 1.2 / 70, 250_000)))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--base", type=Path, help="another tree's src/ for the one-message run")
    ap.add_argument("--make", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--runs", type=int, default=3, help="the best of this many runs each")
    args = ap.parse_args()
    if args.make:
        make_logs(Path(args.make[0]), int(args.make[1]))
        return
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), "--make", tmp, str(args.frames)],
            check=True,
        )
        one, two = Path(tmp) / "one.log", Path(tmp) / "two.log"
        n1, n2 = count_lines(one), count_lines(two)
        print(f"logs: one message {n1:,} lines, two messages {n2:,} lines (with other traffic)")

        def best(cfg: Path, log: Path, *extra: str) -> float:
            return min(
                measure(replay_args(cfg, log, "--json", *extra))[0] for _ in range(args.runs)
            )

        rows = []
        if args.base is not None:
            os.environ["PYTHONPATH"] = str(args.base.resolve())
            rows.append(("fast path, one message (--base)", best(ART_CFG, one), n1))
            del os.environ["PYTHONPATH"]
        c1 = best(ART_CFG, one)
        rows.append(("fast path, one message", c1, n1))
        rows.append(("fast path, two messages", best(SPLIT_CFG, two), n2))
        rows.append(("reference path, two messages", best(SPLIT_CFG, two, "--no-fast"), n2))
        for name, cpu, n in rows:
            per = cpu / n
            print(
                f"{name:34s} {cpu:6.2f} CPU-s  {n / cpu / 1e6:6.3f} M lines/CPU-s  "
                f"{per / (c1 / n1):5.2f}× one-message CPU per line"
            )


if __name__ == "__main__":
    main()
