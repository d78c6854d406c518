"""Shared fixtures: the catalog's FMUs and pythonfmu twins, each built once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest


class SessionBuilds:
    """The catalog's builds (``orchestration.fmu_catalog``), each made on first use and shared by every test.

    A test that needs a build of its own (another spec, a folder it changes) builds it itself.
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        self._made: dict[tuple[str, str], Path] = {}

    def _once(self, kind: str, name: str, make) -> Path:
        if (kind, name) not in self._made:
            self._made[kind, name] = make()
        return self._made[kind, name]

    def native(self, name: str) -> Path:
        """The native FMU ``<name>.fmu`` (all of them in one folder, :attr:`native_dir`)."""
        from fmu_builder import build_fmu
        from orchestration.fmu_catalog import catalog_spec

        return self._once("native", name, lambda: build_fmu(catalog_spec(name), self.native_dir,
                                                            self.root / "native_build"))

    @property
    def native_dir(self) -> Path:
        return self.root / "native"

    def native_build(self, name: str) -> Path:
        """The build folder of :meth:`native` (its ``sources/``, ``binaries/``)."""
        self.native(name)
        return self.root / "native_build" / name

    def twin(self, name: str) -> Path:
        """The pythonfmu twin of ``name``."""
        from fmu_builder.python_build import build_python_fmu
        from orchestration.fmu_catalog import catalog_spec

        return self._once("twin", name, lambda: build_python_fmu(catalog_spec(name), self.root / "pythonfmu",
                                                                 self.root / "twin_build"))


@pytest.fixture(scope="session")
def builds(tmp_path_factory) -> SessionBuilds:
    return SessionBuilds(tmp_path_factory.mktemp("session_builds"))


@pytest.fixture(scope="session")
def native_fmus(builds):
    """The folder of every native FMU of the catalog."""
    from orchestration.fmu_catalog import NATIVE_FMUS

    for name in NATIVE_FMUS:
        builds.native(name)
    return builds.native_dir

def pytest_collection_finish(session):
    items = session.items  # after every deselection (-m, -k)
    session.config._plumbing_counts = (sum(1 for item in items if item.get_closest_marker("plumbing")), len(items))


def pytest_terminal_summary(terminalreporter, config):
    """Say how many of the tests run only compare the code with itself (the ``plumbing`` marker)."""
    plumbing, total = getattr(config, "_plumbing_counts", (0, 0))
    if total:
        terminalreporter.write_line(f"{plumbing} of {total} tests selected are plumbing (the code against itself: "
                                    f"C, FMU, twin or engine vs the same CasADi Function); the rest check the maths "
                                    f"or the contract")
