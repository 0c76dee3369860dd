"""C for the KKT solves of the multibody form, through the sparse Schur
complement of its diagonal mass matrix:

    [M  Phi^T] [a ]   [r1]        S mu = Phi M^-1 r1 - r2,   S = Phi M^-1 Phi^T,
    [Phi  0  ] [mu] = [r2]   =>   a  = M^-1 (r1 - Phi^T mu).

The structure is known here, so it is used here: Phi_q's structural
nonzeros (a constraint row touches at most two bodies), a fill-reducing
elimination order of the constraints (generator/elimination.py), and the
pattern of the factor S~ = L diag(d) L^T of the unit-diagonal S~ = D S D.
The factorization and the solves are emitted as straight-line C with
constant indices, like the rest of model.c: no index tables, no loops over
patterns, each entry of L one multiply-add per right-hand side.  Measured on
the loader (callgrind, one evaluation with all sensitivities): the same
algorithm driven by index tables in a runtime loop took 64k of 80k
instructions.

L is stored packed (the diagonal, then each column's pattern) in the A
region of the workspace; runtime/kkt.c checks the condition from the
factor (Hager's estimate, as LAPACK's dpocon), since an unpivoted factor's
pivots do not reveal near-dependent constraints reliably.
"""
from __future__ import annotations

import sympy as sp

from .elimination import minimum_degree_plan

__all__ = ["SchurSolve"]

# reciprocal condition (1-norm estimate) of the unit-diagonal Schur complement
# below which the constraints are numerically dependent (a singular
# configuration): the accelerations would be garbage, so the FMU stops with an
# error that says so
KKT_MIN_RCOND = 1e-7


