"""``kkl-fdi`` command line.

    kkl-fdi detect INPUT.csv -o OUTPUT.csv [--model DIR]     residuals and FDI decisions for a record
    kkl-fdi simulate --case a -o FILE.csv [--model DIR]      a Fig. 2 case as an input CSV
    kkl-fdi simulate --fault kind=bias,sensor=2,onset=5 -o FILE.csv
    kkl-fdi info                                             where the artefacts are

Input CSV: header ``t,y1,…,y{n_y}``, one row per sample, t strictly increasing with the spacing the
model was trained for. Output CSV: ``t, r1..r{n_y}, dr1..dr{n_y}, detected, isolated1..isolated{n_y}``.
``detect`` prints one JSON object ``{"detected_at": s|null, "isolated": {"<sensor>": s, …}}``.
Errors are one line on stderr and exit status 2; nothing is written to OUTPUT on error.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

import numpy as np


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


def _model_dir(arg) -> Path:
    from . import pipeline
    if arg:
        d = Path(arg)
        if not (d / "config.json").exists():
            raise CLIError(f"--model: {d} holds no observer (config.json missing)")
        return d
    try:
        return pipeline.observer_dir(pipeline.default_variant())
    except FileNotFoundError as e:
        raise CLIError(f"--model: no default observer; build the book first (make book): {e}") from None


def _load(model_dir: Path):
    from .observer import KKLObserver
    try:
        return KKLObserver.load(model_dir)
    except (FileNotFoundError, ValueError, KeyError) as e:
        raise CLIError(f"--model: cannot load the observer in {model_dir}: {e}") from None


def read_record(path: Path, n_y: int, dt_model: float | None, rtol: float = 1e-3):
    """Parse and validate an input CSV; returns (t, y). Raises CLIError naming the file and line."""
    p = Path(path)
    if not p.exists():
        raise CLIError(f"INPUT: {p} does not exist")
    text = p.read_text()
    if not text.strip():
        raise CLIError(f"INPUT: {p} is empty")
    rows = list(csv.reader(io.StringIO(text)))
    header = [h.strip() for h in rows[0]]
    expected = ["t"] + [f"y{i}" for i in range(1, n_y + 1)]
    if header != expected:
        missing = [c for c in expected if c not in header]
        extra = [c for c in header if c not in expected]
        what = "; ".join(s for s in (f"missing column(s) {missing}" if missing else "",
                                     f"unexpected column(s) {extra}" if extra else "",
                                     "columns out of order" if not missing and not extra else "") if s)
        raise CLIError(f"INPUT: {p} header must be {','.join(expected)}: {what}")
    data = []
    for ln, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(expected):
            raise CLIError(f"INPUT: {p} line {ln}: expected {len(expected)} values, got {len(row)}")
        vals = []
        for name, c in zip(expected, row):
            try:
                vals.append(float(c))
            except ValueError:
                raise CLIError(f"INPUT: {p} line {ln}, column {name}: {c.strip()!r} is not a number") from None
        data.append(vals)
    if len(data) < 2:
        raise CLIError(f"INPUT: {p} needs at least 2 samples, got {len(data)}")
    arr = np.asarray(data)
    t, y = arr[:, 0], arr[:, 1:]
    if not np.all(np.isfinite(t)):
        raise CLIError(f"INPUT: {p} column t holds a non-finite value")
    d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.flatnonzero(d <= 0)[0]) + 3
        raise CLIError(f"INPUT: {p} line {k}: t must be strictly increasing")
    if dt_model is not None:
        bad = np.abs(d - dt_model) > rtol * dt_model
        if bad.any():
            k = int(np.flatnonzero(bad)[0]) + 3
            raise CLIError(f"INPUT: {p} line {k}: sample spacing {d[k - 3]:.6g} s differs from the model's "
                           f"dt = {dt_model:.6g} s (tolerance {rtol:g} relative)")
    if not np.all(np.isfinite(y)):
        raise CLIError(f"INPUT: {p} holds NaN or infinite measurements; the whole-record detector needs "
                       "complete data")
    return t, y


def _atomic_csv(path: Path, header, rows: np.ndarray, fmt) -> None:
    from .artifacts import atomic_write_bytes
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, rows, delimiter=",", fmt=fmt)
    atomic_write_bytes(Path(path), buf.getvalue().encode())


def cmd_detect(a) -> int:
    from .fdi import Detector
    model = _model_dir(a.model)
    obs = _load(model)
    from .bounds import thresholds_path
    for section, nb in (("detection", "04_bounds"), ("isolation", "05_isolation")):
        if not thresholds_path(model, section).exists():
            raise CLIError(f"--model: {model} has no {thresholds_path(model, section).name}; run "
                           f"notebooks/{nb}.ipynb for it")
    try:
        det = Detector.from_thresholds(obs, model, a.detection, a.isolation)
    except (ValueError, FileNotFoundError) as e:
        raise CLIError(str(e)) from None
    t, y = read_record(a.input, obs.system.n_y, obs.meta.get("dt"))
    res = det.run(t, y)
    n = obs.system.n_y
    header = (["t"] + [f"r{i}" for i in range(1, n + 1)] + [f"dr{i}" for i in range(1, n + 1)] + ["detected"]
              + [f"isolated{i}" for i in range(1, n + 1)])
    rows = np.column_stack([t, res.r, res.dr, res.detected.astype(int), res.isolated.astype(int)])
    fmt = ["%.9g"] * (1 + 2 * n) + ["%d"] * (1 + n)
    _atomic_csv(a.output, header, rows, fmt)
    print(json.dumps(res.summary()))
    return 0


def _parse_fault(text: str) -> dict:
    out = {}
    for part in text.split(","):
        if "=" not in part:
            raise CLIError(f"--fault: expected key=value pairs, got {part!r}")
        k, v = (s.strip() for s in part.split("=", 1))
        if k == "kind":
            out[k] = v
        elif k in ("sensor", "seed"):
            try:
                out[k] = int(v)
            except ValueError:
                raise CLIError(f"--fault: {k} must be an integer, got {v!r}") from None
        elif k in ("onset", "magnitude", "rate", "frequency"):
            try:
                out[k] = float(v)
            except ValueError:
                raise CLIError(f"--fault: {k} must be a number, got {v!r}") from None
        else:
            raise CLIError(f"--fault: unknown key {k!r} (kind, sensor, onset, magnitude, rate, frequency, seed)")
    return out


def cmd_simulate(a) -> int:
    from .faults import FIG2_CASES, make_faults
    from .scenario import simulate_case
    if (a.case is None) == (not a.fault):
        raise CLIError("simulate: give either --case or at least one --fault")
    if a.case is not None:
        if a.case not in FIG2_CASES:
            raise CLIError(f"--case: unknown case {a.case!r}; choose one of {sorted(FIG2_CASES)}")
        spec = FIG2_CASES[a.case]["faults"]
    else:
        spec = [_parse_fault(f) for f in a.fault]
    try:
        faults = make_faults(spec)
    except (TypeError, ValueError) as e:
        raise CLIError(f"--fault: {e}") from None
    if a.sigma < 0:
        raise CLIError(f"--sigma: must be ≥ 0, got {a.sigma}")
    obs = _load(_model_dir(a.model))
    try:
        sim = simulate_case(obs.system, obs.design, faults, sigma=a.sigma, seed=a.seed, t_end=a.t_end,
                            dt=obs.meta.get("dt"))
    except ValueError as e:
        raise CLIError(str(e)) from None
    n = obs.system.n_y
    _atomic_csv(a.output, ["t"] + [f"y{i}" for i in range(1, n + 1)], np.column_stack([sim["t"], sim["y"]]),
                "%.12g")
    print(json.dumps({"output": str(a.output), "samples": int(sim["t"].size),
                      "faults": [f.to_dict() for f in faults]}))
    return 0


def cmd_info(a) -> int:
    from . import pipeline
    from .artifacts import artifacts_dir
    out = {"artifacts": str(artifacts_dir(a.artifacts))}
    try:
        out["default_observer"] = pipeline.default_variant(a.artifacts)
    except FileNotFoundError as e:
        out["default_observer"] = None
        out["note"] = str(e)
    print(json.dumps(out))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="kkl-fdi", description="Sensor FDI with neural KKL observers")
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("detect", help="residuals and FDI decisions for a CSV of measurements")
    d.add_argument("input", type=Path)
    d.add_argument("-o", "--output", type=Path, required=True)
    d.add_argument("--model", help="observer folder (default: the observer the book build trained)")
    d.add_argument("--detection", default="tau_empirical", help="τ key in thresholds_detection.json (tau_empirical, "
                   "tau_printed, tau)")
    d.add_argument("--isolation", default="r_delta", help="r_Δ key (r_delta = the default rule, r_delta_paper, …)")
    d.set_defaults(fn=cmd_detect)
    s = sub.add_parser("simulate", help="write an input CSV for a Fig. 2 case or a fault specification")
    s.add_argument("--case", help="a Fig. 2 case: a, b, c, d or e")
    s.add_argument("--fault", action="append", default=[], help="kind=...,sensor=...,onset=...,magnitude=...")
    s.add_argument("-o", "--output", type=Path, required=True)
    s.add_argument("--model")
    s.add_argument("--sigma", type=float, default=0.02, help="std of process and measurement noise")
    s.add_argument("--seed", type=int, default=0, help="noise seed and choice of initial condition")
    s.add_argument("--t-end", type=float, default=30.0)
    s.set_defaults(fn=cmd_simulate)
    i = sub.add_parser("info", help="where artefacts live and which observer is the default")
    i.add_argument("--artifacts")
    i.set_defaults(fn=cmd_info)
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return a.fn(a)
    except CLIError as e:
        print(f"kkl-fdi: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
