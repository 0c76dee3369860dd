/*
 * fake_model.c -- a hand-written stand-in for a generated model.c, used to
 * test the FMI runtime: the damped oscillator
 *
 *     m x'' = -k x - c x'        x(0) = x0, x'(0) = 0
 *
 * with states (x, v) and the output energy = m v^2 / 2 + k x^2 / 2.  The
 * acceleration is obtained by solving the 1x1 "mass matrix" system m a = f
 * with dense_lu_factor/dense_lu_solve, as generated code does for real
 * mechanisms, so that those helpers are exercised too.
 */
#include <math.h>

#include "model_interface.h"

enum { P_M, P_K, P_C, P_X0, N_P };
enum { X_X, X_V, N_X };

static const char *const parameter_names[N_P] = {"m", "k", "c", "x0"};
static const double parameter_start[N_P] = {1.0, 4.0, 0.4, 1.0};
static const char *const state_names[N_X] = {"x", "v"};
static const double state_nominals[N_X] = {1.0, 1.0};
static const char *const output_names[1] = {"energy"};

static int check_parameters(const ModelContext *ctx)
{
    const double *p = ctx->p;
    int status = MODEL_OK;
    int i;

    /* !(m > 0) also rejects NaN. */
    if (!(p[P_M] > 0.0) || !isfinite(p[P_M])) {
        ctx->log_error(ctx->instance,
                       "parameter m = %g is not allowed: it must be positive "
                       "and finite", p[P_M]);
        status = MODEL_ERROR;
    }
    for (i = P_K; i <= P_C; ++i) {
        if (!(p[i] >= 0.0) || !isfinite(p[i])) {
            ctx->log_error(ctx->instance,
                           "parameter %s = %g is not allowed: it must be "
                           "non-negative and finite", parameter_names[i], p[i]);
            status = MODEL_ERROR;
        }
    }
    if (!isfinite(p[P_X0])) {
        ctx->log_error(ctx->instance,
                       "parameter x0 = %g is not allowed: it must be finite",
                       p[P_X0]);
        status = MODEL_ERROR;
    }
    return status;
}

static int initial_state(const ModelContext *ctx, double t0, double *x)
{
    (void)t0;
    x[X_X] = ctx->p[P_X0];
    x[X_V] = 0.0;
    return MODEL_OK;
}

static int evaluate(const ModelContext *ctx, double t, const double *x,
                    double *dx, double *y)
{
    const double *p = ctx->p;
    double *M = ctx->work;     /* 1x1 mass matrix */
    double *f = ctx->work + 1; /* right-hand side, becomes the acceleration */
    int failed;

    (void)t;
    M[0] = p[P_M];
    f[0] = -p[P_K] * x[X_X] - p[P_C] * x[X_V];
    failed = dense_lu_factor(1, M, ctx->iwork, 1e-12);
    if (failed >= 0) {
        ctx->log_error(ctx->instance,
                       "singular mass matrix (column %d) at t=%g", failed, t);
        return MODEL_ERROR;
    }
    dense_lu_solve(1, M, ctx->iwork, f);

    dx[X_X] = x[X_V];
    dx[X_V] = f[0];
    if (y != NULL)
        y[0] = 0.5 * p[P_M] * x[X_V] * x[X_V] + 0.5 * p[P_K] * x[X_X] * x[X_X];
    return MODEL_OK;
}

/* J = [[0, 1], [-k/m, -c/m]] */
static int state_jacobian(const ModelContext *ctx, double t, const double *x,
                          double *J)
{
    const double *p = ctx->p;
    (void)t;
    (void)x;
    J[0] = 0.0;
    J[1] = 1.0;
    J[2] = -p[P_K] / p[P_M];
    J[3] = -p[P_C] / p[P_M];
    return MODEL_OK;
}

static int directional_derivative(const ModelContext *ctx, double t,
                                  const double *x, const double *v,
                                  double *dv, double *dy)
{
    const double *p = ctx->p;
    (void)t;
    dv[X_X] = v[X_V];
    dv[X_V] = (-p[P_K] * v[X_X] - p[P_C] * v[X_V]) / p[P_M];
    if (dy != NULL)
        dy[0] = p[P_M] * x[X_V] * v[X_V] + p[P_K] * x[X_X] * v[X_X];
    return MODEL_OK;
}

const ModelInfo model_info = {
    "fake_oscillator",
    "{8c4e810f-3df3-4a00-8276-176fa3c9f000}",
    N_P,
    N_X,
    1, /* n_outputs */
    2, /* n_work: M, f */
    1, /* n_iwork: one pivot */
    parameter_names,
    parameter_start,
    state_names,
    state_nominals,
    output_names,
    check_parameters,
    initial_state,
    evaluate,
    N_X, /* n_model_states: no sensitivity states */
    state_jacobian,
    directional_derivative,
    0, /* time_dependent: autonomous */
    0, /* n_memory: none */
    NULL, /* accept: nothing to remember */
};
