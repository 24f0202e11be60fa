"""The order of the conditions for each participant: a balanced Latin square (Williams design), pure.

Williams (1949), "Experimental designs balanced for the estimation of residual effects of treatments", Australian
Journal of Scientific Research A 2(2), 149–168: for n conditions, the first row is 0, 1, n−1, 2, n−2, 3, …; row r
adds r to it (mod n). For even n these n rows put every condition once in every position and let every condition
follow every other exactly once (first-order carry-over balance). For odd n no n-row square does; the square and
its mirror image (each row reversed) together, 2n rows, put every condition twice in every position and let every
ordered pair occur exactly twice.

Participant p (0-based) drives the rows in an order drawn once from the study's seed, cycling through the design:
the balance holds exactly for every complete block of rows (n or 2n participants) and as nearly as it can in between.
Which condition stands for which symbol is also drawn from the seed (a relabelling keeps every property).
"""

from __future__ import annotations

import itertools
from collections import Counter
from collections.abc import Sequence

import numpy as np


def williams(n: int) -> list[list[int]]:
    """The Williams rows for ``n`` ≥ 2 conditions (n rows for even n, 2n for odd n), symbols 0 … n−1."""
    if n < 2:
        raise ValueError(f"a design needs at least 2 conditions, got {n}")
    first = [0]
    lo, hi = 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [[(c + r) % n for c in first] for r in range(n)]
    if n % 2:
        rows += [list(reversed(row)) for row in rows]
    return rows


def block_size(n: int) -> int:
    """Participants in one complete, balanced block of the design for ``n`` conditions."""
    return n if n % 2 == 0 else 2 * n


def orders(conditions: Sequence[str], participants: int, seed: int) -> list[list[str]]:
    """The condition order of each of ``participants`` participants (see the module docstring)."""
    if len(set(conditions)) != len(conditions):
        raise ValueError(f"conditions must be distinct, got {', '.join(conditions)}")
    if participants < 1:
        raise ValueError(f"need at least 1 participant, got {participants}")
    rows = williams(len(conditions))
    rng = np.random.default_rng(seed)
    labels = [conditions[i] for i in rng.permutation(len(conditions))]
    row_order = rng.permutation(len(rows))
    return [[labels[s] for s in rows[int(row_order[p % len(rows)])]] for p in range(participants)]


def position_counts(rows: Sequence[Sequence[str]]) -> Counter[tuple[int, str]]:
    """How often each condition stands in each position."""
    return Counter((i, c) for row in rows for i, c in enumerate(row))


def carryover_counts(rows: Sequence[Sequence[str]]) -> Counter[tuple[str, str]]:
    """How often each condition directly follows each other one: (before, after)."""
    return Counter(pair for row in rows for pair in itertools.pairwise(row))
