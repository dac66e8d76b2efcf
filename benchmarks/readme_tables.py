"""Copy the tables a results README shows from the reports they come from (issue 15, wrap-up).

A README beside exported reports (``benchmarks/results/reproduction/README.md`` beside
``table1.md`` and ``acp_vs_ap.md``) shows some of their tables again, where a reader looks first.
A hand copy goes stale the first time a report is exported again; so each copy stands between

    <!-- copied from table1.md: the table after "Next to the paper's Table I" -->
    ...
    <!-- end of copy -->

and this script replaces what stands between with the first table (its consecutive ``|`` lines)
after the first line of the named file, beside the README, that starts with the quoted text.
Every block is read before any is written: a missing file, heading or table, or an unclosed
block, is a one-line error and the README stays as it was.

    .venv/bin/python benchmarks/readme_tables.py benchmarks/results/reproduction/README.md
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

_OPEN = re.compile(r'^<!-- copied from (?P<file>[^:]+): the table after "(?P<heading>[^"]+)" -->$')
_CLOSE = "<!-- end of copy -->"


class CopyError(Exception):
    """A block names a source that cannot be read or holds no such table."""


def source_table(path: Path, heading: str) -> list[str]:
    """The lines of the first table after the first line of ``path`` that starts with ``heading``."""
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise CopyError(f"cannot read {path}: {e.strerror}") from None
    start = next((i for i, line in enumerate(lines) if line.startswith(heading)), None)
    if start is None:
        raise CopyError(f"{path} has no line starting with {heading!r}")
    first = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("|")), None)
    if first is None:
        raise CopyError(f"{path} has no table after {heading!r}")
    end = next((i for i in range(first, len(lines)) if not lines[i].startswith("|")), len(lines))
    return lines[first:end]


def refreshed(readme: Path) -> tuple[str, int]:
    """The README's text with every copied block replaced by its source's table, and the count."""
    lines = readme.read_text().splitlines()
    out: list[str] = []
    count, i = 0, 0
    while i < len(lines):
        out.append(lines[i])
        match = _OPEN.match(lines[i])
        i += 1
        if match is None:
            continue
        close = next((k for k in range(i, len(lines)) if lines[k] == _CLOSE), None)
        if close is None or any(_OPEN.match(line) for line in lines[i:close]):
            raise CopyError(f"{readme}:{i}: the block copied from {match['file']} has no {_CLOSE!r} after it")
        out.extend(source_table(readme.parent / match["file"], match["heading"]))
        i, count = close, count + 1
    return "\n".join(out) + "\n", count


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("readme", type=Path)
    args = ap.parse_args(argv)
    try:
        text, count = refreshed(args.readme)
    except (CopyError, OSError) as e:
        raise SystemExit(f"readme_tables: {e}") from None
    if count == 0:
        raise SystemExit(f"readme_tables: {args.readme} has no block "
                         "'<!-- copied from FILE: the table after \"...\" -->'")
    changed = text != args.readme.read_text()
    if changed:
        args.readme.write_text(text)
    print(f"{args.readme}: {count} table(s) copied, {'updated' if changed else 'already current'}")


if __name__ == "__main__":
    main()
