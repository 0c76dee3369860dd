/*
 * solvers.h -- the embedded ODE solvers of the Co-Simulation layer
 * (solvers.c): Dormand-Prince 5(4), the Rosenbrock-W method ROS34PW2,
 * DOP853 and the variable-order Adams method.
 * Independent of FMI: the system is reached through callbacks, and all
 * memory is the caller's (sized by ode_work_size / ode_iwork_size and
 * allocated once).  Internal to the FMU (hidden visibility).
 */
#ifndef SOLVERS_H
#define SOLVERS_H

#include <stddef.h>

#include "fmi2_prefix.h" /* link names: ode_integrate & co. get FMI2_FUNCTION_PREFIX */

#define ODE_DORMAND_PRINCE 1
#define ODE_ROSENBROCK 2
#define ODE_DOP853 3
#define ODE_ADAMS 4 /* its own driver and history: ode_adams_integrate */

/* Return codes of the callbacks and of ode_integrate. */
#define ODE_OK 0
#define ODE_MODEL_ERROR 1 /* the model failed and has logged why */
#define ODE_NOT_FINITE 2  /* (rhs only) a derivative is not finite: the step is retried smaller */
#define ODE_FAILED 3      /* the solver failed and has logged why (a Jacobian
                             or a stage that is not finite, a singular W) */
/* ode_integrate only; each logged, so that the caller can say which failure it
 * was without reading the message (fmi2_co_simulation.c: cs_failure) */
#define ODE_STEP_LIMIT 4     /* max_steps attempts did not reach t_end */
#define ODE_STIFF 5          /* the same, and the explicit method's steps were
                                stability-limited (stiffness detected) */
#define ODE_STEP_UNDERFLOW 6 /* the step size fell below rounding */
#define ODE_BUDGET 7         /* the caller's budget said stop */

/* Stiffness detection of the explicit methods (Hairer's dopri5.f, dop853.f):
 * after every accepted step h |lambda| is estimated from the last two stages
 * at t + h; ODE_STIFF_STEPS estimates at the method's stability boundary,
 * without ODE_NONSTIFF_STEPS below it in a row in between, mean stiff. */
#define ODE_STIFF_STEPS 15
#define ODE_NONSTIFF_STEPS 6

struct OdeStatistics;

typedef struct OdeSystem {
    size_t n;       /* states */
    size_t n_block; /* model states: n is a multiple of it, and the Jacobian of
                       the whole system is block lower-triangular with every
                       diagonal block equal to the n_block x n_block J */
    size_t n_error; /* the first n_error states take part in the error norm */
    int time_dependent; /* f depends on t explicitly (the Rosenbrock method
                           then takes df/dt, by a difference in t) */
    const double *nominal; /* n positive nominal values */
    const char *const *names; /* n state names, for messages */
    void *user;
    int (*rhs)(void *user, double t, const double *x, double *dx);
    /* J (n_block x n_block, row-major) at (t, x); only for ODE_ROSENBROCK;
     * NULL if the model has none (messages then suggest no Rosenbrock method) */
    int (*jacobian)(void *user, double t, const double *x, double *J);
    /* dv = (df/dx) v of the whole system at (t, x), exact; for the
     * Rosenbrock method's sensitivity coupling (without it, none) */
    int (*directional)(void *user, double t, const double *x, const double *v,
                       double *dv);
    void (*log)(void *user, const char *fmt, ...)
#if defined(__GNUC__)
        __attribute__((format(printf, 2, 3)))
#endif
        ;
    /* the caller's budget, asked before every step attempt with the
     * statistics so far: nonzero (after logging why) stops the integration
     * with ODE_BUDGET.  NULL: no budget. */
    int (*budget)(void *budget_user, const struct OdeStatistics *stats, double t);
    void *budget_user;
    /* told every accepted point (t, x) after the step; nonzero: the model
     * failed (and has logged why).  NULL: nobody needs to know. */
    int (*accept)(void *user, double t, const double *x);
} OdeSystem;

typedef struct OdeSettings {
    double rtol;         /* relative tolerance, > 0 */
    double atol_scale;   /* absolute tolerance of x_i: rtol * atol_scale * nominal_i */
    double max_step;     /* largest step, 0: no limit */
    double initial_step; /* first step, 0: estimated */
    int max_steps;       /* largest number of step attempts per ode_integrate call */
    int sensitivity_coupling; /* Rosenbrock: W includes d(der(s))/dx of the
                                 sensitivity blocks (see solvers.c) */
} OdeSettings;

typedef struct OdeStatistics {
    int steps, rejected_steps, rhs_evaluations, jacobian_evaluations,
        lu_decompositions;
    int stability_limited_steps; /* accepted explicit steps at the stability boundary */
} OdeStatistics;

/* Carried from one ode_integrate call to the next (part of the FMU state). */
typedef struct OdeHistory {
    double h_next;   /* next step size; 0: estimate it */
    double err_prev; /* last accepted error norm, for the PI controller */
    /* stiffness detection: accepted steps at the stability boundary, and
     * below it in a row since the last one */
    int stiff_steps, nonstiff_steps;
} OdeHistory;

