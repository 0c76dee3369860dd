/*
 * solvers.c -- embedded ODE solvers for fmi2DoStep (fmi2_co_simulation.c).
 *
 * Both methods share the error norm and the step-size control:
 *
 *   error norm   err = max_i |e_i| / sk_i over the first N = n_error
 *                states, sk_i = atol_i + rtol max(|x_i|, |x1_i|),
 *                atol_i = rtol * atol_scale * nominal_i;  a step is accepted
 *                if err <= 1.
 *   step control PI controller (Gustafsson; the variant of Hairer's DOPRI5):
 *                h_new = h / clamp(err^a / err_prev^beta / 0.9), a = 1/k -
 *                0.75 beta, beta = 0.04, k the order of the error estimate
 *                plus one; after a rejection the step only shrinks.  Steps are
 *                clipped to a limit (the end of the communication step, or
 *                with dense output the stop time), and that clipping does
 *                not reduce the step size carried to the next step.  A
 *                non-finite derivative or state in a trial step rejects it
 *                (h / 4).
 *   dense output the last step of a call is kept as an interpolant (OdeDense),
 *                so a caller can step past communication points and
 *                interpolate there instead of cutting steps at each.
 *
 * Dormand-Prince 5(4) (Hairer, Norsett, Wanner I, II.5): 7 stages, FSAL,
 * so 6 right-hand sides per step.
 *
 * ROS34PW2 (Rang & Angermann, BIT 45 (2005) 761-787): a Rosenbrock-W method
 * of order 3 with an embedded method of order 2, 4 stages, stiffly accurate
 * and L-stable.  Chosen because it is a W-method: its order conditions hold
 * for ANY matrix W in the stage equations, not only the exact Jacobian.
 * That lets us
 *   - use the sensitivity system's block lower-triangular Jacobian
 *         W = [J 0 ... ; B_1 J 0 ... ; B_2 0 J ...],  B_j = d(J s_j + f_p_j)/dx
 *     (J = state_jacobian, the model states' exact Jacobian) with B_j v
 *     from the model's exact directional derivative: one per stage, and
 *     one LU of the n_model_states x n_model_states matrix I - gamma h J
 *     per step serves every block (the system is solved by block forward
 *     substitution).  Without the B_j (sensitivity_coupling = 0: W =
 *     diag(J, ..., J)) the order is the same but the sensitivities' error
 *     constants are not: at the same steps their global error is 2-6x
 *     larger (measured on a pendulum chain and the double slider); and
 *     with the df/dt term below, the uncoupled sensitivities of the loader
 *     come out 30-330x less accurate than its states;
 *   - take df/dt of non-autonomous systems (sys->time_dependent) as a
 *     forward difference in t, once per accepted point (Hairer's RODAS
 *     does the same).  Dropping it (a zero time column of W) would cost no
 *     order either, but measured on the loader it made the local error of
 *     the cost integral 3x its error estimate (both ~h^5), so that the
 *     cost came out 1600x cs_rtol off at cs_rtol 1e-6; with the term its
 *     local error at the same step is 1e6 times smaller;
 *   - keep J for all attempts at the same point.
 * A classical Rosenbrock method (RODAS, ROS3P) would lose order with the
 * block-diagonal W or an approximate df/dt.  L-stability and stiff accuracy
 * damp the stiff controller modes at large steps.  We use the form without
 * matrix-vector products (Hairer & Wanner II, IV.7, eq. (7.25)):
 *   (I - gamma h W) u_i = gamma h (f(t + alpha_i h, x + sum_j a_ij u_j)
 *                                  + sum_j c_ij / h u_j + gamma_i h df/dt),
 * gamma_i the row sums of Gamma,
 *   x1 = x + sum_i m_i u_i,  error = sum_i (m_i - mhat_i) u_i,
 * with a = alpha Gamma^-1, c = diag(1/gamma) - Gamma^-1, m = b Gamma^-1,
 * mhat = bhat Gamma^-1, computed from the published alpha, Gamma, b, bhat.
 * 4 right-hand sides per step (the first is f at the step's start) and
 * with the sensitivity coupling 4 directional derivatives; one Jacobian
 * (and for a time-dependent model one more right-hand side, for df/dt) per
 * accepted point; one LU per attempt.
 */
