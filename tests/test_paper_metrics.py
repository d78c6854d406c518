"""The comparison that pins the paper's key metrics (tests/paper_metrics.py), on a copy of real paper output.

``tests/data/paper_output_excerpt`` holds the files of one ``ppc-cosim paper`` run that the comparison reads
(``metrics.csv``, and per Example 3 scenario ``metrics.json`` and the sample count of ``metadata.json``), so the
comparison is tested here in milliseconds; the paper command's own test applies it to a fresh run.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from orchestration.paper.examples import paper_runs
from paper_metrics import EXAMPLE3_FOLDERS, JOINTS, PINNED, check_paper_metrics, read_paper_metrics, write_pinned

EXCERPT = Path(__file__).resolve().parent / "data" / "paper_output_excerpt"
RUN = "example1_step / OSAC-PPC q=300"


@pytest.fixture
def folders(tmp_path):
    """A copy of the excerpt to perturb, and a pinned file written from the unchanged excerpt."""
    out = tmp_path / "out"
    shutil.copytree(EXCERPT, out)
    pinned = tmp_path / "pinned.json"
    write_pinned(EXCERPT, pinned)
    return out, pinned


def scale_csv_cell(out: Path, group: str, run: str, column: str, factor: float) -> tuple[str, str]:
    """Multiply one cell of metrics.csv by ``factor``, written at full precision; returns (old, new) as text."""
    path = out / "metrics.csv"
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    row = next(r for r in rows if (r["group"], r["run"]) == (group, run))
    old = row[column]
    row[column] = repr(float(old) * factor)
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return old, row[column]


def scale_example3(out: Path, folder: str, joint: str, metric: str, factor: float = 1.0, add: float = 0.0) -> None:
    path = out / folder / "metrics.json"
    metrics = json.loads(path.read_text())
    metrics[joint][metric] = metrics[joint][metric] * factor + add
    path.write_text(json.dumps(metrics))


def test_unchanged_output_passes(folders):
    """The comparison accepts the very output its pinned file was written from (it is not always failing)."""
    out, pinned = folders
    check_paper_metrics(out, pinned)


def test_a_1e4_change_of_one_iae_fails_naming_run_metric_values_and_the_regeneration(folders):
    """A 1e-4 relative change of one run's IAE fails; the message names the run, the metric, the pinned and
    found values and how to regenerate."""
    out, pinned = folders
    old, new = scale_csv_cell(out, "example1_step", "OSAC-PPC q=300", "IAE", 1.0 + 1e-4)
    with pytest.raises(AssertionError) as error:
        check_paper_metrics(out, pinned)
    message = str(error.value)
    assert f"examples_1_2 {RUN}: IAE pinned {float(old)!r}, found {float(new)!r}" in message, message
    assert "make pin-metrics" in message and "python -m tests.paper_metrics" in message
    assert message.count("pinned ") == 1, "only the changed value is reported"


def test_round_off_passes_and_a_1e4_change_of_example3_fails(folders):
    """Example 3 is compared at full precision: a 1e-9 relative change (round-off on another machine) passes,
    a 1e-4 relative change of one joint's RMS error fails, naming the controller and joint."""
    out, pinned = folders
    scale_example3(out, "example3_pid_ff_ppc", "knee", "RMS_e", 1.0 + 1e-9)
    check_paper_metrics(out, pinned)
    scale_example3(out, "example3_pid_ff_ppc", "knee", "RMS_e", 1.0 + 1e-4)
    with pytest.raises(AssertionError, match=r"example_3 PID \+ FF \+ PPC / knee: RMS_e pinned"):
        check_paper_metrics(out, pinned)


def test_inside_fraction_is_compared_within_one_sample(folders):
    """One sample more inside (a sample on a bound, flipped by round-off) passes; two fail."""
    out, pinned = folders
    samples = json.loads((out / "example3_pid" / "metadata.json").read_text())["samples"]
    scale_example3(out, "example3_pid", "hip", "inside_fraction", add=1.0 / samples)
    check_paper_metrics(out, pinned)
    scale_example3(out, "example3_pid", "hip", "inside_fraction", add=1.0 / samples)
    with pytest.raises(AssertionError, match=r"example_3 PID / hip: inside_fraction pinned"):
        check_paper_metrics(out, pinned)


def test_a_run_missing_from_the_output_fails(folders):
    """A run that the pinned file has and the output lacks (or the other way) is named."""
    out, pinned = folders
    lines = (out / "metrics.csv").read_text().splitlines(keepends=True)
    (out / "metrics.csv").write_text("".join(line for line in lines if "OSAC-PPC q=5," not in line))
    with pytest.raises(AssertionError, match=r"example1_step / OSAC-PPC q=5: pinned, not found"):
        check_paper_metrics(out, pinned)


def test_the_committed_pinned_file_covers_every_paper_run():
    """The committed file has a row for every run of Examples 1-2 and every Example 3 controller and joint, and
    each row the numbers the comparison reads (a run added without regenerating is caught here first)."""
    data = json.loads(PINNED.read_text())
    assert set(data["examples_1_2"]) == {f"{r.group} / {r.label}" for r in paper_runs()}
    assert set(data["example_3"]) == {f"{c} / {j}" for c in EXAMPLE3_FOLDERS for j in JOINTS}
    excerpt = read_paper_metrics(EXCERPT)
    for section in ("examples_1_2", "example_3"):
        for key, row in data[section].items():
            assert set(row) == set(excerpt[section][key]), (section, key)