/* Dense output of the last accepted step, from t_old over h (Hairer's form,
 * theta = (t - t_old) / h, theta1 = 1 - theta):
 *   x(t) = c0 + theta (c1 + theta1 (c2 + theta (c3 + theta1 (c4 + theta (c5
 *          + theta1 (c6 + theta c7))))))
 * c = ODE_DENSE_VECTORS n doubles, c_k = c + k n.  Dormand-Prince: its
 * 4th-order continuous extension (c5 = c6 = c7 = 0); Rosenbrock: the cubic
 * Hermite interpolant (c4 = ... = 0), which has the method's order 3;
 * DOP853: its 7th-order one. */
#define ODE_DENSE_VECTORS 8
typedef struct OdeDense {
    double t_old, h;
    double *c;
} OdeDense;

/* x at t (t_old <= t <= t_old + h) into out (n doubles) */
void ode_dense_evaluate(const OdeDense *dense, size_t n, double t, double *out);

/* Stiff: the last steps were stability-limited (dopri5.f's test), or most of
 * the accepted steps so far were (at tight tolerances the local test flickers
 * while accuracy and stability limit the steps in turn). */
#define ode_stiff(stiff_steps, stability_limited_steps, steps)                 \
    ((stiff_steps) >= ODE_STIFF_STEPS ||                                       \
     2L * (stability_limited_steps) > (long)(steps))

/* ---- the Adams method ------------------------------------------------------
 * Variable-order (1 to 12), variable-step Adams-Bashforth-Moulton in PECE
 * form on modified divided differences (Shampine & Gordon, "Computer
 * solution of ordinary differential equations", 1975: their STEP and
 * INTRP), with the max-norm error control of the other methods.  Two
 * right-hand sides per step whatever the order, and its interpolant is the
 * method's own polynomial (no extra right-hand sides): on small models at
 * moderate tolerances it needs the fewest evaluations of all the methods
 * here.  Its history -- the order, the step-size ratios and the divided
 * differences phi (ODE_ADAMS_COLUMNS n doubles, the caller's) -- is part of
 * the FMU state.  The coefficient arrays are indexed from 1, as in the
 * published algorithm (index 0 unused). */
#define ODE_ADAMS_MAX_ORDER 12
#define ODE_ADAMS_COLUMNS (ODE_ADAMS_MAX_ORDER + 2)
typedef struct OdeAdams {
    int started; /* 0: the next step starts the method (order 1) */
    int k, k_old; /* order of the next step, of the last accepted one */
    int ns;       /* steps taken with the current step size */
    int phase1;   /* start phase: order and step rise on every step */
    int pending;  /* 1: columns 1..k_old still lack the last accepted step's
                     difference (column k_old + 1); the next prediction adds it */
    double h, h_old; /* next step size, last accepted one */
    double psi[ODE_ADAMS_MAX_ORDER + 2], alpha[ODE_ADAMS_MAX_ORDER + 2],
        beta[ODE_ADAMS_MAX_ORDER + 2], sig[ODE_ADAMS_MAX_ORDER + 2],
        v[ODE_ADAMS_MAX_ORDER + 2], w[ODE_ADAMS_MAX_ORDER + 2],
        g[ODE_ADAMS_MAX_ORDER + 2];
} OdeAdams;

/* ode_integrate's contract with the Adams method: f must hold f(*t, x) on
 * return (*f_valid = 1 on success: it is phi's first column), and instead of
 * an OdeDense the history interpolates (ode_adams_evaluate).  adams->started
 * = 0 starts it afresh from (*t, x). */
int ode_adams_integrate(const OdeSystem *sys, const OdeSettings *settings,
                        double *t, double t_end, double t_limit, double *x,
                        double *f, int *f_valid, OdeAdams *adams, double *phi,
                        OdeStatistics *stats, double *work);

/* x at t (within the last accepted step, which ended at t_now in x) into out */
void ode_adams_evaluate(const OdeAdams *adams, const double *phi, size_t n,
                        double t_now, const double *x, double t, double *out);

/* NULL if the history is one the method can continue from (a restored FMU
 * state), else what is wrong with it */
const char *ode_adams_invalid(const OdeAdams *adams, const double *phi, size_t n);

size_t ode_work_size(size_t n, size_t n_block);
size_t ode_iwork_size(size_t n_block);

/* Integrate from *t to t_end (> *t) with `method`.  x: the state at *t, on
 * return the state at the new *t.  f: n doubles; if *f_valid on entry they
 * hold f(*t, x); on return *f_valid says whether they hold f at the new
 * (*t, x).  Steps may go past t_end up to t_limit (>= t_end), never beyond:
 * on success t_end <= *t <= t_limit, *t == t_end exactly when t_limit ==
 * t_end, and if dense != NULL it holds the dense output of the last step
 * (which covers t_end; the Rosenbrock method then evaluates f at the new
 * point, *f_valid = 1; DOP853 only when that step ends past t_end, the one
 * case where a caller interpolates).  On failure (any other code than
 * ODE_OK, logged) *t and x are the last accepted point. */
int ode_integrate(int method, const OdeSystem *sys, const OdeSettings *settings,
                  double *t, double t_end, double t_limit, double *x, double *f,
                  int *f_valid, OdeHistory *history, OdeStatistics *stats,
                  OdeDense *dense, double *work, int *iwork);

#endif /* SOLVERS_H */