#include <float.h>
#include <math.h>
#include <string.h>

#include "model_interface.h"
#include "solvers.h"

/* ---- Dormand-Prince 5(4) ------------------------------------------------ */

static const double DP_C2 = 1.0 / 5.0, DP_C3 = 3.0 / 10.0, DP_C4 = 4.0 / 5.0,
                    DP_C5 = 8.0 / 9.0;
static const double DP_A21 = 1.0 / 5.0;
static const double DP_A31 = 3.0 / 40.0, DP_A32 = 9.0 / 40.0;
static const double DP_A41 = 44.0 / 45.0, DP_A42 = -56.0 / 15.0,
                    DP_A43 = 32.0 / 9.0;
static const double DP_A51 = 19372.0 / 6561.0, DP_A52 = -25360.0 / 2187.0,
                    DP_A53 = 64448.0 / 6561.0, DP_A54 = -212.0 / 729.0;
static const double DP_A61 = 9017.0 / 3168.0, DP_A62 = -355.0 / 33.0,
                    DP_A63 = 46732.0 / 5247.0, DP_A64 = 49.0 / 176.0,
                    DP_A65 = -5103.0 / 18656.0;
static const double DP_A71 = 35.0 / 384.0, DP_A73 = 500.0 / 1113.0,
                    DP_A74 = 125.0 / 192.0, DP_A75 = -2187.0 / 6784.0,
                    DP_A76 = 11.0 / 84.0;
/* dense output (Hairer's dopri5, contd5): the 4th-order continuous extension */
static const double DP_D1 = -12715105075.0 / 11282082432.0,
                    DP_D3 = 87487479700.0 / 32700410799.0,
                    DP_D4 = -10690763975.0 / 1880347072.0,
                    DP_D5 = 701980252875.0 / 199316789632.0,
                    DP_D6 = -1453857185.0 / 822651844.0,
                    DP_D7 = 69997945.0 / 29380423.0;
static const double DP_E1 = 71.0 / 57600.0, DP_E3 = -71.0 / 16695.0,
                    DP_E4 = 71.0 / 1920.0, DP_E5 = -17253.0 / 339200.0,
                    DP_E6 = 22.0 / 525.0, DP_E7 = -1.0 / 40.0;

/* ---- ROS34PW2 in transformed form -----------------------------------------
 * Published (Rang & Angermann 2005, Table 4): gamma = 0.435866521508459,
 * alpha21 = 0.87173304301691801, alpha31 = 0.84457060015369423,
 * alpha32 = -0.11299064236484185, alpha43 = 1;
 * gamma21 = -0.87173304301691801, gamma31 = -0.90338057013044082,
 * gamma32 = 0.054180672388095326, gamma41 = 0.24212380706095346,
 * gamma42 = -1.2232505839045147, gamma43 = 0.54526025533510214;
 * b = (0.24212380706095346, -1.2232505839045147, 1.5452602553351020,
 *      0.435866521508459),
 * bhat = (0.37810903145819369, -0.096042292212423178, 0.5,
 *         0.2179332607542295).  Transformed as in the header comment. */
static const double RW_GAMMA = 0.435866521508459;
static const double RW_ALPHA[4] = {0.0, 0.87173304301691801, 0.73157995778885237,
                                   1.0};
static const double RW_A[4][3] = {
    {0.0, 0.0, 0.0},
    {2.0, 0.0, 0.0},
    {1.4192173174557652, -0.25923221167296978, 0.0},
    {4.1847604823191613, -0.28519201735549599, 2.2942803602790423}};
