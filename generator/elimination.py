"""Symbolic Cholesky analysis of a small sparse symmetric matrix.

The Schur complement S = Phi_q M^-1 Phi_q^T of a multibody model is sparse
(a constraint couples at most two bodies, so S couples constraints that share
a body): 181 of 529 entries on the loader.  Its factorization runs in every
derivative evaluation, so the generator decides once, from the structure,
the elimination order (greedy minimum degree, the classic fill-reducing
heuristic) and the pattern of the factor L (S's pattern plus the fill of
that order); runtime/kkt.c then touches only those entries.

The minimal form's coordinate partitioning factors an unsymmetric matrix
in every evaluation, B = Phi_q[:, dependent] (m x m): `threshold_lu_plan`
fixes its pivot sequence once (Markowitz's fill-reducing choice among the
pivots that are large enough at a sample pose), and the generated code
factors on that pattern, handing any pose where a pivot turns small to the
pivoted dense LU.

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

__all__ = ["EliminationPlan", "LUPlan", "minimum_degree_plan", "threshold_lu_plan"]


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


@dataclass(frozen=True)
class LUPlan:
    """A static pivot sequence of an unsymmetric sparse matrix and its LU's pattern.

    Parameters
    ----------
    rows, cols : tuple of int
        ``rows[k]``, ``cols[k]``: the original row and column of the k-th pivot.
    steps : tuple of (tuple of int, tuple of int)
        Per pivot k, in pivot positions (all > k): the rows below it where
        column k of L is structurally nonzero, and the columns right of it
        where row k of U is.
    """
    rows: tuple
    cols: tuple
    steps: tuple

    @property
    def size(self):
        """The order of the matrix."""
        return len(self.rows)

    @property
    def updates(self):
        """Multiply-adds of the numeric factorization."""
        return sum(len(below) * len(right) for below, right in self.steps)


def threshold_lu_plan(values, pattern, threshold=0.1):
    """The pivot sequence of an LU of a sparse square matrix, chosen once.

    Markowitz's rule with threshold pivoting (as MA28): at each step, among
    the structural entries of the remaining submatrix whose value at the
    sample is at least `threshold` times the largest in its column, the one
    with the fewest other nonzeros in its row times in its column (least
    fill); ties go to the larger share of its column, then the lower
    indices, so the same input always gives the same plan.

    Parameters
    ----------
    values : sequence of sequence of float
        The matrix at a sample point (a pose of the mechanism).
    pattern : iterable of (int, int)
        Its structural nonzeros; the sample's value may be 0 at one of them.
    threshold : float
        The least share of its column's largest entry a pivot may have.

    Returns
    -------
    LUPlan or None
        None if the sample is singular to the threshold's eyes (a step has
        no entry that is nonzero).

    Examples
    --------
    A row and a column couple everything: pivoting first on the entry that
    joins them (the largest) would fill the matrix, 4 updates; Markowitz
    takes a leaf first, and there is no fill.

    >>> plan = threshold_lu_plan([[4, 1, 1], [1, 2, 0], [1, 0, 2]],
    ...                          [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (2, 0), (2, 2)])
    >>> plan.rows, plan.cols, plan.updates
    ((1, 0, 2), (1, 0, 2), 2)
    """
    import numpy as np
    A = np.array(values, dtype=float)
    size = A.shape[0]
    if A.shape != (size, size):
        raise ValueError(f"a square matrix is needed, not {A.shape[0]} x {A.shape[1]}")
    nonzero = {(i, j) for i, j in pattern}
    for i, j in nonzero:
        if not (0 <= i < size and 0 <= j < size):
            raise ValueError(f"pattern entry ({i}, {j}) is outside a {size} x {size} matrix")
    rows_left, cols_left = set(range(size)), set(range(size))
    order = []
    while rows_left:
        row_count = {i: 0 for i in rows_left}
        col_count = {j: 0 for j in cols_left}
        col_max = {j: 0.0 for j in cols_left}
        for i, j in nonzero:
            if i in rows_left and j in cols_left:
                row_count[i] += 1
                col_count[j] += 1
                col_max[j] = max(col_max[j], abs(A[i, j]))
        best = None
        for i, j in nonzero:
            if i not in rows_left or j not in cols_left or col_max[j] == 0.0:
                continue
            share = abs(A[i, j]) / col_max[j]
            if share < threshold or A[i, j] == 0.0:
                continue
            key = ((row_count[i] - 1) * (col_count[j] - 1), -share, i, j)
            if best is None or key < best:
                best = key
        if best is None:
            return None
        _, _, r, c = best
        rows_left.remove(r)
        cols_left.remove(c)
        below = [i for i in rows_left if (i, c) in nonzero]
        right = [j for j in cols_left if (r, j) in nonzero]
        for i in below:
            factor = A[i, c] / A[r, c]
            for j in right:
                A[i, j] -= factor * A[r, j]
                nonzero.add((i, j))
        order.append((r, c, below, right))
    row_pos = {r: k for k, (r, _, _, _) in enumerate(order)}
    col_pos = {c: k for k, (_, c, _, _) in enumerate(order)}
    steps = tuple((tuple(sorted(row_pos[i] for i in below)),
                   tuple(sorted(col_pos[j] for j in right))) for _, _, below, right in order)
    return LUPlan(tuple(r for r, _, _, _ in order), tuple(c for _, c, _, _ in order), steps)
