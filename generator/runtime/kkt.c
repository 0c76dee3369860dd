/*
 * kkt.c -- solves with the KKT matrix of the multibody form through the
 * Schur complement of its diagonal mass matrix (see codegen_c._SchurSolve):
 *
 *     [M  Phi^T] [a ]   [r1]        S mu = Phi M^-1 r1 - r2,
 *     [Phi  0  ] [mu] = [r2]   =>   a  = M^-1 (r1 - Phi^T mu),
 *
 * with S = Phi M^-1 Phi^T scaled and factored by kkt_schur_factor.  r is
 * overwritten by [a; mu]; tmp holds m doubles.  No allocation.
 */
#include <math.h>

#include "model_interface.h"

int kkt_schur_factor(int m, double *S, double *D, int *piv, double scaled_pivot_tol)
{
    /* S = Phi M^-1 Phi^T is symmetric positive definite while Phi has full rank.
     * Scaled to unit diagonal, S~ = D S D with D = diag(S)^-1/2, its pivots measure
     * how close the constraints are to losing rank whatever the masses and units:
     * a pivot below scaled_pivot_tol means a (near-)singular configuration. */
    for (int i = 0; i < m; i++) {
        double sii = S[(size_t)i * m + i];
        if (!(sii > 0.0) || !isfinite(sii))
            return i;
        D[i] = 1.0 / sqrt(sii);
    }
    for (int i = 0; i < m; i++)
        for (int j = 0; j < m; j++)
            S[(size_t)i * m + j] *= D[i] * D[j];
    int info = dense_lu_factor(m, S, piv, 0.0);
    if (info >= 0)
        return info;
    for (int k = 0; k < m; k++)
        if (!(fabs(S[(size_t)k * m + k]) >= scaled_pivot_tol))
            return k;
    return -1;
}

void kkt_schur_solve(int n, int m, const double *Minv, const double *Phi, const double *S_lu,
                     const double *D, const int *piv, double *r, double *tmp)
{
    double *r1 = r, *r2 = r + n;
    for (int i = 0; i < m; i++) {
        const double *row = Phi + (size_t)i * n;
        double acc = -r2[i];
        for (int k = 0; k < n; k++)
            acc += row[k] * Minv[k] * r1[k];
        tmp[i] = acc;
    }
    /* S mu = t  <=>  S~ (D^-1 mu) = D t */
    for (int i = 0; i < m; i++) tmp[i] *= D[i];
    dense_lu_solve(m, S_lu, piv, tmp);
    for (int i = 0; i < m; i++) tmp[i] *= D[i];
    for (int k = 0; k < n; k++) {
        double acc = r1[k];
        for (int i = 0; i < m; i++)
            acc -= Phi[(size_t)i * n + k] * tmp[i];
        r1[k] = Minv[k] * acc;
    }
    for (int i = 0; i < m; i++)
        r2[i] = tmp[i];
}