static const double RW_C[4][3] = {
    {0.0, 0.0, 0.0},
    {-4.5885607205580836, 0.0, 0.0},
    {-4.1847604823191613, 0.28519201735549599, 0.0},
    {-6.3681792001283597, -6.7956209444668367, 2.8700986043310550}};
static const double RW_M[4] = {4.1847604823191613, -0.28519201735549599,
                               2.2942803602790423, 1.0};
static const double RW_MHAT[4] = {3.9070105346711927, 1.1180478778205032,
                                  0.5216502326114911, 0.5};
/* gamma_i = sum_j gamma_ij (gamma_ii = gamma): the weights of h df/dt; the
 * last is 0 (to the published digits) */
static const double RW_GAMMA_SUM[4] = {0.435866521508459, -0.435866521508459,
                                       -0.41333337623388649, 0.0};

/* ---- common ------------------------------------------------------------- */

typedef struct Integrator {
    const OdeSystem *sys;
    const OdeSettings *set;
    OdeStatistics *stats;
    size_t bad_index; /* first non-finite component of the last bad trial */
    int bad;          /* the last rejection was a non-finite trial */
} Integrator;

static int first_nonfinite(size_t n, const double *v, size_t *index)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            *index = i;
            return 1;
        }
    }
    return 0;
}

/* ODE_OK, ODE_NOT_FINITE (remembered in it->bad_index) or ODE_MODEL_ERROR */
static int rhs(Integrator *it, double t, const double *x, double *dx)
{
    int status;
    it->stats->rhs_evaluations++;
    status = it->sys->rhs(it->sys->user, t, x, dx);
    if (status == ODE_OK && first_nonfinite(it->sys->n, dx, &it->bad_index))
        status = ODE_NOT_FINITE;
    else if (status == ODE_NOT_FINITE)
        first_nonfinite(it->sys->n, dx, &it->bad_index);
    return status;
}

/* f = f(t, x) unless *f_valid already says so: ODE_OK, ODE_MODEL_ERROR, or
 * ODE_FAILED after logging which derivative is not finite (at an accepted
 * point there is no smaller step to retry). */
static int derivative_at(Integrator *it, double t, const double *x, double *f,
                         int *f_valid)
{
    int s;
    if (*f_valid)
        return ODE_OK;
    s = rhs(it, t, x, f);
    if (s == ODE_NOT_FINITE)
        it->sys->log(it->sys->user, "der(%s) is not finite at t=%.17g",
                     it->sys->names[it->bad_index], t);
    if (s != ODE_OK)
        return s == ODE_NOT_FINITE ? ODE_FAILED : s;
    *f_valid = 1;
    return ODE_OK;
}

static double atol_of(const Integrator *it, size_t i)
{
    return it->set->rtol * it->set->atol_scale * it->sys->nominal[i];
}

/* max_i |e_i| / sk_i over the controlled states.  The max norm, not the
 * usual RMS: with many sensitivity states an RMS lets one state (the cost J,
 * one gradient entry) carry sqrt(n) times the tolerance, and the optimiser
 * needs each of them. */
static double error_norm(const Integrator *it, const double *x, const double *x1,
                         const double *e)
{
    size_t i, n = it->sys->n_error;
    double worst = 0.0;
    for (i = 0; i < n; ++i) {
        double sk = atol_of(it, i) +
                    it->set->rtol * fmax(fabs(x[i]), fabs(x1[i]));
        worst = fmax(worst, fabs(e[i]) / sk);
    }
    return worst;
}

static double weighted_rms(const Integrator *it, const double *x, const double *v)
{
    size_t i, n = it->sys->n_error;
    double sum = 0.0;
    for (i = 0; i < n; ++i) {
        double r = v[i] / (atol_of(it, i) + it->set->rtol * fabs(x[i]));
        sum += r * r;
    }
    return n > 0 ? sqrt(sum / (double)n) : 0.0;
}

