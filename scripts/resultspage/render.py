"""Templates into pages. A template is Markdown with placeholders `{{ NAME }}`; every number a
page shows comes from one, and the template's own text may hold none (lint): outside the
placeholders, code (fenced blocks and `spans`), link targets and HTML comments, no word may start
with a digit. A rendered page begins with a line saying which template it comes from."""

import os
import re

from . import groups, registry
from .cells import fail

PLACEHOLDER = re.compile(r"\{\{\s*([^{}]*?)\s*\}\}")
BLOCK = re.compile(r"(<!-- table ([a-z0-9-]+) -->\n)(.*?)(<!-- /table -->)", re.S)
# Templates rendered into a region of another file instead of a page of their own.
REGIONS = {"readme-results.md": "README.md"}
REGION = "<!-- results-page: {name} -->\n(.*?)<!-- /results-page -->"
HEADER = "<!-- Rendered by scripts/results-page.py from docs/templates/{rel}: edit the template, not this page. -->\n"


def resolve(cells, name, constants):
    """The text of one placeholder; KeyError naming what no builder makes."""
    parts = name.split(".")
    kind = parts[0]
    if kind == "g" and len(parts) == 5:
        return groups.group_stat(cells, *parts[1:])
    if kind == "c" and len(parts) == 6:
        return groups.Comparison(cells, *parts[1:5]).stat(parts[5])
    if kind == "t" and len(parts) == 2:
        if parts[1] not in registry.TABLES:
            raise KeyError(f"no table '{parts[1]}' (known: {', '.join(sorted(registry.TABLES))})")
        cells.used = []
        return registry.TABLES[parts[1]](cells)
    if kind == "f" and len(parts) in (2, 3):
        if parts[1] not in registry.FACTS:
            raise KeyError(f"no fact '{parts[1]}' (known: {', '.join(sorted(registry.FACTS))})")
        return registry.FACTS[parts[1]](cells, *parts[2:])
    if kind == "k" and len(parts) == 2:
        if parts[1] not in constants:
            raise KeyError(f"no constant '{parts[1]}' (known: {', '.join(sorted(constants))})")
        return constants[parts[1]]
    raise KeyError("a name is g.GROUP.TASK.METRIC.STAT, c.GROUP.GROUP.TASK.METRIC.STAT, t.TABLE, f.FACT[.ARG] "
                   "or k.CONSTANT")


def render(text, cells, constants, where):
    """The template's text with every placeholder filled; stops naming the first unknown name."""
    def one(match):
        try:
            return resolve(cells, match.group(1), constants)
        except (KeyError, TypeError) as e:
            line = text.count("\n", 0, match.start()) + 1
            reason = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
            fail(f"{where}:{line} asks for '{match.group(1)}', which no builder makes: {reason}")
    return PLACEHOLDER.sub(one, text)


def strip_exempt(text):
    """The template's own prose: placeholders, code, link targets and comments blanked out (kept
    as spaces and newlines, so that line numbers stay)."""
    blank = lambda m: re.sub(r"[^\n]", " ", m.group(0))
    # The paper's parts by their names (Table 2, Fig. 4, Eq. 13) are names, not results.
    for pattern in (r"```.*?```", r"<!--.*?-->", PLACEHOLDER.pattern, r"`[^`\n]*`", r"\]\([^)\n]*\)",
                    r"\b(?:Table|Fig\.|Eq\.) \d+\b"):
        text = re.sub(pattern, blank, text, flags=re.S)
    return text


def hand_typed_numbers(text):
    """[(line, word)] of the words of a template's own prose that start with a digit."""
    prose = strip_exempt(text)
    found = []
    for m in re.finditer(r"[A-Za-z0-9_]+", prose):
        if m.group(0)[0].isdigit():
            found.append((prose.count("\n", 0, m.start()) + 1, m.group(0)))
    return found


def templates(folder):
    """The templates under a folder, as paths relative to it, in order."""
    out = []
    for root, _, files in os.walk(folder):
        for f in files:
            if f.endswith(".md"):
                out.append(os.path.relpath(os.path.join(root, f), folder))
    return sorted(out)


def rebuild_blocks(text, cells):
    """A hand-written page's `<!-- table NAME -->` blocks rebuilt (the notebook's)."""
    def one(match):
        name = match.group(2)
        if name not in registry.TABLES:
            fail(f"the notebook names a table '{name}' that no builder makes (known: {', '.join(sorted(registry.TABLES))})")
        cells.used = []
        return match.group(1) + registry.TABLES[name](cells) + "\n" + match.group(4)
    return BLOCK.sub(one, text)


def pages(template_dir, out_dir, cells, constants):
    """{output path: (current text or None, rendered text)} of every page the templates make,
    the regions they fill and the notebook's blocks. Refuses a template with a hand-typed number."""
    result, problems = {}, []
    for rel in templates(template_dir):
        source = open(os.path.join(template_dir, rel), encoding="utf-8").read()
        for line, word in hand_typed_numbers(source):
            problems.append(f"docs/templates/{rel}:{line}: '{word}' is typed by hand; make it a placeholder")
    if problems:
        fail("a template holds numbers typed by hand:\n  " + "\n  ".join(problems))
    for rel in templates(template_dir):
        source = open(os.path.join(template_dir, rel), encoding="utf-8").read()
        body = render(source, cells, constants, f"docs/templates/{rel}")
        if rel in REGIONS:
            path = os.path.join(out_dir, REGIONS[rel])
            if not os.path.exists(path):
                continue
            current = result.get(path, (None, None))[1] or open(path, encoding="utf-8").read()
            pattern = re.compile(REGION.format(name=re.escape(rel)), re.S)
            if not pattern.search(current):
                fail(f"{REGIONS[rel]} has no region '<!-- results-page: {rel} -->' for the template to fill")
            m = pattern.search(current)
            new = current[:m.start(1)] + body + current[m.end(1):]
            result[path] = (read_or_none(path), new)
        else:
            path = os.path.join(out_dir, "docs", rel)
            result[path] = (read_or_none(path), HEADER.format(rel=rel) + body)
    notebook = os.path.join(out_dir, "docs", "notebook.md")
    if os.path.exists(notebook):
        text = open(notebook, encoding="utf-8").read()
        result[notebook] = (text, rebuild_blocks(text, cells))
    return result


def read_or_none(path):
    return open(path, encoding="utf-8").read() if os.path.exists(path) else None
