#!/usr/bin/env python3
"""Renders the results pages from the committed cells under docs/results/: docs/results.md, the
studies under docs/studies/ and the README's results paragraph, each from its template under
docs/templates/, and the notebook's tables in place. Every number on those pages is a
placeholder of its template, filled from the cells.

Usage: scripts/results-page.py [--check] [--figures] [--results DIR] [--templates DIR] [--out DIR]

A placeholder `{{ NAME }}` names what a builder makes (scripts/resultspage/): a group of cells
(g.GROUP.TASK.METRIC.STAT), a comparison of two (c.GROUP.GROUP.TASK.METRIC.STAT), a table
(t.NAME), a fact (f.NAME[.ARG]) or a constant (k.NAME). A template whose own prose holds a
number typed by hand is refused, naming the line.

--check      write nothing; exit 1 naming each page that differs from what the cells give (the
             tests run this, so a cell committed without re-rendering fails them)
--figures    also redraw the figures: the learning curves (matplotlib), and with the built aerl
             (scripts/aerl) and $AERL_PYTHON the studies' `aerl plot` figures and SB3's signals
--results    the cells' folder (default docs/results)
--templates  the templates' folder (default docs/templates)
--out        the folder the pages are written under (default the repository: DIR/docs/...,
             DIR/README.md)
"""

import argparse
import os
import sys

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.join(ROOT, "scripts"))

from resultspage import facts, figures, render, tables_paper, tables_sb3, tables_studies  # noqa: E402,F401
from resultspage.cells import Cells, fail  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:]))
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 naming each page that differs")
    ap.add_argument("--figures", action="store_true", help="also redraw the figures")
    ap.add_argument("--results", default=os.path.join(ROOT, "docs", "results"), help="the cells' folder")
    ap.add_argument("--templates", default=os.path.join(ROOT, "docs", "templates"), help="the templates' folder")
    ap.add_argument("--out", default=ROOT, help="the folder the pages go under")
    args = ap.parse_args()
    for what, path in (("results", args.results), ("templates", args.templates), ("out", args.out)):
        if not os.path.isdir(path):
            fail(f"no {what} folder {path} (give --{what} DIR)")
    cells = Cells(args.results)
    rendered = render.pages(args.templates, args.out, cells, facts.constants())
    stale = [path for path, (old, new) in rendered.items() if old != new]
    if args.check:
        if stale:
            print("results-page: these pages differ from what their templates and cells give "
                  "(run scripts/results-page.py):", file=sys.stderr)
            for path in stale:
                print(f"  {os.path.relpath(path, args.out)}", file=sys.stderr)
            sys.exit(1)
        return
    for path in stale:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w", encoding="utf-8") as f:
            f.write(rendered[path][1])
        print(f"rendered {os.path.relpath(path, args.out)}")
    if args.figures:
        figures.draw(cells, os.path.join(args.out, "docs", "figures"))


if __name__ == "__main__":
    main()