/* Hairer's starting step (HNW I, II.4): one explicit Euler probe. */
static int starting_step(Integrator *it, double t, double t_end, double hmax,
                         const double *x, const double *f, double order,
                         double *x1, double *f1, double *h)
{
    size_t i, n = it->sys->n;
    double d0 = weighted_rms(it, x, x), d1 = weighted_rms(it, x, f), d2, dm;
    double h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    int status;
    h0 = fmin(fmin(h0, hmax), t_end - t);
    for (i = 0; i < n; ++i)
        x1[i] = x[i] + h0 * f[i];
    status = rhs(it, t + h0, x1, f1);
    if (status == ODE_MODEL_ERROR)
        return status;
    if (status == ODE_NOT_FINITE) {
        *h = h0 * 1e-3; /* the step control takes it from there */
        return ODE_OK;
    }
    for (i = 0; i < n; ++i)
        f1[i] -= f[i];
    d2 = weighted_rms(it, x, f1) / h0;
    dm = fmax(d1, d2);
    *h = dm <= 1e-15 ? fmax(1e-6, h0 * 1e-3) : pow(0.01 / dm, 1.0 / order);
    *h = fmin(fmin(100.0 * h0, *h), hmax);
    return ODE_OK;
}

typedef struct Controller {
    double expo1, beta, shrink_limit, grow_limit;
} Controller;

#define SAFETY 0.9

static double accepted_step(const Controller *c, double h, double err,
                            double err_prev)
{
    double fac = pow(err, c->expo1) / pow(err_prev, c->beta) / SAFETY;
    fac = fmax(1.0 / c->grow_limit, fmin(1.0 / c->shrink_limit, fac));
    return h / fac;
}

static double rejected_step(const Controller *c, double h, double err)
{
    return h / fmin(1.0 / c->shrink_limit, pow(err, c->expo1) / SAFETY);
}

/* ---- one trial step of each method ---------------------------------------
 * Return ODE_OK with *err (or *finite = 0), or ODE_MODEL_ERROR / ODE_FAILED. */

/* t1: the step's end, t + h up to rounding (exactly t_end on the last step,
 * so that the FSAL derivative belongs to t_end). */
static int dopri_trial(Integrator *it, double t, double h, double t1, const double *x,
                       const double *k1, double *work, double *x1, double *k7,
                       double *err, int *finite)
{
    size_t i, n = it->sys->n;
    double *k2 = work, *k3 = k2 + n, *k4 = k3 + n, *k5 = k4 + n, *k6 = k5 + n,
           *y = k6 + n, *e = y + n;
    int s;
#define DP_STAGE(out, time, expr)                                              \
    for (i = 0; i < n; ++i)                                                    \
        y[i] = x[i] + h * (expr);                                              \
    s = rhs(it, time, y, out);                                                 \
    if (s != ODE_OK)                                                           \
        goto done;
    DP_STAGE(k2, t + DP_C2 * h, DP_A21 * k1[i])
    DP_STAGE(k3, t + DP_C3 * h, DP_A31 * k1[i] + DP_A32 * k2[i])
    DP_STAGE(k4, t + DP_C4 * h, DP_A41 * k1[i] + DP_A42 * k2[i] + DP_A43 * k3[i])
    DP_STAGE(k5, t + DP_C5 * h,
             DP_A51 * k1[i] + DP_A52 * k2[i] + DP_A53 * k3[i] + DP_A54 * k4[i])
    DP_STAGE(k6, t1,
             DP_A61 * k1[i] + DP_A62 * k2[i] + DP_A63 * k3[i] + DP_A64 * k4[i] +
                 DP_A65 * k5[i])
#undef DP_STAGE
    for (i = 0; i < n; ++i)
        x1[i] = x[i] + h * (DP_A71 * k1[i] + DP_A73 * k3[i] + DP_A74 * k4[i] +
                            DP_A75 * k5[i] + DP_A76 * k6[i]);
    if (first_nonfinite(n, x1, &it->bad_index)) {
        s = ODE_NOT_FINITE;
        goto done;
    }
    s = rhs(it, t1, x1, k7);
    if (s != ODE_OK)
        goto done;
    for (i = 0; i < n; ++i)
        e[i] = h * (DP_E1 * k1[i] + DP_E3 * k3[i] + DP_E4 * k4[i] +
                    DP_E5 * k5[i] + DP_E6 * k6[i] + DP_E7 * k7[i]);
    *err = error_norm(it, x, x1, e);
done:
    *finite = s != ODE_NOT_FINITE;
    return s == ODE_NOT_FINITE ? ODE_OK : s;
}

