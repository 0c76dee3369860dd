/*
 * kkt.c -- solves with the KKT matrix of the multibody form through the
 * Schur complement of its diagonal mass matrix (see codegen_c._SchurSolve):
 *
 *     [M  Phi^T] [a ]   [r1]        S mu = Phi M^-1 r1 - r2,
 *     [Phi  0  ] [mu] = [r2]   =>   a  = M^-1 (r1 - Phi^T mu),
 *
 * with S = Phi M^-1 Phi^T scaled and factored by kkt_schur_factor.
 *
 * Measured on the loader (callgrind, one evaluation with all sensitivities):
 * the linear algebra here was 84 % of the instructions when Phi was used
 * dense and S factored by LU with pivoting.  So Phi comes in compressed rows
 * (each constraint row touches the coordinates of at most two bodies: 75 of
 * 552 entries on the loader), all right-hand sides of one matrix are solved
 * in one call, and S, symmetric positive definite while the
 * constraints are independent, is factored by LU with partial pivoting (see
 * kkt_schur_factor for why not Cholesky).  No allocation: tmp (the
 * caller's, m x batch doubles) holds up to `batch` right-hand sides of S side
 * by side.
 */
#include <math.h>

#include "model_interface.h"

int kkt_schur_factor(int m, double *S, double *D, int *piv, double scaled_pivot_tol)
{
    /* S = Phi M^-1 Phi^T is symmetric positive definite while Phi has full rank.
     * Scaled to unit diagonal, S~ = D S D with D = diag(S)^-1/2, its pivots measure
     * how close the constraints are to losing rank whatever the masses and units:
     * a pivot below scaled_pivot_tol means a (near-)singular configuration.  LU
     * with partial pivoting, not Cholesky: its row exchanges push the small pivot
     * of a nearly dependent set of rows to the end, where the check sees it (an
     * unpivoted Cholesky factor can keep every pivot above the bound while S~ is
     * nearly singular; measured on the slider-crank run into its singular pose). */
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

void kkt_schur_solve(int n, int m, const double *Minv, const int *phi_row_start,
                     const int *phi_col, const double *Phi, const double *S_lu,
                     const double *D, const int *piv, double *r, int nrhs, int stride,
                     double *tmp, int batch)
{
    for (int c0 = 0; c0 < nrhs; c0 += batch) {
        const int nb = nrhs - c0 < batch ? nrhs - c0 : batch;
        /* tmp <- D (Phi M^-1 r1 - r2), column by column: the right-hand sides
         * of S~ (D^-1 mu) */
        for (int c = 0; c < nb; c++) {
            const double *r1 = r + (size_t)(c0 + c) * stride, *r2 = r1 + n;
            for (int i = 0; i < m; i++) {
                double acc = -r2[i];
                for (int p = phi_row_start[i]; p < phi_row_start[i + 1]; p++)
                    acc += Phi[p] * Minv[phi_col[p]] * r1[phi_col[p]];
                tmp[(size_t)i * nb + c] = acc * D[i];
            }
        }
        dense_lu_solve_columns(m, S_lu, piv, tmp, nb);
        /* mu = D y into r2, then a = M^-1 (r1 - Phi^T mu) */
        for (int c = 0; c < nb; c++) {
            double *r1 = r + (size_t)(c0 + c) * stride, *r2 = r1 + n;
            for (int i = 0; i < m; i++)
                r2[i] = tmp[(size_t)i * nb + c] * D[i];
            for (int i = 0; i < m; i++)
                for (int p = phi_row_start[i]; p < phi_row_start[i + 1]; p++)
                    r1[phi_col[p]] -= Phi[p] * r2[i];
            for (int k = 0; k < n; k++)
                r1[k] *= Minv[k];
        }
    }
}
