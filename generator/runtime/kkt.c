/*
 * kkt.c -- solves with the KKT matrix of the multibody form through the
 * Schur complement of its diagonal mass matrix (see codegen_c._SchurSolve):
 *
 *     [M  Phi^T] [a ]   [r1]        S mu = Phi M^-1 r1 - r2,
 *     [Phi  0  ] [mu] = [r2]   =>   a  = M^-1 (r1 - Phi^T mu),
 *
 * with S = Phi M^-1 Phi^T already factored by dense_lu_factor.  r is
 * overwritten by [a; mu]; tmp holds m doubles.  No allocation.
 */
#include "model_interface.h"

void kkt_schur_solve(int n, int m, const double *Minv, const double *Phi, const double *S_lu,
                     const int *piv, double *r, double *tmp)
{
    double *r1 = r, *r2 = r + n;
    for (int i = 0; i < m; i++) {
        const double *row = Phi + (size_t)i * n;
        double acc = -r2[i];
        for (int k = 0; k < n; k++)
            acc += row[k] * Minv[k] * r1[k];
        tmp[i] = acc;
    }
    dense_lu_solve(m, S_lu, piv, tmp);
    for (int k = 0; k < n; k++) {
        double acc = r1[k];
        for (int i = 0; i < m; i++)
            acc -= Phi[(size_t)i * n + k] * tmp[i];
        r1[k] = Minv[k] * acc;
    }
    for (int i = 0; i < m; i++)
        r2[i] = tmp[i];
}