/* Add gh * B_j v to the sensitivity blocks u[nb..n) for every j at once,
 * v = u[0..nb) (a stage's solved state increment): B_j v is the sensitivity
 * part of (df/dx) [v; 0], the model's exact directional derivative.  (A
 * forward difference of f instead, measured on the loader, left the
 * sensitivities to the pivot position x_A 21x cs_rtol off at 1e-10.)
 * vx, dv: n doubles of scratch. */
static int add_sensitivity_coupling(Integrator *it, double t, const double *x,
                                    double gh, double *u, double *vx, double *dv)
{
    const OdeSystem *sys = it->sys;
    size_t i, n = sys->n, nb = sys->n_block;
    memcpy(vx, u, nb * sizeof(double));
    memset(vx + nb, 0, (n - nb) * sizeof(double));
    if (sys->directional(sys->user, t, x, vx, dv) != ODE_OK)
        return ODE_MODEL_ERROR;
    for (i = nb; i < n; ++i)
        u[i] += gh * dv[i];
    return ODE_OK;
}

/* ft = df/dt at (t, x) from f = f(t, x), a forward difference with the step
 * of Hairer's RODAS, sqrt(eps max(1e-5, |t|)).  ODE_OK, ODE_MODEL_ERROR, or
 * ODE_FAILED (logged) if it is not finite. */
static int time_derivative(Integrator *it, double t, const double *x,
                           const double *f, double *ft)
{
    size_t i, n = it->sys->n;
    double dt = sqrt(DBL_EPSILON * fmax(1e-5, fabs(t)));
    int s;
    dt = (t + dt) - t; /* the step as represented */
    s = rhs(it, t + dt, x, ft);
    if (s == ODE_NOT_FINITE) {
        it->sys->log(it->sys->user,
                     "der(%s) is not finite at t=%.17g (for df/dt, a step "
                     "%g past the accepted point)",
                     it->sys->names[it->bad_index], t + dt, dt);
        return ODE_FAILED;
    }
    if (s != ODE_OK)
        return s;
    for (i = 0; i < n; ++i)
        ft[i] = (ft[i] - f[i]) / dt;
    return ODE_OK;
}

