/*
 * dense_lu.c -- small dense LU factorization with partial pivoting for the
 * generated model code (mass matrices, constraint Jacobians).  No
 * allocation: the caller owns A and piv (ModelContext work/iwork).
 */
#include <math.h>

#include "model_interface.h"

int dense_lu_factor(int n, double *A, int *piv, double rel_tol)
{
    int i, j, k;
    double amax = 0.0, threshold;

    /* The singularity threshold is relative to the size of the original
     * entries, so that it does not depend on the units of the model.  A
     * non-finite entry makes the matrix unusable: report its column. */
    for (i = 0; i < n; ++i) {
        for (j = 0; j < n; ++j) {
            double a = fabs(A[(size_t)i * n + j]);
            if (!isfinite(a))
                return j;
            if (a > amax)
                amax = a;
        }
    }
    threshold = rel_tol > 0.0 ? rel_tol * amax : 0.0;

    for (k = 0; k < n; ++k) {
        double *row_k = A + (size_t)k * n;
        double pivot;
        int p = k;
        double pmax = fabs(row_k[k]);

        for (i = k + 1; i < n; ++i) {
            double a = fabs(A[(size_t)i * n + k]);
            if (a > pmax) {
                pmax = a;
                p = i;
            }
        }
        piv[k] = p;
        if (p != k) {
            /* Swap whole rows (LAPACK getrf convention), so that the stored
             * multipliers follow their rows and the solve only has to apply
             * the same interchanges to b. */
            double *row_p = A + (size_t)p * n;
            for (j = 0; j < n; ++j) {
                double t = row_k[j];
                row_k[j] = row_p[j];
                row_p[j] = t;
            }
        }

        pivot = row_k[k];
        /* Written so that a NaN pivot fails the test too. */
        if (!(isfinite(pivot) && pivot != 0.0 && fabs(pivot) >= threshold))
            return k;

        for (i = k + 1; i < n; ++i) {
            double *row_i = A + (size_t)i * n;
            double l = row_i[k] / pivot;
            row_i[k] = l;
            if (l != 0.0) {
                for (j = k + 1; j < n; ++j)
                    row_i[j] -= l * row_k[j];
            }
        }
    }
    return -1;
}

void dense_lu_solve(int n, const double *LU, const int *piv, double *b)
{
    int i, j;

    /* P b */
    for (i = 0; i < n; ++i) {
        int p = piv[i];
        if (p != i) {
            double t = b[i];
            b[i] = b[p];
            b[p] = t;
        }
    }
    /* L z = P b, unit lower triangle */
    for (i = 1; i < n; ++i) {
        const double *row = LU + (size_t)i * n;
        double s = b[i];
        for (j = 0; j < i; ++j)
            s -= row[j] * b[j];
        b[i] = s;
    }
    /* U x = z */
    for (i = n - 1; i >= 0; --i) {
        const double *row = LU + (size_t)i * n;
        double s = b[i];
        for (j = i + 1; j < n; ++j)
            s -= row[j] * b[j];
        b[i] = s / row[i];
    }
}
