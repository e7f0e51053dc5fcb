"""The names a template may ask for, and who makes them: tables (t.NAME), facts (f.NAME) and
constants (k.NAME); groups and comparisons (g., c.) are resolved in groups."""

TABLES = {}
FACTS = {}


def table(name):
    """Registers a table builder: fn(cells) -> Markdown table text."""
    def register(fn):
        TABLES[name] = fn
        return fn
    return register


def fact(name):
    """Registers a fact builder: fn(cells) -> text, or fn(cells, arg) -> text for a name with a
    parameter (f.NAME.ARG)."""
    def register(fn):
        FACTS[name] = fn
        return fn
    return register