class SchurSolve:
    """The C of the KKT factorization and solves of one multibody model.

    The interface generator/codegen_c.py uses for its linear solves:
    `matrix_targets`, `file_scope_lines`, `declarations`, `factor_lines`,
    `solve`.

    Parameters
    ----------
    base : FirstOrderSystem
        The model's equations; its ``kkt_blocks`` (n, m) must be set (a
        diagonal, nonsingular mass matrix).
    smap : callable
        Maps an expression of the model's symbols to the C code's symbols.

    Attributes
    ----------
    matrix_targets : list of tuple
        (C lvalue, expression): what the generated code assigns before the
        factorization (M^-1, Phi_q's nonzeros, S).
    plan : EliminationPlan
        The elimination order of the constraints and the factor's pattern.

    Raises
    ------
    ValueError
        If the sparse factor does not fit the KKT workspace.
    """

    def __init__(self, base, smap):
        n, m = base.kkt_blocks
        self.n, self.m = n, m
        self.nz = n + m
        A = base.system_matrix
        M = [A[k, k] for k in range(n)]
        Phi = A[n:, :n]
        row_columns = [[k for k in range(n) if Phi[i, k] != 0] for i in range(m)]
        coupled = [(i, j) for i in range(m) for j in range(i)
                   if set(row_columns[i]) & set(row_columns[j])]
        self.plan = plan = minimum_degree_plan(m, coupled)
        order = plan.order
        # Phi_q's nonzeros, rows in elimination order: (position k, column, value)
        self.phi = [(k, col, Phi[i, col]) for k, i in enumerate(order) for col in row_columns[i]]
        # packed L: the diagonal first, then column by column
        self.index = {(k, k): k for k in range(m)}
        for k, rows in enumerate(plan.columns):
            for i in rows:
                self.index[(i, k)] = len(self.index)
        coupled_set = set(coupled)
        self.original = {(a, b) for a in range(m) for b in range(a)
                         if (order[a], order[b]) in coupled_set or (order[b], order[a]) in coupled_set}

        def s_entry(a, b):
            i, j = order[a], order[b]
            return sum((Phi[i, k] * Phi[j, k] / M[k] for k in row_columns[i]
                        if k in row_columns[j]), sp.Integer(0))
        # S from the expressions themselves (not from Minv[k], which stage 0
        # assigns after its temporaries); CSE shares the 1/M_k.  The fill starts at 0.
        self.matrix_targets = (
            [(f"Minv[{k}]", smap(1 / M[k])) for k in range(n)]
            + [(f"Phi[{p}]", smap(v)) for p, (_, _, v) in enumerate(self.phi)]
            + [(f"S[{self.index[ab]}]", smap(s_entry(*ab)) if ab in self.original or ab[0] == ab[1]
                else sp.Integer(0)) for ab in sorted(self.index, key=self.index.get)])
        self.region = n + max(1, len(self.phi)) + len(self.index) + 2 * m
        if self.region > self.nz * self.nz:
            raise ValueError(f"the KKT workspace of {self.nz} unknowns cannot hold the sparse "
                             f"Schur factor ({self.region} doubles)")

    # ---- the C ---------------------------------------------------------------
    def file_scope_lines(self):
        """The C at file scope: the elimination order and the factor and solve functions.

        Returns
        -------
        list of str
            Lines of C.
        """
        return (["/* elimination order of the constraints: position k is constraint kkt_order[k] */",
                 _ints("kkt_order", self.plan.order), ""]
                + self._scaled_solve_function() + [""] + self._factor_function() + [""]
                + self._kkt_solve_function() + [""])

    def declarations(self):
        """The C declarations of the workspace's views (M^-1, Phi, S, L) in a function.

        Returns
        -------
        list of str
            Lines of C.
        """
        n, m = self.n, self.m
        return [f"    double *Minv = A;              /* diagonal of M^-1 */",
                f"    double *Phi = A + {n};         /* Phi_q, {len(self.phi)} nonzeros */",
                f"    double *S = Phi + {max(1, len(self.phi))};     /* S in elimination order, "
                f"then its factor L (packed, {len(self.index)}) */",
                f"    double *kkt_scale = S + {len(self.index)};",
                f"    double *kkt_tmp = kkt_scale + {m};",
                "    double kkt_rcond;",
                "    (void)Minv; (void)Phi; (void)S; (void)kkt_scale; (void)kkt_tmp; (void)kkt_rcond;"]

    def factor_lines(self):
        """The C that checks the mass matrix, factors S, checks its condition and solves for z.

        Returns
        -------
        list of str
            Lines of C; they return MODEL_ERROR (with a message naming the
            coordinate or the constraint) on a zero mass or a singular KKT matrix.
        """
        n = self.n
        return [
            f"    for (int k = 0; k < {n}; k++) {{",
            "        if (!isfinite(Minv[k])) {",
            '            ctx->log_error(ctx->instance, "the mass matrix entry of coordinate %s is '
            'zero or not finite at t = %.17g: every moving coordinate needs mass or inertia", '
            'coordinate_names[k], t);',
            "            return MODEL_ERROR;",
            "        }",
            "    }",
            "    info = kkt_factor(S, kkt_scale, kkt_tmp, &kkt_rcond);",
            "    if (info >= 0) {",
            '        ctx->log_error(ctx->instance, "the KKT matrix is (nearly) singular at t = %.17g: '
            'the constraint Jacobian is losing rank (reciprocal condition %.3g of the scaled '
            'Schur complement, below %g; most involved: %s); the mechanism '
            'is at or near a singular configuration, or a parameter makes it degenerate", t, '
            f'kkt_rcond, {KKT_MIN_RCOND!r}, unknown_names[{n} + kkt_order[info]]);',
            "        return MODEL_ERROR;",
            "    }",
            self.solve("z"),
        ]

    def solve(self, vector, columns=1):
        """The C line that solves in place for `columns` vectors nz apart, starting at `vector`.

        Parameters
        ----------
        vector : str
            The C expression of the first right-hand side's address.
        columns : int or str
            How many right-hand sides (a number or a C expression).

        Returns
        -------
        str
            One line of C.
        """
        return f"    kkt_solve(Minv, Phi, S, kkt_scale, {vector}, {columns});"

    def _factor_function(self):
        """The factorization on locals s<k> (entry k of the packed S / L) and d<k>,
        loaded once and stored once: the compiler need not reload an entry after
        each store through S[] (the loader: 4431 instead of 4710 instructions,
        the same operations in the same order)."""
        m, ix, plan = self.m, self.index, self.plan
        L = ["/* S~ = D S D (unit diagonal, D = diag(S)^-1/2) = L diag(d) L^T in place, "
             f"{plan.factor_nonzeros} entries of L",
             f" * below the diagonal, {plan.factor_flops} multiply-adds.  Returns -1, or the "
             "position of the constraint",
             " * most involved where S~ is not positive definite or its reciprocal condition "
             "is too small. */",
             "static int kkt_factor(double *S, double *D, double *tmp, double *rcond) {",
             "    *rcond = 0.0;"]
        count = len(ix)
        for start in range(0, count, 8):
            L.append("    double " + ", ".join(f"s{k} = S[{k}]" for k in range(start, min(count, start + 8)))
                     + ";")
        for start in range(0, m, 8):
            L.append("    double " + ", ".join(f"d{k}" for k in range(start, min(m, start + 8))) + ";")
        for k in range(m):
            L.append(f"    if (!(s{k} > 0.0 && isfinite(s{k}))) return {k};")
            L.append(f"    d{k} = 1.0 / sqrt(s{k}); s{k} = 1.0;")
        for a, b in sorted(self.original, key=ix.get):
            L.append(f"    s{ix[(a, b)]} *= d{a} * d{b};")
        # the 1-norm of S~ (symmetric: row sums of the stored lower half and its mirror)
        L.append("    double norm1 = 0.0, row;")
        for a in range(m):
            terms = [f"fabs(s{ix[(a, b)] if (a, b) in ix else ix[(b, a)]})"
                     for b in range(m) if (max(a, b), min(a, b)) in self.original]
            L.append(f"    row = {' + '.join(['1.0'] + terms)}; if (!(row <= norm1)) norm1 = row;")
        # right-looking: column k scaled by its pivot, its old values u kept for the update
        for k, rows in enumerate(plan.columns):
            if k:
                L.append(f"    if (!(s{k} > 0.0 && isfinite(s{k}))) return {k};")
            if not rows:
                continue
            L.append("    {")
            L.append("        const double " + ", ".join(f"u{i} = s{ix[(i, k)]}" for i in rows) + ";")
            L.append(f"        const double inverse = 1.0 / s{k};")
            for i in rows:
                L.append(f"        s{ix[(i, k)]} = u{i} * inverse;")
            for p, i in enumerate(rows):
                for j in rows[:p + 1]:
                    L.append(f"        s{ix[(i, j)]} -= s{ix[(i, k)]} * u{j};")
            L.append("    }")
        for k in range(count):
            L.append(f"    S[{k}] = s{k};")
        for k in range(m):
            L.append(f"    D[{k}] = d{k};")
        L.extend(self._condition_bound_lines())
        L.append(f"    return kkt_condition_check({m}, S, kkt_solve_scaled, norm1, "
                 f"{KKT_MIN_RCOND!r}, tmp, rcond);")
        L.append("}")
        return L

    def _condition_bound_lines(self):
        """A cheap, rigorous upper bound of ||S~^-1||_1 = ||L^-T diag(d)^-1 L^-1||_1
        <= ||L^-1||_inf ||L^-1||_1 / min d, with |L^-1| <= M(L)^-1 for the unit
        triangle (M: the comparison matrix, Higham, Accuracy and Stability, 8.2):
        one pass over L with |l| each way.  When it already proves the condition
        fine, the estimate's solves are skipped; near a singular configuration it
        does not, and the estimate decides."""
        m, ix, cols = self.m, self.index, self.plan.columns
        rows_of = {i: [] for i in range(m)}
        for k, rows in enumerate(cols):
            for i in rows:
                rows_of[i].append(k)
        L = ["    /* the estimate only where a cheap bound does not already clear it */"]
        for i in range(m):
            terms = "".join(f" + fabs(s{ix[(i, k)]}) * a{k}" for k in rows_of[i])
            L.append(f"    const double a{i} = 1.0{terms};")
        for k in reversed(range(m)):
            terms = "".join(f" + fabs(s{ix[(i, k)]}) * b{i}" for i in cols[k])
            L.append(f"    const double b{k} = 1.0{terms};")
        L.append("    double amax = a0, bmax = b0, dmin = s0;")
        for k in range(1, m):
            L.append(f"    amax = fmax(amax, a{k}); bmax = fmax(bmax, b{k}); dmin = fmin(dmin, s{k});")
        L.append("    const double bound = amax * bmax / dmin;")
        L.append(f"    if (norm1 * bound * {KKT_MIN_RCOND!r} <= 1.0) {{")
        L.append("        *rcond = 1.0 / (norm1 * bound);   /* a lower bound of the true one */")
        L.append("        return -1;")
        L.append("    }")
        return L

    def _scaled_solve_function(self):
        return (["/* S~ x = b in place with the factor of kkt_factor */",
                 "static void kkt_solve_scaled(const double *S, double *b) {"]
                + self._ldl_solve_lines(lambda k: f"b[{k}]", "    ") + ["}"])

    def _ldl_solve_lines(self, var, indent):
        """L diag(d) L^T x = b in place on the C variables var(0) .. var(m - 1)."""
        ix, cols = self.index, self.plan.columns
        L = []
        for k, rows in enumerate(cols):
            for i in rows:
                L.append(f"{indent}{var(i)} -= S[{ix[(i, k)]}] * {var(k)};")
        for k in range(self.m):
            L.append(f"{indent}{var(k)} /= S[{k}];")
        for k in reversed(range(self.m)):
            if cols[k]:
                terms = " + ".join(f"S[{ix[(i, k)]}] * {var(i)}" for i in cols[k])
                L.append(f"{indent}{var(k)} -= {terms};")
        return L

    def _kkt_solve_function(self):
        n, m, order = self.n, self.m, self.plan.order
        L = [f"/* the KKT system in place for nrhs right-hand sides, column c at r + c * {self.nz} */",
             "static void kkt_solve(const double *Minv, const double *Phi, const double *S,",
             "                      const double *D, double *r, int nrhs) {",
             "    for (int c = 0; c < nrhs; c++) {",
             f"        double *r1 = r + (size_t)c * {self.nz}, *r2 = r1 + {n};"]
        by_row = {k: [] for k in range(m)}
        by_col = {}
        for p, (k, col, _) in enumerate(self.phi):
            by_row[k].append((p, col))
            by_col.setdefault(col, []).append((p, k))
        # y = D (Phi M^-1 r1 - r2): the right-hand side of S~ (D^-1 mu)
        for k in range(m):
            terms = [f"Phi[{p}] * Minv[{col}] * r1[{col}]" for p, col in by_row[k]]
            L.append(f"        double y{k} = D[{k}] * ({' + '.join(terms) or '0.0'} - r2[{order[k]}]);")
        L.extend(self._ldl_solve_lines(lambda k: f"y{k}", "        "))
        # mu = D y, then a = M^-1 (r1 - Phi^T mu)
        for k in range(m):
            L.append(f"        y{k} *= D[{k}]; r2[{order[k]}] = y{k};")
        for col in range(n):
            terms = "".join(f" - Phi[{p}] * y{k}" for p, k in by_col.get(col, []))
            L.append(f"        r1[{col}] = Minv[{col}] * (r1[{col}]{terms});")
        L.append("    }")
        L.append("}")
        return L


def _ints(name, values):
    body = ", ".join(map(str, values)) if values else "0"
    return f"static const int {name}[{max(1, len(values))}] = {{{body}}};"
