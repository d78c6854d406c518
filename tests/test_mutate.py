"""The mutation harness (tests/mutate.py) in its short form: its tables are current and one mutant runs."""

from __future__ import annotations

import ast

import pytest

import mutate


def test_every_known_bug_applies_once_and_changes_the_code():
    """Each known bug's text is in its module exactly once (else the table is stale) and the bug compiles."""
    mutants = mutate.known_bug_mutants()
    assert len(mutants) == len(mutate.KNOWN_BUGS) and all(m.path in mutate.TARGETS for m in mutants)
    for mutant in mutants:
        source = mutate.mutated_source(mutate.ROOT, mutant)
        assert source != (mutate.ROOT / mutant.path).read_text(), mutant.label
        compile(source, mutant.path, "exec")


@pytest.mark.parametrize("path", sorted(mutate.TARGETS))
def test_generated_mutants_change_one_thing_each(path):
    """Every target has sites; a sample of its mutants compiles and differs from the module (as a tree)."""
    mutants = mutate.generated_mutants(path)
    assert len(mutants) > 20, f"{path}: only {len(mutants)} sites"
    original = ast.dump(ast.parse((mutate.ROOT / path).read_text()))
    for mutant in mutate.choose(mutants, 10, seed=1):
        source = mutate.mutated_source(mutate.ROOT, mutant)
        assert ast.dump(ast.parse(source)) != original, f"{path}:{mutant.line} {mutant.label} changes nothing"
    for files in mutate.TARGETS.values():
        assert all((mutate.ROOT / f).is_file() for f in files), files


def test_a_known_bug_is_killed_in_a_copy_and_the_copy_restored(tmp_path):
    """End to end on one known bug (the funnel's bound factors swapped): its tests fail, the failure names the
    funnel, and the copy's module is the original again afterwards."""
    copy = mutate._project_copy(tmp_path / "copy")
    mutant = next(m for m in mutate.known_bug_mutants() if m.path == "controller_fmu/funnel.py")
    outcome = mutate.run_mutant(copy, mutant, timeout=600)
    assert outcome.killed is True, outcome.reason
    assert "numpy funnel" in outcome.reason, outcome.reason
    assert (copy / mutant.path).read_text() == (mutate.ROOT / mutant.path).read_text()
