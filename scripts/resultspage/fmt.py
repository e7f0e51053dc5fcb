"""Numbers and lists as the pages write them: a true minus sign, whole returns (one decimal on
Swimmer-v5, whose returns are small), seed lists and counting words."""

import re

WORDS = ["no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten", "eleven", "twelve"]
NOT_RUN = "·"  # a cell not run yet, inside a "seed 0 / 1 / 2" list


def num(x, digits=1):
    """x with `digits` decimals and a true minus sign; — for None."""
    if x is None:
        return "—"
    text = f"{x:.{digits}f}"
    if re.fullmatch(r"-0\.?0*", text):
        text = text[1:]
    return text.replace("-", "−")


def digits_for(task):
    """The decimals a return on this task is written with."""
    return 1 if task.startswith("Swimmer") else 0


def ret(x, task):
    """A return on a task, to the task's decimals."""
    return num(x, digits_for(task))


def signed(x, digits=0):
    """A difference with its sign: +23, −942."""
    return f"{'+' if x >= 0 else ''}{num(x, digits)}" if x is not None else "—"


def pct(x):
    """A share as a signed whole percentage: +12%, −9%."""
    return f"{signed(100 * x)}%"


def sig(x):
    """x in two significant figures of scientific notation (1.2e-3)."""
    mantissa, exp = f"{x:.1e}".split("e")
    return f"{mantissa}e{int(exp)}"


def steps(x):
    """An environment-step count: 1.10M, 218k."""
    return f"{x / 1e6:.2f}M" if x >= 1e6 else f"{x / 1e3:.0f}k"


def thousands(x):
    """A count in thousands: 100k."""
    return f"{x / 1000:.0f}k"


def word(n):
    """A count as a word (three), as digits past twelve."""
    return WORDS[n] if 0 <= n < len(WORDS) else str(n)


def seed_list(seeds):
    """Seeds as a reader writes them: 0-4, 0, 1 and 3, 5-9."""
    seeds = sorted(seeds)
    if not seeds:
        return "none"
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return and_list([str(s) for s in seeds])


def seeds_phrase(seeds):
    """"seed 0" or "seeds 0-2": the word agrees with the count."""
    return ("seed " if len(list(seeds)) == 1 else "seeds ") + seed_list(seeds)


def and_list(items):
    items = list(items)
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


def table(header, rows):
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def bold_max(texts, values):
    """The texts, with the largest of the values present in bold."""
    present = [v for v in values if v is not None]
    if not present:
        return texts
    top = max(present)
    return [f"**{t}**" if v == top else t for t, v in zip(texts, values)]
