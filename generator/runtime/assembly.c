/*
 * assembly.c -- consistent initial state of a constrained multibody model
 * (Newton on the position constraints, then the velocity constraints and
 * the sensitivity initial conditions; thesis 3.1.3).  Written once for all
 * models; the model supplies Phi, Phi_q and the constraint sensitivities.
 * No allocation: scratch comes from the instance (ctx->work / iwork), after
 * the part the model's evaluate() uses.
 */
#include <math.h>

#include "model_interface.h"

/* a given dependent initial velocity that differs from the velocity
 * constraints' value by more than this times max(1, the largest velocity
 * given or solved) is an error (the generator's multibody.VELOCITY_MISMATCH) */
#define VELOCITY_MISMATCH 1e-8

/* Choose m dependent columns of Phi_q (m x n) by Gaussian elimination with
 * full pivoting; the columns flagged in `late` (may be NULL: coordinates whose
 * initial velocity is given) are pivots only when no other column can be, so
 * that they stay independent where the constraints allow it (the generator's
 * _pivot_dependent makes the same choice).  Returns -1, or the original index
 * of a row that has no pivot left (the rows are linearly dependent: a
 * redundant joint set). */
static int choose_dependent(int n, int m, double *a, const int *late, int *dep, int *rows,
                            int *cols)
{
    double amax = 0.0;
    for (int i = 0; i < m * n; i++)
        if (fabs(a[i]) > amax) amax = fabs(a[i]);
    for (int i = 0; i < m; i++) rows[i] = i;
    for (int j = 0; j < n; j++) cols[j] = j;
    for (int k = 0; k < m; k++) {
        int pi = k, pj = k;
        double best = -1.0;
        for (int early_only = (late != NULL); early_only >= 0; early_only--) {
            best = -1.0;
            for (int i = k; i < m; i++)
                for (int j = k; j < n; j++) {
                    if (early_only && late[cols[j]]) continue;
                    double v = fabs(a[rows[i] * n + cols[j]]);
                    if (v > best) { best = v; pi = i; pj = j; }
                }
            if (best > 1e-10 * amax) break;
        }
        if (!(best > 1e-10 * amax) || !isfinite(best))
            return rows[k];
        int tr = rows[k]; rows[k] = rows[pi]; rows[pi] = tr;
        int tc = cols[k]; cols[k] = cols[pj]; cols[pj] = tc;
        double piv = a[rows[k] * n + cols[k]];
        for (int i = k + 1; i < m; i++) {
            double f = a[rows[i] * n + cols[k]] / piv;
            for (int j = k; j < n; j++)
                a[rows[i] * n + cols[j]] -= f * a[rows[k] * n + cols[j]];
        }
        dep[k] = cols[k];
    }
    return -1;
}

/* The factors of B = Phi_q[:, dep]: the model's sparse LU where it has one
 * and its pivot sequence is safe here (*sparse = 1), else the dense pivoted
 * LU.  Returns -1 or the failing row position. */
static int factor_dependent(const ConstraintSystem *cs, const double *phi_q, const int *dep,
                            double *B, int *piv, int *sparse)
{
    const int n = cs->n, m = cs->m;
    *sparse = cs->sparse_factor != NULL && cs->sparse_factor(phi_q, B);
    if (*sparse)
        return -1;
    for (int i = 0; i < m; i++)
        for (int k = 0; k < m; k++)
            B[i * m + k] = phi_q[i * n + dep[k]];
    return dense_lu_factor(m, B, piv, 1e-12);
}

/* count right-hand sides b (m apart) to B^-1 b with factor_dependent's factors */
static void solve_dependent(const ConstraintSystem *cs, const double *B, const int *piv,
                            int sparse, double *b, int count)
{
    if (sparse) {
        cs->sparse_solve(B, b, count);
        return;
    }
    for (int c = 0; c < count; c++)
        dense_lu_solve(cs->m, B, piv, b + (size_t)c * cs->m);
}

static int worst_row(int m, const double *phi)
{
    int w = 0;
    for (int i = 1; i < m; i++)
        if (!(fabs(phi[i]) <= fabs(phi[w]))) w = i;   /* NaN counts as worst */
    return w;
}

