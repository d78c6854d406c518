"""The key numbers of the paper reproduction, pinned in ``tests/data/paper_metrics.json``.

``ppc-cosim paper --out DIR`` writes, among its tables, ``DIR/metrics.csv`` (Examples 1-2, one row per run) and
one results folder per Example 3 scenario, each with a ``metrics.json`` (per joint) and a ``metadata.json`` (the
number of samples). This module reads the key
numbers from such a folder, writes them as the pinned file, and compares a fresh folder with the pinned file;
``tests/test_paper_examples.py::test_paper_command_writes_figures_and_tables`` does the comparison on its own run.

Regenerate the pinned values (after a change that is meant to move the results), from the repository root::

    make pin-metrics

which runs ``ppc-cosim paper --out build/pin-metrics`` and then ``python -m tests.paper_metrics
build/pin-metrics``. ``python -m tests.paper_metrics DIR --check`` compares DIR with the pinned file instead.

What is pinned
--------------
* Examples 1-2, per run (key ``group / run``): IAE, TV_u, max_abs_e, inside_fraction (null for the run without a
  funnel) and the number of samples the metrics cover (fewer for a run that diverged), at full precision from
  ``metrics.csv``.
* Example 3, per controller and joint (key ``controller / joint``): RMS_e, max_abs_e (deg), IAE (deg s),
  inside_fraction and the number of samples, at full precision from the scenario's ``metrics.json``.

Tolerances (:func:`check_paper_metrics`)
-----------------------------------------
The runs are deterministic: with the same toolchain (the C compiler of the native FMUs, CasADi, numpy, libm)
they give the same bits, so values compare at 1e-6 relative: room for the round-off of a smooth run, none for
a change of a law, a parameter or a scenario. Two kinds of run amplify round-off instead, and may move by more
after a change of toolchain alone: Example 3's PID + FF + PPC, whose sign(s) term chatters (a different switch
gives another trajectory of the same law, see ``test_gauss_seidel_equals_the_monolithic_simulation``), and
Example 2's diverged runs. A failure there after a toolchain change is to be looked at, then re-pinned with
the reason in the commit. An inside fraction counts samples; one
sample that sits on a funnel bound may flip with round-off, so it compares within one sample (1.5/samples: one
flipped sample passes, two fail). Sample counts compare exactly.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

from numpy.testing import assert_allclose

PINNED = Path(__file__).resolve().parent / "data" / "paper_metrics.json"
REGENERATE = ("regenerate with `make pin-metrics` (ppc-cosim paper --out build/pin-metrics, then python -m "
              "tests.paper_metrics build/pin-metrics) if the change is intended, and commit the JSON")

#: Example 3's controllers as the paper command labels them, and their results folders.
EXAMPLE3_FOLDERS = {"PID": "example3_pid", "PID + FF": "example3_pid_ff", "PID + FF + PPC": "example3_pid_ff_ppc",
                    "MPC + FF + PPC": "example3_mpc_ff_ppc"}
JOINTS = ("hip", "knee", "ankle")
EXAMPLES12_VALUES = ("IAE", "TV_u", "max_abs_e")
EXAMPLE3_VALUES = ("RMS_e", "max_abs_e", "IAE")

# 1e-6 relative: round-off on another machine moves these by far less; any change of a law or parameter more.
RTOL = 1e-6


def _number(cell: str) -> float | None:
    return None if cell.startswith("n/a") else float(cell)


def read_paper_metrics(out_dir: Path) -> dict:
    """The key numbers of a ``ppc-cosim paper`` output folder, as :data:`PINNED` holds them."""
    from orchestration.paper.examples import DURATION, T

    out_dir = Path(out_dir)
    examples12 = {}
    with open(out_dir / "metrics.csv", newline="") as handle:
        for row in csv.DictReader(handle):
            key = f"{row['group']} / {row['run']}"
            if key in examples12:
                raise ValueError(f"{out_dir / 'metrics.csv'}: the run {key!r} appears twice")
            # A diverged run's metrics cover the samples before diverged_at_s (in full in the csv).
            duration = float(row["diverged_at_s"]) if row["diverged_at_s"] else DURATION
            values = {name: _number(row[name]) for name in EXAMPLES12_VALUES + ("inside_fraction",)}
            examples12[key] = dict(values, samples=round(duration / T))
    example3 = {}
    for controller, folder in EXAMPLE3_FOLDERS.items():
        metrics = json.loads((out_dir / folder / "metrics.json").read_text())
        samples = int(json.loads((out_dir / folder / "metadata.json").read_text())["samples"])
        for joint in JOINTS:
            values = {name: float(metrics[joint][name]) for name in EXAMPLE3_VALUES + ("inside_fraction",)}
            example3[f"{controller} / {joint}"] = dict(values, samples=samples)
    return {"examples_1_2": examples12, "example_3": example3}


def write_pinned(out_dir: Path, path: Path = PINNED) -> None:
    """Write the key numbers of ``out_dir`` to ``path`` (the committed :data:`PINNED` by default)."""
    data = {"about": "Key metrics of `ppc-cosim paper`, pinned by tests/test_paper_examples.py. Written by "
                     "`python -m tests.paper_metrics <paper output folder>` (make pin-metrics); do not edit.",
            **read_paper_metrics(out_dir)}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n", encoding="utf-8")


def _compare(where: str, metric: str, pinned, found, rtol: float, atol: float) -> str | None:
    """None if ``found`` matches ``pinned``, else the message naming the run, the metric and both values."""
    message = f"{where}: {metric} pinned {pinned!r}, found {found!r}"
    if pinned is None or found is None:
        return None if pinned is found else message
    try:
        assert_allclose(found, pinned, rtol=rtol, atol=atol)
    except AssertionError:
        change = abs(found - pinned) / abs(pinned) if pinned else math.inf
        return f"{message} (relative change {change:.3g}; rtol {rtol:g}, atol {atol:g})"
    return None


def check_paper_metrics(out_dir: Path, path: Path = PINNED) -> None:
    """Compare the key numbers of the paper output folder ``out_dir`` with the pinned file ``path``; raise
    AssertionError listing every run, metric, pinned and found value that differ, and how to regenerate."""
    pinned = json.loads(Path(path).read_text())
    found = read_paper_metrics(out_dir)
    problems = []
    for section, names in (("examples_1_2", EXAMPLES12_VALUES), ("example_3", EXAMPLE3_VALUES)):
        want, got = pinned[section], found[section]
        for key in sorted(set(want) ^ set(got)):
            problems.append(f"{section} {key}: {'pinned, not found' if key in want else 'found, not pinned'}")
        for key in sorted(set(want) & set(got)):
            where = f"{section} {key}"
            if want[key]["samples"] != got[key]["samples"]:
                problems.append(f"{where}: samples pinned {want[key]['samples']}, found {got[key]['samples']}")
                continue
            for metric in names:
                problems.append(_compare(where, metric, want[key][metric], got[key][metric], RTOL, 0.0))
            # One sample's share (a sample on a bound may flip) and half a sample more, so that one flipped
            # sample is not decided by the fraction's own round-off.
            atol = 1.5 / want[key]["samples"]
            problems.append(_compare(where, "inside_fraction", want[key]["inside_fraction"],
                                     got[key]["inside_fraction"], 0.0, atol))
    problems = [p for p in problems if p]
    if problems:
        raise AssertionError(f"the paper's metrics in {out_dir} differ from {Path(path).name}:\n  "
                             + "\n  ".join(problems) + f"\n{REGENERATE}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.paper_metrics", description=__doc__.split("\n")[0])
    parser.add_argument("out_dir", type=Path, help="output folder of `ppc-cosim paper --out`")
    parser.add_argument("--check", action="store_true", help="compare with the pinned file instead of writing it")
    parser.add_argument("--json", type=Path, default=PINNED, help="the pinned file (default: %(default)s)")
    args = parser.parse_args(argv)
    if args.check:
        try:
            check_paper_metrics(args.out_dir, args.json)
        except AssertionError as error:
            print(error, file=sys.stderr)
            return 1
        print(f"{args.out_dir}: the pinned metrics of {args.json} hold")
        return 0
    write_pinned(args.out_dir, args.json)
    print(f"wrote {args.json} from {args.out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
