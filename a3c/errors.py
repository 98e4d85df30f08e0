"""Errors a user can cause, reported as one readable line and a non-zero exit, and the
suggestion for a mistyped name that such a line carries."""

from __future__ import annotations

from collections.abc import Iterable


class UserError(Exception):
    """A mistake in the input (a flag, a file, an address): shown without a traceback."""

    exit_code = 2


def edit_distance(a: str, b: str) -> int:
    """Levenshtein distance, with a swap of two neighbours counting as one edit."""
    prev2: list[int] = []
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cost = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb))
            if i > 1 and j > 1 and ca == b[j - 2] and a[i - 2] == cb:
                cost = min(cost, prev2[j - 2] + 1)
            cur.append(cost)
        prev2, prev = prev, cur
    return prev[-1]


def closest(word: str, choices: Iterable[str]) -> str | None:
    """The choice a mistyped ``word`` most likely meant (``--epoch``: ``--epochs``; ``lr_rate``:
    ``lr``), or None when none is near. Dashes and underscores are alike; a choice sharing a
    word of the name (``lr``) counts as two edits nearer."""
    def words(s: str) -> list[str]:
        return [w for w in s.strip("-").replace("-", "_").split("_") if w]

    mine = words(word)
    best: tuple[tuple[float, ...], str] | None = None
    for choice in choices:
        theirs = words(choice)
        d = edit_distance("_".join(mine), "_".join(theirs))
        shared = len(set(mine) & set(theirs))
        if d > max(2, len(word.strip("-")) // 3) and not shared:
            continue
        key = (d - 2 * shared, -shared / max(len(theirs), 1), d)
        if best is None or (key, choice) < best:
            best = (key, choice)
    return None if best is None else best[1]