/* ft: df/dt at (t, x), or NULL (autonomous) */
static int rosw_trial(Integrator *it, double t, double h, double t1, const double *x,
                      const double *f, const double *ft, const double *J,
                      double *work, int *piv, double *x1, double *err, int *finite)
{
    const OdeSystem *sys = it->sys;
    size_t i, j, b, n = sys->n, nb = sys->n_block;
    double *u[4], *y, *fy, *LU, gh = RW_GAMMA * h;
    int stage, s = ODE_OK, info;
    u[0] = work;
    for (stage = 1; stage < 4; ++stage)
        u[stage] = u[stage - 1] + n;
    y = u[3] + n;
    fy = y + n;
    LU = fy + n;

    /* W = I - gamma h J, once per trial, for every block */
    for (i = 0; i < nb * nb; ++i)
        LU[i] = -gh * J[i];
    for (i = 0; i < nb; ++i)
        LU[i * nb + i] += 1.0;
    it->stats->lu_decompositions++;
    info = dense_lu_factor((int)nb, LU, piv, 1e-14);
    if (info >= 0) {
        sys->log(sys->user,
                 "the Rosenbrock matrix I - gamma*h*J is singular at t=%.17g "
                 "(step size h=%g, no pivot for %s)", t, h, sys->names[info]);
        return ODE_FAILED;
    }
    for (stage = 0; stage < 4; ++stage) {
        const double *fs = f;
        if (stage > 0) {
            for (i = 0; i < n; ++i) {
                double yi = x[i];
                for (j = 0; j < (size_t)stage; ++j)
                    yi += RW_A[stage][j] * u[j][i];
                y[i] = yi;
            }
            s = rhs(it, stage == 3 ? t1 : t + RW_ALPHA[stage] * h, y, fy);
            if (s != ODE_OK)
                goto done;
            fs = fy;
        }
        for (i = 0; i < n; ++i) {
            double r = fs[i];
            for (j = 0; j < (size_t)stage; ++j)
                r += RW_C[stage][j] / h * u[j][i];
            if (ft != NULL)
                r += RW_GAMMA_SUM[stage] * h * ft[i];
            u[stage][i] = gh * r;
        }
        dense_lu_solve((int)nb, LU, piv, u[stage]); /* the model states */
        if (it->set->sensitivity_coupling && n > nb && sys->directional != NULL) {
            s = add_sensitivity_coupling(it, t, x, gh, u[stage], y, fy);
            if (s != ODE_OK)
                goto done;
        }
        for (b = nb; b < n; b += nb)
            dense_lu_solve((int)nb, LU, piv, u[stage] + b);
    }
    for (i = 0; i < n; ++i) {
        double xi = x[i], ei = 0.0;
        for (j = 0; j < 4; ++j) {
            xi += RW_M[j] * u[j][i];
            ei += (RW_M[j] - RW_MHAT[j]) * u[j][i];
        }
        x1[i] = xi;
        y[i] = ei;
    }
    if (first_nonfinite(n, x1, &it->bad_index)) {
        s = ODE_NOT_FINITE;
        goto done;
    }
    *err = error_norm(it, x, x1, y);
done:
    *finite = s != ODE_NOT_FINITE;
    return s == ODE_NOT_FINITE ? ODE_OK : s;
}

/* ---- driver ------------------------------------------------------------- */

size_t ode_work_size(size_t n, size_t n_block)
{
    /* DOPRI: k2..k6, y, e, x1, k7 (9n); ROS: u1..u4, y, fy, x1 (7n) + J, LU,
     * df/dt (n) */
    return 10 * n + 2 * n_block * n_block + 1;
}

size_t ode_iwork_size(size_t n_block) { return n_block + 1; }

void ode_dense_evaluate(const OdeDense *d, size_t n, double t, double *out)
{
    const double *c0 = d->c, *c1 = c0 + n, *c2 = c1 + n, *c3 = c2 + n,
                 *c4 = c3 + n;
    double theta = d->h > 0.0 ? (t - d->t_old) / d->h : 1.0, theta1;
    size_t i;
    theta = fmin(1.0, fmax(0.0, theta));
    theta1 = 1.0 - theta;
    for (i = 0; i < n; ++i)
        out[i] = c0[i] + theta * (c1[i] + theta1 * (c2[i] + theta * (c3[i] +
                                                     theta1 * c4[i])));
}

/* The interpolant of an accepted step from (t, x, f) to x1 over h.  DOPRI:
 * stages k2..k6 in `stages` (the trial's scratch), k7 = f(t + h, x1); the
 * Rosenbrock method completes c3 later (needs f at the new point). */
static void dense_start(OdeDense *d, int rosenbrock, size_t n, double t,
                        double h, const double *x, const double *x1,
                        const double *f, const double *stages,
                        const double *k7)
{
    double *c0 = d->c, *c1 = c0 + n, *c2 = c1 + n, *c3 = c2 + n, *c4 = c3 + n;
    const double *k3 = stages + n, *k4 = k3 + n, *k5 = k4 + n, *k6 = k5 + n;
    size_t i;
    d->t_old = t;
    d->h = h;
    for (i = 0; i < n; ++i) {
        double diff = x1[i] - x[i], b = h * f[i] - diff;
        c0[i] = x[i];
        c1[i] = diff;
        c2[i] = b;
        if (rosenbrock) {
            c3[i] = c4[i] = 0.0;
        } else {
            c3[i] = diff - h * k7[i] - b;
            c4[i] = h * (DP_D1 * f[i] + DP_D3 * k3[i] + DP_D4 * k4[i] +
                         DP_D5 * k5[i] + DP_D6 * k6[i] + DP_D7 * k7[i]);
        }
    }
}

