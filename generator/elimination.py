"""Symbolic Cholesky analysis of a small sparse symmetric matrix.

The Schur complement S = Phi_q M^-1 Phi_q^T of a multibody model is sparse
(a constraint couples at most two bodies, so S couples constraints that share
a body): 181 of 529 entries on the loader.  Its factorization runs in every
derivative evaluation, so the generator decides once, from the structure,
the elimination order (greedy minimum degree, the classic fill-reducing
heuristic) and the pattern of the factor L (S's pattern plus the fill of
that order); runtime/kkt.c then touches only those entries.

Pure Python on index sets: m is a few dozen to a few hundred constraints.

Examples
--------
An arrow matrix: row 0 couples to every other row.  Eliminating it first
would fill the whole factor; minimum degree eliminates the leaves first,
and the factor has no fill (3 entries below the diagonal, as in the matrix).

>>> plan = minimum_degree_plan(4, [(0, 1), (0, 2), (0, 3)])
>>> plan.order, plan.factor_nonzeros
((1, 2, 0, 3), 3)
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EliminationPlan", "minimum_degree_plan"]


@dataclass(frozen=True)
class EliminationPlan:
    """The elimination order of a sparse symmetric matrix and the pattern of its factor L.

    Parameters
    ----------
    order : tuple of int
        ``order[k]``: the original row eliminated k-th.
    columns : tuple of tuple of int
        ``columns[k]``: the rows (in elimination positions, ascending, all > k)
        where column k of L is structurally nonzero.
    """
    order: tuple
    columns: tuple

    @property
    def size(self):
        """The order of the matrix."""
        return len(self.order)

    @property
    def factor_nonzeros(self):
        """Strictly lower entries of L."""
        return sum(len(c) for c in self.columns)

    @property
    def factor_flops(self):
        """Multiply-adds of the numeric factorization (the rank-1 updates)."""
        return sum(len(c) * (len(c) + 1) // 2 for c in self.columns)


def minimum_degree_plan(size, pattern):
    """The greedy minimum-degree elimination plan of a sparse symmetric matrix.

    Ties in degree go to the lowest original index, so that the same
    structure always gives the same plan (and the same C code).

    Parameters
    ----------
    size : int
        The order of the matrix.
    pattern : iterable of (int, int)
        Its structural nonzeros off the diagonal, pairs (i, j) in either or
        both orientations (entries on the diagonal are ignored).

    Returns
    -------
    EliminationPlan
        The order and the pattern of the factor (with its fill).

    Raises
    ------
    ValueError
        If an entry of `pattern` is outside the matrix.
    """
    neighbours = [set() for _ in range(size)]
    for i, j in pattern:
        if not (0 <= i < size and 0 <= j < size):
            raise ValueError(f"pattern entry ({i}, {j}) is outside a {size} x {size} matrix")
        if i != j:
            neighbours[i].add(j)
            neighbours[j].add(i)
    remaining = set(range(size))
    order, fill_columns = [], []
    while remaining:
        v = min(remaining, key=lambda r: (len(neighbours[r]), r))
        remaining.remove(v)
        clique = neighbours[v]
        # eliminating v couples all its remaining neighbours: that is the fill
        for a in clique:
            neighbours[a].discard(v)
            neighbours[a] |= clique - {a}
        order.append(v)
        fill_columns.append(frozenset(clique))
        neighbours[v] = set()
    position = {row: k for k, row in enumerate(order)}
    columns = tuple(tuple(sorted(position[r] for r in col)) for col in fill_columns)
    return EliminationPlan(tuple(order), columns)
