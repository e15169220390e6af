"""``candrive calibrate umbmark`` and ``candrive calibrate fit``: odometry calibration.

``umbmark`` drives Borenstein & Feng's bidirectional square itself (go-to-pose, through
the daemon on the bus, or with ``--sim`` on the lockstep harness against a plant with
the given errors), takes the measured end errors (asked for after each run, read with
``--errors``, or in simulation the plant's truth), and prints E_d, E_b, the corrected
per-wheel steps and wheel separation, and E_max,syst before and predicted after.
``fit`` fits the geometry to a ground-truth trajectory by least squares on the replayed
log.  Both update the config with ``--write`` (comments kept) and print a JSON summary as
the last line with ``--json``; a result that means nothing is refused (exit 65, with the
reason) and never written.  See docs/calibrating.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from candrive.calibration.solve import (
    CCW,
    CW,
    CalibrationRefused,
    RunStats,
    UmbmarkResult,
    UmbRun,
    e_max_syst,
    integrate_counts,
    out_of_bounds,
    square_error,
    umbmark,
    umbmark_uncertainty,
)
from candrive.commands._common import (
    BusUnavailable,
    UsageError,
    add_common,
    one_line_errors,
)
from candrive.config import Config
from candrive.errors import ConfigError
from candrive.robot import KINDS_FACTS, Robot, load_config, load_robot

__all__ = [
    "MAX_PLANT_ERROR",
    "MAX_SIDE_M",
    "UMBMARK_BOUND",
    "UMBMARK_NOISE",
    "UMBMARK_UNEXPLAINED",
    "add_subparser",
    "predict_after",
    "run_fit",
    "run_umbmark",
]

UMBMARK_BOUND = 2.0  # a corrected value lies within [config / 2, config × 2]
# the error model must explain more than half of E_max,syst, unless what it leaves is
# below 1 % of the side (random errors in a few runs: their correction is small anyway)
UMBMARK_UNEXPLAINED = 0.5
UMBMARK_NOISE = 0.01
MAX_SIDE_M = 100.0  # UMBmark's square is a few metres (the paper's: 4 m)
MAX_PLANT_ERROR = 0.5  # --sim: relative radius, wheelbase and slip errors below this


def add_subparser(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "calibrate",
        help="odometry calibration: umbmark (drive the square) or fit (to a ground truth)",
        description="Calibrate the odometry: UMBmark (Borenstein & Feng 1996) or a fit.",
    )
    one_line_errors(p)
    sub = p.add_subparsers(dest="method", required=True, metavar="METHOD")

    u: argparse.ArgumentParser = sub.add_parser(
        "umbmark",
        help="drive the bidirectional square test, correct steps and wheel separation",
        description=(
            "Drive Borenstein & Feng's bidirectional square (through the daemon on the "
            "bus, or with --sim on the lockstep harness), take the runs' end errors "
            "(asked for after each run, from --errors, or in simulation the plant's "
            "truth), and correct the per-wheel steps and the wheel separation. A result "
            "beyond UMBmark's model is refused (exit 65). See docs/calibrating.md."
        ),
    )
    add_common(u)
    u.add_argument(
        "--side",
        type=float,
        metavar="M",
        help=f"square side, m (4; at most {MAX_SIDE_M:g}); with --errors, the file's own",
    )
    u.add_argument("--runs", type=int, default=5, metavar="N", help="runs each way (5)")
    u.add_argument(
        "--errors",
        type=Path,
        metavar="FILE.csv",
        help="do not drive: read the runs' errors (direction,error_x_m,error_y_m,side_m)",
    )
    u.add_argument("--save-errors", type=Path, metavar="FILE.csv", help="write the runs' errors")
    u.add_argument("--sim", action="store_true", help="the lockstep harness, not the bus")
    for option, what in (
        ("--radius-error-left", "the left wheel's relative radius error, e.g. 0.01"),
        ("--radius-error-right", "the right wheel's"),
        ("--wheelbase-error", "the relative wheel-separation error, e.g. 0.02"),
        ("--slip", "relative random slip, e.g. 0.01"),
    ):
        u.add_argument(option, type=float, default=0.0, metavar="E", help=f"--sim: {what}")
    u.add_argument(
        "--plant-wheel-separation",
        type=float,
        metavar="M",
        help="--sim: the plant's nominal l (default robot.wheel_separation_m; the true one "
        "is this × (1 + --wheelbase-error)), to re-run the same robot with a calibrated config",
    )
    u.add_argument("--write", action="store_true", help="update the config file")
    u.add_argument("--json", action="store_true", help="a JSON summary on the last line")
    u.set_defaults(func=run_umbmark)

    f: argparse.ArgumentParser = sub.add_parser(
        "fit",
        help="least-squares fit of the geometry to a ground-truth trajectory",
        description=(
            "Fit the per-wheel steps and wheel separation (differential, skid-steer) or "
            "front_length_m, rear_length_m and speed_scale (articulated) to a ground truth "
            "(timestamp,x,y,theta on the log's time base) by least squares on the "
            "replayed log, aligned to the truth in windows of a few seconds. A fit that "
            "means nothing is refused (exit 65) and never written. See "
            "docs/calibrating.md."
        ),
    )
    add_common(f, bus=False)
    f.add_argument(
        "logs", nargs="+", type=Path, metavar="LOG", help="CAN logs (any format replay reads)"
    )
    f.add_argument("--truth", type=Path, required=True, metavar="FILE.csv", help="the truth")
    f.add_argument("--write", action="store_true", help="update the config file")
    f.add_argument("--json", action="store_true", help="a JSON summary on the last line")
    f.set_defaults(func=run_fit)


def _to_stderr(*a: Any, **k: Any) -> None:
    print(*a, file=sys.stderr, **k)


def _finite_in(name: str, value: float, lo: float, hi: float, *, open_lo: bool = False) -> None:
    ok = math.isfinite(value) and (lo < value if open_lo else lo <= value) and value <= hi
    if not ok:
        left = "(" if open_lo else "["
        raise UsageError(f"{name} must be a number in {left}{lo:g}, {hi:g}], got {value}")


# ---------------------------------------------------------------------- umbmark
def _check_umbmark_options(args: argparse.Namespace) -> None:
    """``calibrate umbmark``'s options in range and not contradicting each other, before
    anything is driven (exit 2 otherwise)."""
    if args.side is not None:
        _finite_in("--side", args.side, 0.0, MAX_SIDE_M, open_lo=True)
    if not 1 <= args.runs <= 1000:
        raise UsageError(f"--runs must be from 1 to 1000, got {args.runs}")
    if args.errors is not None and args.sim:
        raise UsageError("--errors reads the runs' errors instead of driving: not with --sim")
    if args.errors is not None and args.save_errors is not None:
        raise UsageError("--save-errors keeps the errors of runs driven now: not with --errors")
    e = MAX_PLANT_ERROR
    for name, v in (
        ("--radius-error-left", args.radius_error_left),
        ("--radius-error-right", args.radius_error_right),
        ("--wheelbase-error", args.wheelbase_error),
    ):
        _finite_in(name, v, -e, e)
    _finite_in("--slip", args.slip, 0.0, e)
    if args.save_errors is not None:  # fail before the runs, not after them
        _check_writable(args.save_errors, "--save-errors")
    if args.plant_wheel_separation is not None:
        _finite_in(
            "--plant-wheel-separation", args.plant_wheel_separation, 0.0, 100.0, open_lo=True
        )


def _umbmark_json(
    fitted: dict[str, float],
    unc: tuple[float, ...] | None,
    stats: RunStats,
    after: RunStats,
    res: UmbmarkResult,
    e_before: float,
    e_after: float,
    side: float,
    refused: list[str],
) -> None:
    """``calibrate umbmark --json``: the fit, the errors before and after, and why it was
    refused (null when it was not)."""
    from candrive.calibration.facts import UMBMARK_KEYS

    print(
        json.dumps(
            {
                "fitted": fitted,
                "uncertainty": None if unc is None else dict(zip(UMBMARK_KEYS, unc, strict=True)),
                "residual_before_m": stats.rms(),
                "residual_after_m": after.rms(),
                "e_d": res.e_d,
                "e_b": res.e_b,
                "e_max_syst_before_m": e_before,
                "e_max_syst_after_m": e_after,
                "alpha_rad": res.alpha_rad,
                "beta_rad": res.beta_rad,
                "side_m": side,
                "runs": stats.runs,
                "refused": refused or None,
            }
        )
    )


def run_umbmark(args: argparse.Namespace) -> int:
    from candrive.calibration.facts import UMBMARK_KEYS, facts_for
    from candrive.calibration.files import read_errors, write_errors

    _check_umbmark_options(args)
    cfg = load_config(args.config)
    robot = load_robot(cfg)
    facts = facts_for(cfg, robot)
    if not facts.umbmark:
        raise UsageError(
            f"UMBmark calibrates wheels and their separation; for a {facts.kind_name} robot "
            "use candrive calibrate fit"
        )
    r = cfg.robot
    sl, sr = r.steps_m
    say = print if not args.json else _to_stderr
    runs: list[UmbRun] | None = None
    records = None
    if args.errors is not None:
        ef = read_errors(args.errors)
        side = _errors_side(args, ef.side_m)
        stats, shown = ef.stats, list(ef.first)
        where = f"errors from {args.errors}"
        if stats.max_m > 4.0 * side:
            raise CalibrationRefused(
                f"a run's error ({stats.max_m:.4g} m) is more than the square's perimeter "
                f"({4 * side:g} m): not an odometry error UMBmark models (metres? --side?)",
                file=args.errors,
            )
    else:
        side = 4.0 if args.side is None else args.side
        runs, records, where = _drive(args, cfg, robot, facts, side, say)
        if runs is None:
            return 1
        stats, shown = RunStats.of(runs), runs
    if args.save_errors is not None and runs is not None:
        write_errors(args.save_errors, runs, side)
    before_values = dict(zip(UMBMARK_KEYS, (sl, sr, r.wheel_separation_m), strict=True))
    try:
        res = umbmark(stats, side, r.wheel_separation_m, sl, sr)
    except ValueError as err:
        raise CalibrationRefused(f"not written: {err}", file=args.errors) from None
    fitted = dict(
        zip(
            UMBMARK_KEYS,
            (res.meters_per_count_left, res.meters_per_count_right, res.wheel_separation_m),
            strict=True,
        )
    )
    after = predict_after(
        stats, runs, records, res, sl, sr, r.wheel_separation_m, facts.counts_per_side
    )
    e_before, e_after = e_max_syst(stats), e_max_syst(after)
    unc = umbmark_uncertainty(stats, side, r.wheel_separation_m, sl, sr)
    _report_umbmark(say, cfg, side, where, stats, shown, res, e_before, e_after, records)
    refused = out_of_bounds(before_values, fitted, UMBMARK_BOUND)
    left = res.model_residual_m
    if left > UMBMARK_UNEXPLAINED * e_before and left > UMBMARK_NOISE * side:
        refused.append(
            f"the error model leaves {res.model_residual_m:.4g} m of the centroids "
            f"unexplained (E_max,syst {e_before:.4g} m): these errors are not the two "
            "systematic ones UMBmark corrects (mixed up directions or axes?)"
        )
    if args.json:
        _umbmark_json(fitted, unc, stats, after, res, e_before, e_after, side, refused)
    if refused:
        raise CalibrationRefused(
            "not written: "
            + "; ".join(refused)
            + " (the errors are beyond UMBmark's model of small systematic errors)",
            file=args.errors,
        )
    if args.write:
        _write(say, cfg, fitted)
    return 0


def _check_writable(path: Path, option: str) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise UsageError(f"{option}: cannot write in {parent}")
    if path.exists() and not path.is_file():
        raise UsageError(f"{option}: not a regular file: {path}")


def _errors_side(args: argparse.Namespace, recorded: float | None) -> float:
    if recorded is None:
        if args.side is None:
            raise UsageError(
                f"{args.errors} does not record the square's side (no side_m column): give --side M"
            )
        return float(args.side)
    if args.side is not None and args.side != recorded:
        raise UsageError(
            f"--side {args.side:g} differs from the side {recorded:g} m {args.errors} records"
        )
    return recorded


def _drive(
    args: argparse.Namespace, cfg: Config, robot: Robot, facts: Any, side: float, say: Any
) -> tuple[Any, Any, str]:
    from candrive.calibration.umbmark_drive import RunRecord

    records: list[RunRecord] = []
    runs: list[UmbRun] = []
    order = [CW] * args.runs + [CCW] * args.runs
    if args.sim:
        import dataclasses

        from candrive.calibration.umbmark_drive import lockstep_run
        from candrive.sim.parts import Imperfections, sim_part

        # the kind's plant of the nominal robot: the config's nominal step (not the
        # per-wheel steps a calibration wrote: re-running a calibrated config must drive
        # the same robot) and its separation, or the one given
        r = cfg.robot
        nominal = dataclasses.replace(
            r,
            meters_per_count_left=None,
            meters_per_count_right=None,
            wheel_separation_m=(
                r.wheel_separation_m
                if args.plant_wheel_separation is None
                else args.plant_wheel_separation
            ),
        )
        plant = sim_part(robot.facts.name).plant_params(
            dataclasses.replace(cfg, robot=nominal),
            robot.roles,
            Imperfections(
                latency_s=0.02,
                tau_s=0.02,
                max_accel_mps2=3.0,
                radius_error_left=args.radius_error_left,
                radius_error_right=args.radius_error_right,
                wheelbase_error=args.wheelbase_error,
                slip_std=args.slip,
                counter_start=2**31 - 10_000,
                jitter_s=0.0005,  # each run a little different, as on a real robot
                step_s=0.002,
            ),
        )
        # the square's sides must fit in one phase
        ctl = dataclasses.replace(
            cfg.control, phase_timeout_s=max(cfg.control.phase_timeout_s, 10.0 * side)
        )
        simcfg = dataclasses.replace(cfg, control=ctl)
        t0 = time.monotonic()
        for i, d in enumerate(order):
            rec = lockstep_run(simcfg, plant, side, d, seed=i + 1)
            if not rec.ok or rec.truth_end is None:
                say(f"run {i + 1} ({d}) failed: {rec.why}")
                return None, None, ""
            records.append(rec)
            o, t = rec.odometry_end, rec.truth_end
            runs.append(UmbRun(d, t.x - o.x, t.y - o.y))
            _to_stderr(
                f"candrive calibrate: run {i + 1}/{len(order)} ({d}): error "
                f"({t.x - o.x:.4f}, {t.y - o.y:.4f}) m  [{time.monotonic() - t0:.1f} s]"
            )
        return runs, records, "the lockstep harness (errors from the plant's truth)"

    from candrive.calibration.umbmark_drive import bus_run
    from candrive.commands._common import open_client

    with open_client(args) as client:
        for i, d in enumerate(order):
            _ask(
                f"run {i + 1}/{len(order)} ({d}): place the robot on the start mark, "
                "facing +x, and press Enter: "
            )
            try:
                rec = bus_run(client, facts, side, d)
            except OSError as e:
                raise BusUnavailable(f"bus {client.interface}/{client.channel}: {e}") from None
            if not rec.ok:
                say(f"run {i + 1} ({d}) failed: {rec.why}")
                return None, None, ""
            o = rec.odometry_end
            say(f"run {i + 1} ({d}): the odometry says it stopped at {o.x:.4f}, {o.y:.4f} m")
            mx, my = _ask_xy(
                f"run {i + 1} ({d}): where did it stop? x,y in m from the start mark "
                "(x forward at the start, y left): ",
                4.0 * side,
            )
            records.append(rec)
            runs.append(UmbRun(d, mx - o.x, my - o.y))
        return runs, records, f"the bus {client.interface}/{client.channel}"


def _ask(prompt: str) -> str:
    sys.stderr.write(prompt)
    sys.stderr.flush()
    line = sys.stdin.readline()
    if not line:
        raise UsageError("no input (stdin closed): give the errors with --errors FILE.csv")
    return line.strip()


def _ask_xy(prompt: str, within_m: float) -> tuple[float, float]:
    """Two numbers x,y at most ``within_m`` from the start mark (the square's
    perimeter: no run of the square can end farther away)."""
    for _ in range(3):
        text = _ask(prompt)
        try:
            x, y = (float(v) for v in text.split(","))
        except ValueError:
            sys.stderr.write(f"  not two numbers x,y: {text!r}\n")
            continue
        if math.isfinite(x) and math.isfinite(y) and math.hypot(x, y) <= within_m:
            return x, y
        sys.stderr.write(
            f"  not a place the robot can have stopped (within {within_m:g} m of the "
            f"start mark): {text!r}\n"
        )
    raise UsageError("no valid measurement after three tries")


def predict_after(
    stats: RunStats,
    runs: list[UmbRun] | None,
    records: Any,
    res: UmbmarkResult,
    sl: float,
    sr: float,
    l: float,
    counts_per_side: int = 1,
) -> RunStats:
    """Each run's error had the odometry used the corrected values: the recorded counts
    re-integrated both ways (their difference moves the odometry's end; the true end
    stays); without recorded counts, what the error model leaves unexplained.  A side's
    count that sums ``counts_per_side`` wheels' counters steps 1/n of a wheel's step."""
    if records is not None and runs is not None:
        out = RunStats()
        k = counts_per_side
        for run, rec in zip(runs, records, strict=True):
            a = integrate_counts(rec.counts_l, rec.counts_r, sl / k, sr / k, l)
            b = integrate_counts(
                rec.counts_l,
                rec.counts_r,
                res.meters_per_count_left / k,
                res.meters_per_count_right / k,
                res.wheel_separation_m,
            )
            out.add(UmbRun(run.direction, run.error_x_m + a.x - b.x, run.error_y_m + a.y - b.y))
        return out
    m_cw = square_error(res.alpha_rad, res.beta_rad, res.side_m, CW)
    m_ccw = square_error(res.alpha_rad, res.beta_rad, res.side_m, CCW)
    return stats.shifted((m_cw.x, m_cw.y), (m_ccw.x, m_ccw.y))


def _report_umbmark(
    say: Any,
    cfg: Config,
    side: float,
    where: str,
    stats: RunStats,
    shown: list[UmbRun],
    res: UmbmarkResult,
    before: float,
    after: float,
    records: Any,
) -> None:
    r = cfg.robot
    sl, sr = r.steps_m
    say(f"UMBmark: {side:g} m square, {stats.cw.n} cw + {stats.ccw.n} ccw runs, on {where}")
    say("  run  dir   error x m   error y m")
    for i, run in enumerate(shown, 1):
        say(f"  {i:3d}  {run.direction:3s}  {run.error_x_m:10.4f}  {run.error_y_m:10.4f}")
    if stats.runs > len(shown):
        say(f"  … and {stats.runs - len(shown)} more")
    cw, ccw = res.centroid_cw, res.centroid_ccw
    say(f"  centroids: cw ({cw[0]:.4f}, {cw[1]:.4f}) m, ccw ({ccw[0]:.4f}, {ccw[1]:.4f}) m")
    say(
        f"  α = {res.alpha_rad:.5f} rad, β = {res.beta_rad:.5f} rad (the paper's first order, "
        f"from x: {res.alpha_first_order_rad:.5f}, {res.beta_first_order_rad:.5f})"
    )
    say(f"  E_d = D_R/D_L = {res.e_d:.6f}   E_b = b_actual/b_nominal = {res.e_b:.6f}")
    say("  corrected (c_L = 2/(E_d+1), c_R = 2/(1/E_d+1), l' = E_b·l):")
    for key, old, new in (
        ("robot.meters_per_count_left", sl, res.meters_per_count_left),
        ("robot.meters_per_count_right", sr, res.meters_per_count_right),
        ("robot.wheel_separation_m", r.wheel_separation_m, res.wheel_separation_m),
    ):
        say(f"    {key:30s} {old:.8g} → {new:.8g}  ({(new / old - 1) * 100:+.3f} %)")
    how = "re-integrating the runs' counts" if records is not None else "the error model"
    say(
        f"  E_max,syst: {before:.4f} m before, {after:.4f} m predicted after ({how}): "
        + _gain(before, after)
    )


def _gain(before: float, after: float) -> str:
    if before == 0.0:
        return "no systematic error measured"
    if after <= 1e-12 * before:
        return "all of it explained"
    return f"{before / after:.1f}× smaller"


def _write(say: Any, cfg: Config, fitted: dict[str, float]) -> None:
    from candrive.config.edit import update_section
    from candrive.config.file import parse_config
    from candrive.shell import outfile

    path = cfg.path
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read: {e}", file=path) from None
    try:
        new, changes = update_section(text, "robot", fitted)
    except ValueError as e:
        raise ConfigError(f"cannot update: {e}", file=path) from None
    parse_config(new, path, os.environ, KINDS_FACTS)  # what we write must load
    try:
        outfile.replace(path, new.encode("utf-8"))
    except OSError as e:
        raise ConfigError(f"cannot write: {e.strerror or e}", file=path) from None
    for key, old, value in changes:
        say(f"wrote {path}: robot.{key}: {old if old is not None else '(default)'} → {value}")


# ---------------------------------------------------------------------- fit
def run_fit(args: argparse.Namespace) -> int:
    from candrive.calibration.fitlog import WINDOW_S, fit_log, read_logs

    cfg = load_config(args.config)
    robot = load_robot(cfg, cached=True)
    say = print if not args.json else _to_stderr
    logs = read_logs(cfg, robot, args.logs, progress=sys.stderr.isatty())
    res = fit_log(cfg, robot, logs, args.truth)
    kept = "all used" if logs.stride == 1 else f"1 in {logs.stride} used (memory bound)"
    pct = 100.0 * res.covered_s / res.log_s if res.log_s > 0 else 100.0
    say(
        f"fit: {len(args.logs)} log(s), {logs.frames} feedback frames ({kept}), "
        f"{res.log_s:.1f} s; the truth covers {res.covered_s:.1f} s of it ({pct:.1f} %)"
    )
    state = "converged" if res.fit.converged else "NOT converged"
    say(
        f"  {res.points} truth samples in {res.windows} windows of {WINDOW_S:g} s "
        f"({res.window_span_s:.1f} s), {res.fit.iterations} iterations, {state}"
    )
    for k in res.keys:
        old, new, u = res.before[k], res.fitted[k], res.uncertainty[k]
        sigma = f"± {u:.2g}" if math.isfinite(u) else "± ∞ (unobservable)"
        say(f"  robot.{k:24s} {old:.8g} → {new:.8g} {sigma}  ({(new / old - 1) * 100:+.3f} %)")
    say(
        f"  time offset: the odometry lags the truth by {res.time_offset_s * 1e3:.2f} ms "
        f"± {res.time_offset_sigma_s * 1e3:.2g} ms (fitted, not written)"
    )
    say(
        f"  residual (RMS position error, aligned in {WINDOW_S:g} s windows): "
        f"{res.residual_before_m:.4f} m before, {res.residual_after_m:.4f} m after "
        f"(RMS motion {res.motion_m:.3f} m)"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "fitted": res.fitted,
                    # JSON has no infinity: an unobservable value's uncertainty is null
                    "uncertainty": {
                        k: (u if math.isfinite(u) else None) for k, u in res.uncertainty.items()
                    },
                    "unobservable": res.unobservable,
                    "residual_before_m": res.residual_before_m,
                    "residual_after_m": res.residual_after_m,
                    "time_offset_s": res.time_offset_s,
                    "converged": res.fit.converged,
                    "iterations": res.fit.iterations,
                    "points": res.points,
                    "windows": res.windows,
                    "log_s": res.log_s,
                    "covered_s": res.covered_s,
                    "frames": logs.frames,
                    "frames_used": logs.kept,
                    "refused": res.refusals or None,
                }
            )
        )
    if res.refusals:
        raise CalibrationRefused("not written: " + "; ".join(res.refusals), file=args.truth)
    if args.write:
        _write(say, cfg, res.fitted)
    return 0