int ode_integrate(int method, const OdeSystem *sys, const OdeSettings *set,
                  double *t, double t_end, double t_limit, double *x, double *f,
                  int *f_valid, OdeHistory *history, OdeStatistics *stats,
                  OdeDense *dense, double *work, int *iwork)
{
    static const Controller dopri_control = {0.2 - 0.75 * 0.04, 0.04, 0.2, 10.0};
    static const Controller rosw_control = {1.0 / 3.0 - 0.75 * 0.04, 0.04, 0.2,
                                            6.0};
    const int rosenbrock = method == ODE_ROSENBROCK;
    const Controller *control = rosenbrock ? &rosw_control : &dopri_control;
    size_t n = sys->n, nb = sys->n_block;
    /* work: [x1 | k7 | trial scratch | J | df/dt] */
    double *x1 = work, *k7 = x1 + n, *scratch = k7 + n;
    double *J = work + 9 * n + nb * nb; /* after the ROS scratch's LU */
    double *ft = sys->time_dependent ? J + nb * nb : NULL;
    double hmax = set->max_step > 0.0 ? set->max_step : INFINITY;
    double h = history->h_next, t0 = *t;
    int attempts = 0, last_rejected = 0, jacobian_valid = 0, s;
    Integrator it;
    it.sys = sys;
    it.set = set;
    it.stats = stats;
    it.bad = 0;
    it.bad_index = 0;

    if (!(t_end > *t))
        return ODE_OK;
    if (!(t_limit > t_end))
        t_limit = t_end;
    s = derivative_at(&it, *t, x, f, f_valid);
    if (s != ODE_OK)
        return s;
    if (!(h > 0.0)) {
        if (set->initial_step > 0.0) {
            h = set->initial_step;
        } else {
            s = starting_step(&it, *t, t_limit, hmax, x, f, rosenbrock ? 3.0 : 5.0,
                              x1, k7, &h);
            if (s != ODE_OK)
                return s;
        }
    }
    if (!(history->err_prev > 0.0))
        history->err_prev = 1e-4;

    while (*t < t_end) {
        double remaining = t_limit - *t, wanted = fmin(h, hmax), err = 0.0;
        double hmin = 16.0 * DBL_EPSILON * fmax(fabs(*t), fabs(t_limit));
        int last = 0, finite = 1;
        h = wanted;
        if (1.01 * h >= remaining) { /* no sliver of a step left over */
            h = remaining;
            last = 1;
        }
        if (h < hmin || h <= 0.0) {
            if (it.bad)
                sys->log(sys->user,
                         "step size underflow at t=%.17g (h=%g): the "
                         "derivative of %s is not finite for every step "
                         "tried", *t, h, sys->names[it.bad_index]);
            else
                sys->log(sys->user,
                         "step size underflow at t=%.17g (h=%g): the error "
                         "estimate stays above the tolerance", *t, h);
            history->h_next = wanted;
            return ODE_FAILED;
        }
        if (sys->budget != NULL && sys->budget(sys->budget_user, stats, *t)) {
            history->h_next = h;
            return ODE_FAILED;
        }
        if (attempts >= set->max_steps) {
            /* what may help depends on the method in use and on what the model offers */
            const char *hint =
                rosenbrock ? "the tolerance may be too tight (cs_rtol), the motion "
                             "too fast or unstable for this design, or the limit "
                             "too low for this communication step"
                : sys->jacobian != NULL
                    ? "the problem may be stiff (cs_solver = Rosenbrock), the "
                      "tolerance too tight (cs_rtol), or the limit too low for "
                      "this communication step"
                    : "the problem may be stiff (this FMU has no Rosenbrock "
                      "method: use Model Exchange with an implicit solver such "
                      "as CVode), the tolerance too tight (cs_rtol), or the "
                      "limit too low for this communication step";
            sys->log(sys->user,
                     "%d steps (the limit per communication step, "
                     "cs_max_steps) did not get from t=%.17g to t=%.17g: "
                     "reached t=%.17g with step size %g; %s",
                     set->max_steps, t0, t_end, *t, h, hint);
            history->h_next = h;
            return ODE_FAILED;
        }
        ++attempts;

        if (rosenbrock) {
            s = derivative_at(&it, *t, x, f, f_valid);
            if (s != ODE_OK)
                return s;
            if (!jacobian_valid) {
                size_t bad;
                stats->jacobian_evaluations++;
                if (sys->jacobian(sys->user, *t, x, J) != ODE_OK)
                    return ODE_MODEL_ERROR;
                if (first_nonfinite(nb * nb, J, &bad)) {
                    sys->log(sys->user,
                             "the state Jacobian d der(%s) / d %s is not "
                             "finite at t=%.17g", sys->names[bad / nb],
                             sys->names[bad % nb], *t);
                    return ODE_FAILED;
                }
                if (ft != NULL) {
                    s = time_derivative(&it, *t, x, f, ft);
                    if (s != ODE_OK)
                        return s;
                }
                jacobian_valid = 1;
            }
            s = rosw_trial(&it, *t, h, last ? t_limit : *t + h, x, f, ft, J,
                           scratch, iwork, x1, &err, &finite);
        } else {
            s = dopri_trial(&it, *t, h, last ? t_limit : *t + h, x, f, scratch,
                            x1, k7, &err, &finite);
        }
        if (s != ODE_OK)
            return s;

        if (!finite) {
            it.bad = 1;
            stats->rejected_steps++;
            last_rejected = 1;
            h *= 0.25;
            continue;
        }
        it.bad = 0;
        if (err <= 1.0) {
            double h_new = accepted_step(control, h, err, history->err_prev);
            double t1 = last ? t_limit : *t + h;
            if (last_rejected)
                h_new = fmin(h_new, h);
            if (last && wanted > h_new)
                h_new = wanted; /* clipped to the limit: keep the step size */
            stats->steps++;
            if (dense != NULL && t1 >= t_end) /* the call's last step */
                dense_start(dense, rosenbrock, n, *t, t1 - *t, x, x1, f,
                            scratch, k7);
            *t = t1;
            memcpy(x, x1, n * sizeof(double));
            if (rosenbrock) {
                *f_valid = 0; /* evaluated at the start of the next step */
            } else {
                memcpy(f, k7, n * sizeof(double)); /* FSAL */
                *f_valid = 1;
            }
            jacobian_valid = 0;
            history->err_prev = fmax(err, 1e-4);
            last_rejected = 0;
            h = h_new;
            if (sys->accept != NULL && sys->accept(sys->user, *t, x) != ODE_OK) {
                history->h_next = h;
                return ODE_MODEL_ERROR;
            }
        } else {
            stats->rejected_steps++;
            last_rejected = 1;
            h = rejected_step(control, h, err);
        }
    }
    history->h_next = h;
    if (dense != NULL && rosenbrock) {
        /* complete the cubic Hermite interpolant with f at the new point
         * (which the next step needs anyway) */
        double *c1 = dense->c + n, *c2 = c1 + n, *c3 = c2 + n;
        size_t i;
        s = derivative_at(&it, *t, x, f, f_valid);
        if (s != ODE_OK)
            return s;
        for (i = 0; i < n; ++i)
            c3[i] = c1[i] - dense->h * f[i] - c2[i];
    }
    return ODE_OK;
}
