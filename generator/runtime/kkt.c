/*
 * kkt.c -- the singularity check of the multibody KKT solves.
 *
 * The generated model factors the unit-diagonal Schur complement
 * S~ = D Phi M^-1 Phi^T D = L diag(d) L^T without pivoting, in a
 * fill-reducing order fixed at generation time (generator/schur_c.py).  S~
 * is symmetric positive definite while the constraints are independent, so
 * no pivoting is needed for stability; but then the pivots do not reveal
 * near-dependence reliably (an unpivoted factor can keep every pivot near 1
 * while S~ is nearly singular; measured on the slider-crank run into its
 * singular pose).  So the check is on the reciprocal condition number of
 * S~, estimated in the 1-norm from the factor in a few solves (Hager 1984,
 * Higham 1988, as LAPACK's dpocon): a lower bound on ||S~^-1||_1, in
 * practice within a factor 3 (tests/generator/test_schur_solve.py).  The generated
 * kkt_factor calls it only where its cheap upper bound of ||S~^-1||_1 does
 * not already clear the configuration.
 */
#include <math.h>

#include "model_interface.h"

/* ||y||_1, and in *largest the index of y's largest entry in magnitude */
static double norm1_and_largest(int m, const double *y, int *largest)
{
    double sum = 0.0;
    *largest = 0;
    for (int i = 0; i < m; i++) {
        sum += fabs(y[i]);
        if (fabs(y[i]) > fabs(y[*largest]))
            *largest = i;
    }
    return sum;
}

int kkt_condition_check(int m, const double *F, void (*solve)(const double *F, double *b),
                        double norm1, double min_rcond, double *y, double *rcond)
{
    for (int i = 0; i < m; i++)
        y[i] = 1.0 / m;
    solve(F, y);
    int worst;
    double estimate = norm1_and_largest(m, y, &worst);
    int unit = -1;   /* the last x: uniform (-1) or the unit vector e_unit */
    for (int iteration = 0; iteration < 5; iteration++) {
        for (int i = 0; i < m; i++)
            y[i] = y[i] >= 0.0 ? 1.0 : -1.0;
        solve(F, y);   /* z = S~^-1 sign(y); S~ is symmetric */
        double zx = 0.0;   /* z . x */
        if (unit < 0) {
            for (int i = 0; i < m; i++)
                zx += y[i] / m;
        } else {
            zx = y[unit];
        }
        int j;
        norm1_and_largest(m, y, &j);
        if (!(fabs(y[j]) > zx) || j == unit)
            break;
        unit = j;
        for (int i = 0; i < m; i++)
            y[i] = i == unit ? 1.0 : 0.0;
        solve(F, y);
        int next_worst;
        const double next = norm1_and_largest(m, y, &next_worst);
        if (!(next > estimate))
            break;
        estimate = next;
        worst = next_worst;
    }
    /* the row where S~^-1 is largest: the constraint most involved in the
     * near-dependence, which the error message names */
    *rcond = 1.0 / (norm1 * estimate);
    return *rcond >= min_rcond ? -1 : worst;
}