int assemble_initial_state(const ModelContext *ctx, const ConstraintSystem *cs, double t0,
                           double *x)
{
    const int n = cs->n, m = cs->m, ns = cs->n_sens, nb = cs->n_model_states;
    const double *p = ctx->p;
    /* scratch after the model's own part is not needed: evaluate() is not running */
    double *phi = ctx->work;
    double *phi_q = phi + m;
    double *B = phi_q + (size_t)m * n;
    double *rhs = B + (size_t)m * m;                    /* m * max(ns, 1) */
    int *dep = ctx->iwork;                               /* m */
    int *piv = dep + m;                                  /* m */
    int *cols = piv + m;                                 /* n (full pivoting) */
    int bad;

    if (m == 0)
        return MODEL_OK;
    cs->phi(p, t0, x, phi, phi_q);
    if (cs->independent) {
        int *held = cols;   /* n flags */
        for (int j = 0; j < n; j++) held[j] = 0;
        for (int k = 0; k < n - m; k++) held[cs->independent[k]] = 1;
        for (int j = 0, k = 0; j < n; j++)
            if (!held[j]) dep[k++] = j;
    } else {
        /* elimination works in place on Phi_q; evaluate it again afterwards */
        bad = choose_dependent(n, m, phi_q, cs->given_velocity, dep, piv, cols);
        if (bad >= 0) {
            ctx->log_error(ctx->instance,
                           "%s: the constraint Jacobian Phi_q is rank deficient "
                           "at t = %g: the pose is singular (or the joints are "
                           "redundant) there, %s is a combination of the other "
                           "joints' rows", cs->what, t0, cs->row_labels[bad]);
            return MODEL_ERROR;
        }
        cs->phi(p, t0, x, phi, phi_q);
    }

    if (cs->max_start_residual > 0.0) {
        int w = worst_row(m, phi);
        if (!(fabs(phi[w]) <= cs->max_start_residual)) {
            ctx->log_error(ctx->instance,
                           "%s: the guess is too far from the constraints at t = %g "
                           "(%s: residual %g, limit %g)", cs->what, t0,
                           cs->row_labels[w], phi[w], cs->max_start_residual);
            return MODEL_ERROR;
        }
    }

    /* Newton on the dependent coordinates (the velocity and sensitivity solves
     * below factor B again at the final pose: the polishing step's factors,
     * a step away, would leave noise of the Newton tolerance's size in the
     * velocities, which the Adams method's high differences amplify) */
    int converged = 0, iter, polished = 0, sparse = 0;
    for (iter = 0; iter <= cs->max_iterations; iter++) {
        int w = worst_row(m, phi);
        if (!isfinite(phi[w])) break;
        if (fabs(phi[w]) <= cs->tolerance) {
            if (polished >= cs->polish) { converged = 1; break; }
            polished++;
        }
        if (iter == cs->max_iterations) break;
        bad = factor_dependent(cs, phi_q, dep, B, piv, &sparse);
        if (bad >= 0) {
            ctx->log_error(ctx->instance,
                           "%s: Phi_q is singular for the dependent coordinates "
                           "at Newton iteration %d (t = %g): the coordinate partition is "
                           "singular here; worst constraint row: %s (residual %g)",
                           cs->what, iter, t0, cs->row_labels[w], phi[w]);
            return MODEL_ERROR;
        }
        for (int i = 0; i < m; i++) rhs[i] = -phi[i];
        solve_dependent(cs, B, piv, sparse, rhs, 1);
        for (int k = 0; k < m; k++) x[dep[k]] += rhs[k];
        cs->phi(p, t0, x, phi, phi_q);
    }
    if (!converged) {
        int w = worst_row(m, phi);
        ctx->log_error(ctx->instance,
                       "%s failed: Newton did not converge in %d iterations "
                       "(t = %g); worst constraint row: %s with residual %g (tolerance %g). "
                       "The pose cannot be assembled with these parameters",
                       cs->what, iter, t0, cs->row_labels[w], phi[w], cs->tolerance);
        return MODEL_ERROR;
    }

    /* velocities: Phi_q dq = -Phi_t with the independent velocities held */
    bad = factor_dependent(cs, phi_q, dep, B, piv, &sparse);
    if (bad >= 0) {
        ctx->log_error(ctx->instance, "%s: Phi_q is singular at the assembled "
                       "pose (t = %g) near %s", cs->what, t0, cs->row_labels[bad < m ? bad : 0]);
        return MODEL_ERROR;
    }
    cs->velocity(p, t0, x, rhs);
    for (int i = 0; i < m; i++) rhs[i] = -rhs[i];
    solve_dependent(cs, B, piv, sparse, rhs, 1);
    if (cs->given_velocity != NULL) {
        /* a given dependent velocity is the guess, so the correction is its error */
        double vmax = 1.0;
        for (int j = 0; j < n; j++)
            if (fabs(x[n + j]) > vmax) vmax = fabs(x[n + j]);
        for (int k = 0; k < m; k++)
            if (fabs(x[n + dep[k]] + rhs[k]) > vmax) vmax = fabs(x[n + dep[k]] + rhs[k]);
        for (int k = 0; k < m; k++) {
            if (!cs->given_velocity[dep[k]] || fabs(rhs[k]) <= VELOCITY_MISMATCH * vmax)
                continue;
            ctx->log_error(ctx->instance,
                           "%s: %s: the initial velocity is given as %.10g, but the "
                           "velocity constraints give %.10g at t = %g; it is a dependent "
                           "coordinate (its velocity follows from the independent ones): "
                           "leave it None or give a value the joints allow",
                           cs->what, cs->coordinate_labels[dep[k]], x[n + dep[k]],
                           x[n + dep[k]] + rhs[k], t0);
            return MODEL_ERROR;
        }
    }
    for (int k = 0; k < m; k++) x[n + dep[k]] += rhs[k];

    /* sensitivities: Phi_q q_p = -Phi_p, then the velocity level, same B */
    if (ns > 0) {
        const size_t all = (size_t)m * ns;
        cs->position_sensitivity(p, t0, x, rhs);
        for (size_t i = 0; i < all; i++) rhs[i] = -rhs[i];
        solve_dependent(cs, B, piv, sparse, rhs, ns);
        for (int j = 0; j < ns; j++)
            for (int k = 0; k < m; k++) x[(size_t)nb * (j + 1) + dep[k]] += rhs[(size_t)j * m + k];
        cs->velocity_sensitivity(p, t0, x, rhs);
        for (size_t i = 0; i < all; i++) rhs[i] = -rhs[i];
        solve_dependent(cs, B, piv, sparse, rhs, ns);
        for (int j = 0; j < ns; j++)
            for (int k = 0; k < m; k++)
                x[(size_t)nb * (j + 1) + n + dep[k]] += rhs[(size_t)j * m + k];
    }
    return MODEL_OK;
}
