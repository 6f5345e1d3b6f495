"""`./clseg docs`: write each node's parameter table into its page, docs/nodes/<node>.md, from the
node's table (clseg_nodes/clseg_nodes/params/<node>.py). `--check` only says which pages are stale
(exit 1), as the tests do. The rest of each page (topics, services, what the node does) is written by hand.
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path

from clseg_core.common.paths import ROOT
from clseg_nodes.params import NODES, table

DOCS = ROOT / "docs" / "nodes"
BLOCK = re.compile(r"(<!-- BEGIN parameters[^\n]*-->\n).*?(<!-- END parameters -->)", re.S)


def page_text(node: str, text: str) -> str:
    """`text` (a page) with its generated block rewritten from the node's table."""
    t = table(node)
    body = (t.summary + "\n\n" if t.summary else "") + t.markdown() + "\n"
    new, count = BLOCK.subn(lambda m: m.group(1) + body + m.group(2), text)
    if count != 1:
        raise ValueError(f"docs/nodes/{node}.md needs one '<!-- BEGIN parameters ... -->' ... "
                         "'<!-- END parameters -->' block")
    return new


def stale_pages(docs: Path = DOCS) -> list[str]:
    """Pages whose parameter block differs from the table (or that are missing)."""
    out = []
    for node in NODES:
        path = docs / f"{node}.md"
        if not path.is_file() or page_text(node, path.read_text()) != path.read_text():
            out.append(str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="only report stale pages (exit 1 if any)")
    args = ap.parse_args(argv)
    stale = stale_pages()
    if args.check:
        for p in stale:
            print(f"stale: {p} (run ./clseg docs)")
        return 1 if stale else 0
    for node in NODES:
        path = DOCS / f"{node}.md"
        path.write_text(page_text(node, path.read_text()))
    print(f"wrote the parameter tables of {len(NODES)} pages under docs/nodes/ ({len(stale)} changed)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
