"""Generated blocks inside hand-written documents: the text between two
marker lines is replaced by what the code generates (the README's state
diagram, the log format's field tables), and a test compares the two."""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Callable


def update_block(path: Path, begin: str, end: str, block: str, what: str) -> bool:
    """Replace the ``begin``...``end`` block of ``path`` with ``block`` (which
    holds the markers too); True if the file changed. ``what`` names the
    block in the error for a file without its markers."""
    text = path.read_text(encoding="utf-8")
    pat = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pat.search(text):
        raise SystemExit(f"{path}: no {what} markers found")
    new = pat.sub(lambda _: block, text)
    if new != text:
        path.write_text(new, encoding="utf-8")
        return True
    return False


def block_main(argv: list[str] | None, description: str, target: str, render: Callable[[], str],
               update: Callable[[Path], bool]) -> int:
    """The command line of a block generator: print what ``render`` makes,
    or ``--write FILE`` to update the block in ``target`` (the file named
    in the help)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--write", metavar=target, help=f"update the generated block in this file ({target})")
    a = ap.parse_args(argv)
    if a.write:
        changed = update(Path(a.write))
        sys.stdout.write(f"{a.write}: {'updated' if changed else 'already up to date'}\n")
    else:
        sys.stdout.write(render())
    return 0
