"""The measured parts of the pages in ``docs/``, rewritten by the commands that measure them.

A page is hand-written Markdown in which every measured table sits between two markers::

    <!-- generated: metrics.md -->
    ... written by the command, never by hand ...
    <!-- end generated -->

``ppc-cosim paper --docs docs`` fills each block named after one of the tables it writes into
its results folder (``metrics.md``, ``stability.md``, ...), and ``ppc-cosim bench --docs docs``
the block ``bench``, ``ppc-cosim studies --docs docs`` those of the shipped sweeps; the project's
``README.md`` beside the folder is one of its pages. So no measured number in the docs is typed by hand, and a page's prose
never states a number that its tables do not show.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import ConfigError

BLOCK = re.compile(r"(<!-- generated: (?P<name>[A-Za-z0-9_.]+) -->\n)(?P<body>.*?)(<!-- end generated -->)", re.S)

#: The blocks ``ppc-cosim paper`` fills: tables of its results folder, by file name.
PAPER_BLOCKS = ("claims.md", "metrics.md", "eq29_readings.md", "example3.md", "example3_variants.md",
                "stability.md", "mpc.md", "mpc_mode3.md", "plant.md", "jacobi.md", "siso_controller.md", "exo_controller.md",
                "siso_controller_delayed.md", "exo_controller_delayed.md")
#: The block ``ppc-cosim bench`` fills.
BENCH_BLOCK = "bench"
#: The blocks ``ppc-cosim studies`` fills (:mod:`orchestration.paper.studies`).
STUDY_BLOCKS = ("studies_example3.md", "studies_example2.md")


def pages(docs_dir: Path) -> list[Path]:
    """The pages whose blocks the commands fill: the Markdown of ``docs_dir`` and the README beside it."""
    readme = Path(docs_dir).resolve().parent / "README.md"
    return sorted(Path(docs_dir).glob("*.md")) + ([readme] if readme.is_file() else [])


def block_names(text: str) -> list[str]:
    """The names of the generated blocks of a page, in order."""
    return [match["name"] for match in BLOCK.finditer(text)]


def fill_blocks(text: str, tables: dict[str, str], origin: str) -> str:
    """``text`` with each block named in ``tables`` replaced by that table (other blocks kept)."""
    def replace(match: re.Match) -> str:
        name = match["name"]
        if name not in tables:
            return match.group(0)
        body = tables[name].rstrip("\n")
        return f"{match.group(1)}<!-- written by {origin}; do not edit -->\n\n{body}\n\n{match.group(4)}"
    return BLOCK.sub(replace, text)


def check_docs(docs_dir: Path, names: tuple[str, ...]) -> None:
    """Refuse, before anything is run, a folder whose pages name a block that no command writes (a typo
    would leave it stale) or that has none of the blocks ``names``.

    Raises
    ------
    ConfigError
        Naming the page and the block, or the folder.
    """
    known = set(PAPER_BLOCKS) | {BENCH_BLOCK} | set(STUDY_BLOCKS)
    found = set()
    for page in pages(docs_dir):
        present = block_names(page.read_text(encoding="utf-8"))
        unknown = sorted(set(present) - known)
        if unknown:
            raise ConfigError(f"{page}: generated block {unknown[0]!r}: expected one of {sorted(known)}")
        found.update(present)
    if not found & set(names):
        raise ConfigError(f"{docs_dir}: no page with a generated block {' or '.join(names)}: expected the docs folder")


def update_docs(docs_dir: Path, tables: dict[str, str], origin: str) -> list[Path]:
    """Fill the blocks of every page in ``docs_dir`` from ``tables`` (after :func:`check_docs`); returns
    the pages changed."""
    check_docs(docs_dir, tuple(tables))
    changed = []
    for page in pages(docs_dir):
        text = page.read_text(encoding="utf-8")
        new = fill_blocks(text, tables, origin)
        if new != text:
            page.write_text(new, encoding="utf-8")
            changed.append(page)
    return changed
