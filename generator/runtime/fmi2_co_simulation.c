/*
 * fmi2_co_simulation.c -- FMI 2.0 Co-Simulation on top of the shared layer
 * (fmi2_common.c): fmi2DoStep integrates the model (states and sensitivity
 * states) with an embedded solver (solvers.c).  It owns the Co-Simulation
 * functions of the FMI API and the hooks that the shared code calls
 * (fmi2_instance.h): compiled into an FMU, it makes fmi2Instantiate accept
 * fmi2CoSimulation instances (fmi2_no_co_simulation.c instead: Model
 * Exchange only).
 *
 * Runtime variables (value references after the model's Reals, see
 * FMI2_CS_VARIABLES in fmi2_instance.h), all parameters fixed (set before
 * fmi2ExitInitializationMode or after fmi2Reset):
 *   cs_solver            1 = Dormand-Prince 5(4) (default), 2 = Rosenbrock-W
 *                        ROS34PW2 with the exact state Jacobian, 3 = DOP853
 *                        (order 8: fewer steps at tight tolerances), 4 =
 *                        Adams (variable order: the fewest right-hand sides
 *                        on small models)
 *   cs_rtol              relative tolerance; default: the tolerance of
 *                        fmi2SetupExperiment if defined, else the model's
 *                        DefaultExperiment tolerance.  Set explicitly, it
 *                        wins over fmi2SetupExperiment.  0 < cs_rtol < 1.
 *   cs_atol_scale        absolute tolerance of state i = cs_rtol *
 *                        cs_atol_scale * nominal_i (default 1, > 0)
 *   cs_sensitivity_error_control
 *                        sensitivity states take part in the error norm
 *                        (default true)
 *   cs_max_step          largest internal step, 0 = no limit (default 0)
 *   cs_initial_step      first internal step, 0 = estimated (default 0)
 *   cs_max_steps         largest number of internal step attempts per
 *                        fmi2DoStep (default 100000): a step failure is an
 *                        error with a message, never a hang
 *   cs_interpolate       (default true) internal steps go past communication
 *                        points, up to the stop time of fmi2SetupExperiment
 *                        (never beyond it; without one, to the communication
 *                        point), and the states there come from the solver's
 *                        dense output.  Without it every communication point
 *                        ends an internal step, so dense output grids cost
 *                        steps.  Safe because nothing can change the
 *                        trajectory between communication points: the model
 *                        has no inputs and its parameters are fixed.
 *   cs_max_total_steps   largest number of internal step attempts of the
 *                        whole run, since initialization (default 0: no
 *                        limit): a budget, so that a stiff or absurd design
 *                        stops with an error instead of running for minutes
 *                        over many communication points
 *   cs_max_wall_time     largest wall time in seconds spent in fmi2DoStep
 *                        since initialization (default 0: no limit); not
 *                        reproducible by nature, a guard for optimisers
 *   cs_sensitivity_coupling
 *                        (default true; Rosenbrock only) the stage
 *                        equations include how the sensitivities'
 *                        derivatives depend on the states (one directional
 *                        derivative per stage, solvers.c): at the same
 *                        steps the sensitivities come out 2-6x more
 *                        accurate; false: the block-diagonal W (cheaper per
 *                        step, for runs where the sensitivities are not in
 *                        the error norm and their accuracy matters less)
 * the statistics since initialization (local Integers): cs_steps,
 * cs_rejected_steps, cs_rhs_evaluations, cs_jacobian_evaluations,
 * cs_lu_decompositions, cs_stability_limited_steps; cs_failure (local Enumeration, CS_FAILURE_* of
 * fmi2_instance.h): why the last fmi2DoStep failed, 0 if it did not; and
 * cs_stiff (local Boolean): the explicit method's stiffness detection
 * (ode_stiff of solvers.h).
 *
 * The step-size history, the integrator's own state when it is ahead of the
 * communication point, and its dense output live in the instance (cs and
 * cs_state, see fmi2_instance.h), so an FMU state captures them and a
 * restored state continues bit for bit.
 */
/* clock_gettime in <time.h> under -std=c99 */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200112L
#endif
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#if defined(_WIN32)
#include <windows.h>
#else
#include <time.h>
#endif

#include "fmi2_instance.h"
#include "solvers.h"

#ifndef FMI2_CS_DEFAULT_TOLERANCE
#define FMI2_CS_DEFAULT_TOLERANCE 1e-6
#endif
#define CS_DEFAULT_MAX_STEPS 100000

#define INSTANCE(c) ((Fmi2Instance *)(c))

#define MASK_fmi2DoStep STATE_STEP_COMPLETE
#define MASK_fmi2CancelStep STATE_STEP_IN_PROGRESS
#define MASK_CS_STATUS                                                         \
    (STATE_STEP_COMPLETE | STATE_STEP_IN_PROGRESS | STATE_STEP_FAILED |        \
     STATE_STEP_CANCELED | STATE_TERMINATED | STATE_ERROR)
#define MASK_fmi2GetStatus MASK_CS_STATUS
#define MASK_fmi2GetRealStatus MASK_CS_STATUS
#define MASK_fmi2GetIntegerStatus MASK_CS_STATUS
#define MASK_fmi2GetBooleanStatus MASK_CS_STATUS
#define MASK_fmi2GetStringStatus MASK_CS_STATUS
#define MASK_fmi2SetRealInputDerivatives                                       \
    (STATE_INSTANTIATED | STATE_INITIALIZATION_MODE | STATE_STEP_COMPLETE)
#define MASK_fmi2GetRealOutputDerivatives                                      \
    (STATE_STEP_COMPLETE | STATE_STEP_FAILED | STATE_STEP_CANCELED |           \
     STATE_TERMINATED | STATE_ERROR)

#define BEGIN(c, name)                                                         \
    Fmi2Instance *inst = INSTANCE(c);                                          \
    if (!fmi2_check_state(inst, MASK_##name, #name))                           \
        return fmi2Error;

/* ---- runtime variables -------------------------------------------------- */

typedef enum { CS_TYPE_Real, CS_TYPE_Integer, CS_TYPE_Enumeration, CS_TYPE_Boolean } CsType;

#define CS_NAME_(id, name, type) name,
#define CS_TYPE_(id, name, type) CS_TYPE_##type,
static const char *const cs_names[CS_N_VARIABLES] = {FMI2_CS_VARIABLES(CS_NAME_)};
static const CsType cs_types[CS_N_VARIABLES] = {FMI2_CS_VARIABLES(CS_TYPE_)};
#undef CS_NAME_
#undef CS_TYPE_
static const char *const cs_type_names[] = {"Real", "Integer", "Enumeration",
                                            "Boolean"};

/* seconds of a monotonic wall clock */
static double wall_seconds(void)
{
#if defined(_WIN32)
    LARGE_INTEGER frequency, counter;
    QueryPerformanceFrequency(&frequency);
    QueryPerformanceCounter(&counter);
    return (double)counter.QuadPart / (double)frequency.QuadPart;
#else
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
#endif
}

/* NULL if cs_solver = `solver` is possible for this model, else why not */
static const char *solver_not_allowed(int solver)
{
    if (solver != CS_SOLVER_DORMAND_PRINCE && solver != CS_SOLVER_ROSENBROCK &&
        solver != CS_SOLVER_DOP853 && solver != CS_SOLVER_ADAMS)
        return "it must be 1 (DormandPrince), 2 (Rosenbrock), 3 (DOP853) or 4 (Adams)";
    if (solver == CS_SOLVER_ROSENBROCK &&
        (model_info.state_jacobian == NULL || model_info.n_model_states == 0 ||
         model_info.n_states % model_info.n_model_states != 0))
        return "this model does not provide its state Jacobian (with sensitivity "
               "blocks of the model states' size), which the Rosenbrock method "
               "needs";
    return NULL;
}

int fmi2_cs_available(void) { return 1; }

void fmi2_cs_set_defaults(Fmi2Instance *inst)
{
    Fmi2CoSimulationData *cs = &inst->cs;
    memset(cs, 0, sizeof *cs);
    cs->rtol = FMI2_CS_DEFAULT_TOLERANCE;
    cs->rtol_set = 0;
    cs->atol_scale = 1.0;
    cs->max_step = 0.0;
    cs->initial_step = 0.0;
    cs->solver = CS_SOLVER_DORMAND_PRINCE;
    cs->max_steps = CS_DEFAULT_MAX_STEPS;
    cs->sensitivity_error_control = 1;
    cs->interpolate = 1;
    cs->sensitivity_coupling = 1;
    cs->max_total_steps = 0;
    cs->max_wall_time = 0.0;
    cs->wall_used = 0.0;
}

int fmi2_cs_allocate(Fmi2Instance *inst)
{
    const ModelInfo *mi = &model_info;
    size_t nb = mi->n_model_states > 0 ? mi->n_model_states : mi->n_states;
    inst->cs_work = (double *)inst->functions.allocateMemory(
        ode_work_size(mi->n_states, nb), sizeof(double));
    inst->cs_iwork = (int *)inst->functions.allocateMemory(ode_iwork_size(nb),
                                                           sizeof(int));
    return inst->cs_work != NULL && inst->cs_iwork != NULL;
}

void fmi2_cs_free(Fmi2Instance *inst)
{
    if (inst->cs_work != NULL)
        inst->functions.freeMemory(inst->cs_work);
    if (inst->cs_iwork != NULL)
        inst->functions.freeMemory(inst->cs_iwork);
    inst->cs_work = NULL;
    inst->cs_iwork = NULL;
}

/* The runtime variable of vr with the given API type, or -1 after logging. */
static int cs_variable(Fmi2Instance *inst, fmi2ValueReference vr, CsType api,
                       const char *function)
{
    size_t k = vr >= inst->n_reals ? vr - inst->n_reals : CS_N_VARIABLES;
    CsType type;
    if (vr < inst->n_reals) {
        char buf[256];
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: %s (value reference %u) is a Real variable (use "
                    "fmi2GetReal / fmi2SetReal)", function,
                    fmi2_variable_name(inst, vr, buf, sizeof buf), (unsigned)vr);
        return -1;
    }
    if (k >= CS_N_VARIABLES) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: unknown value reference %u: the valid value "
                    "references are 0..%lu", function, (unsigned)vr,
                    (unsigned long)(inst->n_reals + CS_N_VARIABLES - 1));
        return -1;
    }
    type = cs_types[k] == CS_TYPE_Enumeration ? CS_TYPE_Integer : cs_types[k];
    if (type != api) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: %s (value reference %u) is %s %s variable", function,
                    cs_names[k], (unsigned)vr,
                    cs_types[k] == CS_TYPE_Integer ? "an" : "a",
                    cs_type_names[cs_types[k]]);
        return -1;
    }
    return (int)k;
}

/* Parameters may be set before the end of initialization only. */
static int cs_settable(Fmi2Instance *inst, int k, const char *function)
{
    if (k >= CS_STEPS) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: %s is not settable: it is %s of the embedded "
                    "solver", function, cs_names[k],
                    k == CS_FAILURE || k == CS_STIFF ? "an output" : "a statistic");
        return 0;
    }
    if (!(inst->state & (STATE_INSTANTIATED | STATE_INITIALIZATION_MODE))) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: parameter %s cannot be set in state %s: it is fixed "
                    "(variability=\"fixed\"); set it before "
                    "fmi2ExitInitializationMode or after fmi2Reset",
                    function, cs_names[k], fmi2_state_name(inst->state));
        return 0;
    }
    return 1;
}

fmi2Status fmi2_cs_get_real(Fmi2Instance *inst, fmi2ValueReference vr,
                            fmi2Real *value, const char *function)
{
    int k = cs_variable(inst, vr, CS_TYPE_Real, function);
    switch (k) {
    case CS_RTOL: *value = inst->cs.rtol; break;
    case CS_ATOL_SCALE: *value = inst->cs.atol_scale; break;
    case CS_MAX_STEP: *value = inst->cs.max_step; break;
    case CS_INITIAL_STEP: *value = inst->cs.initial_step; break;
    case CS_MAX_WALL_TIME: *value = inst->cs.max_wall_time; break;
    default: return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2_cs_set_real(Fmi2Instance *inst, fmi2ValueReference vr,
                            fmi2Real value, int apply, const char *function)
{
    int k = cs_variable(inst, vr, CS_TYPE_Real, function);
    const char *rule = NULL;
    if (k < 0 || !cs_settable(inst, k, function))
        return fmi2Error;
    switch (k) {
    case CS_RTOL:
        if (!(isfinite(value) && value > 0.0 && value < 1.0))
            rule = "it must be a relative tolerance, 0 < cs_rtol < 1";
        break;
    case CS_ATOL_SCALE:
        if (!(isfinite(value) && value > 0.0))
            rule = "it must be positive and finite";
        break;
    case CS_MAX_STEP:
    case CS_INITIAL_STEP:
        if (!(isfinite(value) && value >= 0.0))
            rule = "it must be >= 0 and finite (0: automatic)";
        break;
    case CS_MAX_WALL_TIME:
        if (!(isfinite(value) && value >= 0.0))
            rule = "it must be >= 0 and finite, in seconds (0: no limit)";
        break;
    default:
        return fmi2Error;
    }
    if (rule != NULL) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: parameter %s = %g is not allowed: %s", function,
                    cs_names[k], value, rule);
        return fmi2Error;
    }
    if (!apply)
        return fmi2OK;
    switch (k) {
    case CS_RTOL: inst->cs.rtol = value; inst->cs.rtol_set = 1; break;
    case CS_ATOL_SCALE: inst->cs.atol_scale = value; break;
    case CS_MAX_STEP: inst->cs.max_step = value; break;
    case CS_INITIAL_STEP: inst->cs.initial_step = value; break;
    case CS_MAX_WALL_TIME: inst->cs.max_wall_time = value; break;
    default: break;
    }
    return fmi2OK;
}

fmi2Status fmi2_cs_get_integer(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Integer *value, const char *function)
{
    const Fmi2CoSimulationData *cs = &inst->cs;
    int k = cs_variable(inst, vr, CS_TYPE_Integer, function);
    switch (k) {
    case CS_SOLVER: *value = cs->solver; break;
    case CS_MAX_STEPS: *value = cs->max_steps; break;
    case CS_MAX_TOTAL_STEPS: *value = cs->max_total_steps; break;
    case CS_STEPS: *value = cs->steps; break;
    case CS_REJECTED_STEPS: *value = cs->rejected_steps; break;
    case CS_RHS_EVALUATIONS: *value = cs->rhs_evaluations; break;
    case CS_JACOBIAN_EVALUATIONS: *value = cs->jacobian_evaluations; break;
    case CS_LU_DECOMPOSITIONS: *value = cs->lu_decompositions; break;
    case CS_STABILITY_LIMITED_STEPS: *value = cs->stability_limited_steps; break;
    case CS_FAILURE: *value = cs->failure; break;
    default: return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2_cs_set_integer(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Integer value, int apply,
                               const char *function)
{
    int k = cs_variable(inst, vr, CS_TYPE_Integer, function);
    if (k < 0 || !cs_settable(inst, k, function))
        return fmi2Error;
    if (k == CS_SOLVER) {
        const char *why = solver_not_allowed((int)value);
        if (why != NULL) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "%s: parameter cs_solver = %d is not allowed: %s",
                        function, (int)value, why);
            return fmi2Error;
        }
        if (apply)
            inst->cs.solver = (int)value;
        return fmi2OK;
    }
    if (k == CS_MAX_TOTAL_STEPS) {
        if (value < 0) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "%s: parameter cs_max_total_steps = %d is not allowed: "
                        "it must be >= 0 (0: no limit)", function, (int)value);
            return fmi2Error;
        }
        if (apply)
            inst->cs.max_total_steps = (int)value;
        return fmi2OK;
    }
    if (k == CS_MAX_STEPS) {
        if (value < 1) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "%s: parameter cs_max_steps = %d is not allowed: it "
                        "must be >= 1", function, (int)value);
            return fmi2Error;
        }
        if (apply)
            inst->cs.max_steps = (int)value;
        return fmi2OK;
    }
    return fmi2Error;
}

fmi2Status fmi2_cs_get_boolean(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Boolean *value, const char *function)
{
    int k = cs_variable(inst, vr, CS_TYPE_Boolean, function);
    if (k == CS_SENSITIVITY_ERROR_CONTROL)
        *value = inst->cs.sensitivity_error_control ? fmi2True : fmi2False;
    else if (k == CS_INTERPOLATE)
        *value = inst->cs.interpolate ? fmi2True : fmi2False;
    else if (k == CS_SENSITIVITY_COUPLING)
        *value = inst->cs.sensitivity_coupling ? fmi2True : fmi2False;
    else if (k == CS_STIFF)
        *value = ode_stiff(inst->cs.stiff_steps, inst->cs.stability_limited_steps,
                           inst->cs.steps) ? fmi2True : fmi2False;
    else
        return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2_cs_set_boolean(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Boolean value, int apply,
                               const char *function)
{
    int k = cs_variable(inst, vr, CS_TYPE_Boolean, function);
    if (k < 0 || !cs_settable(inst, k, function))
        return fmi2Error;
    if (apply && k == CS_SENSITIVITY_ERROR_CONTROL)
        inst->cs.sensitivity_error_control = value ? 1 : 0;
    else if (apply && k == CS_INTERPOLATE)
        inst->cs.interpolate = value ? 1 : 0;
    else if (apply && k == CS_SENSITIVITY_COUPLING)
        inst->cs.sensitivity_coupling = value ? 1 : 0;
    return fmi2OK;
}

fmi2Status fmi2_cs_start(Fmi2Instance *inst, const char *function)
{
    Fmi2CoSimulationData *cs = &inst->cs;
    if (!cs->rtol_set && inst->tolerance_defined) {
        if (!(inst->tolerance < 1.0)) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "%s: the tolerance %g of fmi2SetupExperiment is not "
                        "a relative tolerance (it must be < 1), which the "
                        "embedded solver (cs_rtol) needs", function,
                        inst->tolerance);
            return fmi2Error;
        }
        cs->rtol = inst->tolerance;
    }
    cs->steps = cs->rejected_steps = cs->rhs_evaluations = 0;
    cs->jacobian_evaluations = cs->lu_decompositions = 0;
    cs->h_next = 0.0;
    cs->err_prev = 0.0;
    cs->ahead = 0;
    cs->f_ahead_valid = 0;
    cs->t_ahead = cs->dense_t_old = cs->dense_h = 0.0;
    cs->wall_used = 0.0;
    cs->stiff_steps = cs->nonstiff_steps = cs->stability_limited_steps = 0;
    cs->failure = CS_FAILURE_NONE;
    memset(&cs->adams, 0, sizeof cs->adams); /* started = 0 */
    return fmi2OK;
}

/* ---- validation of a restored state --------------------------------------- */

#define CS_INVALID(...)                                                        \
    do {                                                                       \
        char what_[256];                                                       \
        snprintf(what_, sizeof what_, __VA_ARGS__);                            \
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,                         \
                    "%s: the FMU state is not valid: %s", function, what_);    \
        return 0;                                                              \
    } while (0)

static int is_flag(int v) { return v == 0 || v == 1; }

int fmi2_cs_valid_state(Fmi2Instance *inst, const Fmi2CoSimulationData *cs,
                        const double *cs_state, int co_simulation, double time,
                        int stop_time_defined, double stop_time,
                        const char *function)
{
    size_t i, n = model_info.n_states;
    const char *why;
    double slack;
    if (!(isfinite(cs->rtol) && cs->rtol > 0.0 && cs->rtol < 1.0))
        CS_INVALID("cs_rtol = %g (0 < cs_rtol < 1)", cs->rtol);
    if (!(isfinite(cs->atol_scale) && cs->atol_scale > 0.0))
        CS_INVALID("cs_atol_scale = %g (positive and finite)", cs->atol_scale);
    if (!(isfinite(cs->max_step) && cs->max_step >= 0.0))
        CS_INVALID("cs_max_step = %g (>= 0 and finite)", cs->max_step);
    if (!(isfinite(cs->initial_step) && cs->initial_step >= 0.0))
        CS_INVALID("cs_initial_step = %g (>= 0 and finite)", cs->initial_step);
    if ((why = solver_not_allowed(cs->solver)) != NULL)
        CS_INVALID("cs_solver = %d: %s", cs->solver, why);
    if (cs->max_steps < 1)
        CS_INVALID("cs_max_steps = %d (>= 1)", cs->max_steps);
    if (cs->max_total_steps < 0)
        CS_INVALID("cs_max_total_steps = %d (>= 0)", cs->max_total_steps);
    if (!(isfinite(cs->max_wall_time) && cs->max_wall_time >= 0.0))
        CS_INVALID("cs_max_wall_time = %g (>= 0 and finite)", cs->max_wall_time);
    if (!(isfinite(cs->wall_used) && cs->wall_used >= 0.0))
        CS_INVALID("the wall time used %g (>= 0 and finite)", cs->wall_used);
    if (!is_flag(cs->rtol_set) || !is_flag(cs->sensitivity_error_control) ||
        !is_flag(cs->interpolate) || !is_flag(cs->sensitivity_coupling) ||
        !is_flag(cs->ahead) || !is_flag(cs->f_ahead_valid))
        CS_INVALID("a flag of the embedded solver is neither 0 nor 1 (rtol_set "
                   "%d, cs_sensitivity_error_control %d, cs_interpolate %d, "
                   "cs_sensitivity_coupling %d, ahead %d, f_ahead_valid %d)",
                   cs->rtol_set, cs->sensitivity_error_control,
                   cs->interpolate, cs->sensitivity_coupling, cs->ahead,
                   cs->f_ahead_valid);
    if (cs->steps < 0 || cs->rejected_steps < 0 || cs->rhs_evaluations < 0 ||
        cs->jacobian_evaluations < 0 || cs->lu_decompositions < 0 ||
        cs->stability_limited_steps < 0 ||
        cs->stability_limited_steps > cs->steps)
        CS_INVALID("a statistic of the embedded solver is negative");
    if (!(cs->stiff_steps >= 0 && cs->stiff_steps <= ODE_STIFF_STEPS &&
          cs->nonstiff_steps >= 0 && cs->nonstiff_steps <= ODE_NONSTIFF_STEPS))
        CS_INVALID("the stiffness detection's counts %d and %d (0 to %d and "
                   "0 to %d)", cs->stiff_steps, cs->nonstiff_steps,
                   ODE_STIFF_STEPS, ODE_NONSTIFF_STEPS);
    if (!(cs->failure >= CS_FAILURE_NONE && cs->failure <= CS_FAILURE_LAST))
        CS_INVALID("cs_failure = %d (0 to %d)", cs->failure, CS_FAILURE_LAST);
    if (!(isfinite(cs->h_next) && cs->h_next >= 0.0))
        CS_INVALID("the next step size %g (>= 0 and finite)", cs->h_next);
    if (!(isfinite(cs->err_prev) && cs->err_prev >= 0.0))
        CS_INVALID("the previous error norm %g (>= 0 and finite)", cs->err_prev);
    if (!(isfinite(cs->t_ahead) && isfinite(cs->dense_t_old) &&
          isfinite(cs->dense_h)))
        CS_INVALID("the integrator's time %g or dense output interval "
                   "[%g, +%g] is not finite", cs->t_ahead, cs->dense_t_old,
                   cs->dense_h);
    if (co_simulation && cs_state != NULL &&
        (why = ode_adams_invalid(&cs->adams, cs_state + 2 * n, n)) != NULL)
        CS_INVALID("the Adams method's history: %s", why);
    if (!cs->ahead)
        return 1;
    /* ahead: the integrator is at t_ahead >= time, and its last step's dense
     * output covers the FMU's time */
    if (!co_simulation || cs_state == NULL)
        CS_INVALID("a Model Exchange state cannot have the embedded solver "
                   "ahead of the FMU's time");
    slack = 1e-9 * fmax(1.0, fmax(fabs(cs->t_ahead), fabs(cs->dense_h)));
    if (!(cs->dense_h > 0.0))
        CS_INVALID("the embedded solver is ahead (at t=%.17g) but its dense "
                   "output interval has length %g (> 0)", cs->t_ahead,
                   cs->dense_h);
    if (!(cs->dense_t_old <= time + slack && time <= cs->t_ahead + slack &&
          fabs(cs->dense_t_old + cs->dense_h - cs->t_ahead) <= slack))
        CS_INVALID("the embedded solver's dense output [%.17g, %.17g] and its "
                   "time %.17g do not cover the FMU's time %.17g",
                   cs->dense_t_old, cs->dense_t_old + cs->dense_h, cs->t_ahead,
                   time);
    if (stop_time_defined &&
        cs->t_ahead > stop_time + fmi2_stop_time_slack(stop_time, cs->dense_h))
        CS_INVALID("the embedded solver's time %.17g is past the stop time "
                   "%.17g", cs->t_ahead, stop_time);
    /* its x (n), dense output (ODE_DENSE_VECTORS n) or Adams history, and the
     * rest of its state are finite; f (n) if f_ahead_valid */
    for (i = 0; i < FMI2_CS_STATE_SIZE(n); ++i) {
        if (i >= n && i < 2 * n && !cs->f_ahead_valid)
            continue;
        if (!isfinite(cs_state[i]))
            CS_INVALID("the embedded solver's %s of %s is not finite (%g)",
                       i < n ? "state" : i < 2 * n ? "derivative"
                       : cs->solver == CS_SOLVER_ADAMS ? "divided difference"
                                                       : "dense output",
                       model_info.state_names[i % n], cs_state[i]);
    }
    if (cs->solver == CS_SOLVER_ADAMS && !cs->adams.started)
        CS_INVALID("the Adams method is ahead of the FMU's time but has no "
                   "history");
    return 1;
}
#undef CS_INVALID

/* ---- the ODE system seen by the solvers ---------------------------------- */

static int cs_rhs(void *user, double t, const double *x, double *dx)
{
    Fmi2Instance *inst = (Fmi2Instance *)user;
    return model_info.evaluate(&inst->ctx, t, x, dx, NULL) == MODEL_OK
               ? ODE_OK
               : ODE_MODEL_ERROR;
}

static int cs_accept(void *user, double t, const double *x)
{
    Fmi2Instance *inst = (Fmi2Instance *)user;
    return model_info.accept(&inst->ctx, t, x) == MODEL_OK ? ODE_OK
                                                          : ODE_MODEL_ERROR;
}

static int cs_jacobian(void *user, double t, const double *x, double *J)
{
    Fmi2Instance *inst = (Fmi2Instance *)user;
    return model_info.state_jacobian(&inst->ctx, t, x, J) == MODEL_OK
               ? ODE_OK
               : ODE_MODEL_ERROR;
}

static int cs_directional(void *user, double t, const double *x,
                          const double *v, double *dv)
{
    Fmi2Instance *inst = (Fmi2Instance *)user;
    return model_info.directional_derivative(&inst->ctx, t, x, v, dv, NULL) ==
                   MODEL_OK
               ? ODE_OK
               : ODE_MODEL_ERROR;
}

/* What may help a run that needs too many steps, for the solver in use. */
static const char *stiffness_hint(const Fmi2CoSimulationData *cs, int stiff)
{
    if (cs->solver == CS_SOLVER_ROSENBROCK)
        return "the design may be unphysical (a fast or unstable motion) or the "
               "tolerance too tight (cs_rtol)";
    if (cs->solver == CS_SOLVER_ADAMS)
        return "the design may be unphysical (a fast or unstable motion), the "
               "tolerance too tight (cs_rtol) or the problem stiff (the Adams "
               "method does not detect stiffness; Dormand-Prince and DOP853 do)";
    if (!stiff)
        return "the design may be unphysical (a fast or unstable motion) or the "
               "tolerance too tight (cs_rtol); the explicit method's steps were "
               "not stability-limited (the problem is not stiff)";
    if (solver_not_allowed(CS_SOLVER_ROSENBROCK) == NULL)
        return "the design is stiff: the explicit method's steps were limited "
               "by its stability (cs_solver = Rosenbrock steps past that limit)";
    return "the design is stiff: the explicit method's steps were limited by "
           "its stability (this FMU has no Rosenbrock method: use Model "
           "Exchange with an implicit solver such as CVode)";
}

/* The run's budget (cs_max_total_steps, cs_max_wall_time), checked before
 * every step attempt: stop with an error rather than run on for minutes.
 * start: the wall clock at the start of this fmi2DoStep. */
typedef struct CsBudget {
    Fmi2Instance *inst;
    double start;
    const OdeHistory *history; /* whether the explicit method detected stiffness */
} CsBudget;

static int cs_budget(void *user, const OdeStatistics *stats, double t)
{
    CsBudget *b = (CsBudget *)user;
    const Fmi2CoSimulationData *cs = &b->inst->cs;
    const int stiff = ode_stiff(b->history->stiff_steps, stats->stability_limited_steps,
                                stats->steps);
    if (cs->max_total_steps > 0 &&
        (long)stats->steps + stats->rejected_steps >= (long)cs->max_total_steps) {
        log_message(b->inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2DoStep: the run's step budget is exhausted at "
                    "t=%.17g: cs_max_total_steps = %d internal step attempts "
                    "since initialization (%d accepted, %d rejected); %s", t,
                    cs->max_total_steps, stats->steps, stats->rejected_steps,
                    stiffness_hint(cs, stiff));
        return 1;
    }
    /* the clock every 16 attempts: reading it costs ~5 % of a small model's step */
    if (cs->max_wall_time > 0.0 && ((stats->steps + stats->rejected_steps) & 15) == 0 &&
        cs->wall_used + (wall_seconds() - b->start) > cs->max_wall_time) {
        log_message(b->inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2DoStep: the run's wall-time budget is exhausted at "
                    "t=%.17g: cs_max_wall_time = %g s spent in fmi2DoStep "
                    "since initialization (%d steps accepted, %d rejected); "
                    "%s", t, cs->max_wall_time, stats->steps,
                    stats->rejected_steps, stiffness_hint(cs, stiff));
        return 1;
    }
    return 0;
}

static void cs_log(void *user, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;

static void cs_log(void *user, const char *fmt, ...)
{
    Fmi2Instance *inst = (Fmi2Instance *)user;
    char buffer[FMI2_LOG_BUFFER_SIZE];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, ap);
    va_end(ap);
    log_message(inst, fmi2Error, LOG_STATUS_ERROR, "fmi2DoStep: %s", buffer);
}

/* ---- Co-Simulation API ---------------------------------------------------- */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    const ModelInfo *mi = &model_info;
    Fmi2CoSimulationData *cs;
    OdeSystem sys;
    OdeSettings set;
    OdeStatistics stats;
    OdeHistory history;
    OdeDense dense;
    CsBudget budget;
    double t, t_end, t_limit, slack, *xa, *fa;
    size_t n;
    int f_valid, status;
    BEGIN(c, fmi2DoStep)
    (void)noSetFMUStatePriorToCurrentPoint; /* no history is kept */
    log_call(inst, "fmi2DoStep(currentCommunicationPoint=%.17g, "
             "communicationStepSize=%.17g)", currentCommunicationPoint,
             communicationStepSize);
    cs = &inst->cs;

    if (!(isfinite(currentCommunicationPoint) &&
          isfinite(communicationStepSize) && communicationStepSize >= 0.0)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2DoStep: currentCommunicationPoint = %g and "
                    "communicationStepSize = %g must be finite, the step size "
                    ">= 0", currentCommunicationPoint, communicationStepSize);
        return fmi2_finish(inst, fmi2Error);
    }
    /* Importers compute communication points as start + n * h: accept the
     * rounding difference to our own time. */
    slack = 1e-9 * fmax(1.0, fmax(fabs(inst->time), communicationStepSize));
    if (fabs(currentCommunicationPoint - inst->time) > slack) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2DoStep: currentCommunicationPoint = %.17g is not the "
                    "FMU's time %.17g (to go back, restore an FMU state with "
                    "fmi2SetFMUstate)", currentCommunicationPoint, inst->time);
        return fmi2_finish(inst, fmi2Error);
    }
    t_end = currentCommunicationPoint + communicationStepSize;
    /* FMI 2.0 (fmi2SetupExperiment): computing past a defined stop time is an
     * error; a step that ends within rounding of it is not */
    if (inst->stop_time_defined &&
        t_end > inst->stop_time + fmi2_stop_time_slack(inst->stop_time,
                                                       communicationStepSize)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2DoStep: the step from t=%.17g by %.17g ends at "
                    "t=%.17g, past the stop time %.17g of "
                    "fmi2SetupExperiment", currentCommunicationPoint,
                    communicationStepSize, t_end, inst->stop_time);
        return fmi2_finish(inst, fmi2Error);
    }
    if (communicationStepSize == 0.0)
        return fmi2OK;
    if (solver_not_allowed(cs->solver) != NULL) { /* set through a forged state */
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2DoStep: cs_solver = %d is not allowed: %s", cs->solver,
                    solver_not_allowed(cs->solver));
        return fmi2_finish(inst, fmi2Error);
    }

    sys.n = mi->n_states;
    sys.n_block = mi->n_model_states > 0 ? mi->n_model_states : mi->n_states;
    sys.n_error = cs->sensitivity_error_control ? sys.n : sys.n_block;
    sys.time_dependent = mi->time_dependent;
    sys.nominal = mi->state_nominals;
    sys.names = mi->state_names;
    sys.user = inst;
    sys.rhs = cs_rhs;
    sys.accept = mi->accept != NULL ? cs_accept : NULL;
    sys.jacobian = solver_not_allowed(CS_SOLVER_ROSENBROCK) == NULL ? cs_jacobian : NULL;
    sys.directional = mi->directional_derivative != NULL ? cs_directional : NULL;
    sys.log = cs_log;
    budget.inst = inst;
    budget.history = &history;
    budget.start = (cs->max_wall_time > 0.0) ? wall_seconds() : 0.0;
    sys.budget = (cs->max_total_steps > 0 || cs->max_wall_time > 0.0) ? cs_budget
                                                                      : NULL;
    sys.budget_user = &budget;
    set.rtol = cs->rtol;
    set.atol_scale = cs->atol_scale;
    set.max_step = cs->max_step;
    set.initial_step = cs->initial_step;
    set.max_steps = cs->max_steps;
    set.sensitivity_coupling = cs->sensitivity_coupling;
    stats.steps = cs->steps;
    stats.rejected_steps = cs->rejected_steps;
    stats.rhs_evaluations = cs->rhs_evaluations;
    stats.jacobian_evaluations = cs->jacobian_evaluations;
    stats.lu_decompositions = cs->lu_decompositions;
    stats.stability_limited_steps = cs->stability_limited_steps;
    history.h_next = cs->h_next;
    history.err_prev = cs->err_prev;
    history.stiff_steps = cs->stiff_steps;
    history.nonstiff_steps = cs->nonstiff_steps;

    n = sys.n;
    xa = inst->cs_state;
    fa = xa + n;
    dense.c = fa + n;
    dense.t_old = cs->dense_t_old;
    dense.h = cs->dense_h;
    if (!cs->ahead) { /* the integrator starts from the FMU's state */
        memcpy(xa, inst->r + inst->vr_states, n * sizeof(double));
        memcpy(fa, inst->r + inst->vr_derivatives, n * sizeof(double));
        cs->f_ahead_valid = inst->derivatives_valid;
        cs->t_ahead = inst->time;
    }
    /* how far internal steps may go: past t_end only with cs_interpolate,
     * and never past the stop time (the model need not exist beyond it) */
    t_limit = t_end;
    if (cs->interpolate && inst->stop_time_defined && inst->stop_time > t_end)
        t_limit = inst->stop_time;
    t = cs->t_ahead;
    f_valid = cs->f_ahead_valid;
    inst->outputs_valid = 0;
    status = ODE_OK;
    if (n > 0 && t_end > t && cs->solver == CS_SOLVER_ADAMS) {
        status = ode_adams_integrate(&sys, &set, &t, t_end, t_limit, xa, fa,
                                     &f_valid, &cs->adams, fa + n, &stats,
                                     inst->cs_work);
        /* its last step is the interval its history interpolates */
        dense.h = cs->adams.h_old;
        dense.t_old = t - dense.h;
    } else if (n > 0 && t_end > t) {
        status = ode_integrate(cs->solver == CS_SOLVER_ROSENBROCK ? ODE_ROSENBROCK
                               : cs->solver == CS_SOLVER_DOP853  ? ODE_DOP853
                                                                 : ODE_DORMAND_PRINCE,
                               &sys, &set, &t, t_end, t_limit, xa, fa, &f_valid,
                               &history, &stats, &dense, inst->cs_work,
                               inst->cs_iwork);
    }
    if (n == 0)
        t = t_end;
    cs->t_ahead = t;
    cs->f_ahead_valid = f_valid;
    cs->dense_t_old = dense.t_old;
    cs->dense_h = dense.h;
    cs->steps = stats.steps;
    cs->rejected_steps = stats.rejected_steps;
    cs->rhs_evaluations = stats.rhs_evaluations;
    cs->jacobian_evaluations = stats.jacobian_evaluations;
    cs->lu_decompositions = stats.lu_decompositions;
    cs->stability_limited_steps = stats.stability_limited_steps;
    cs->h_next = history.h_next;
    cs->err_prev = history.err_prev;
    cs->stiff_steps = history.stiff_steps;
    cs->nonstiff_steps = history.nonstiff_steps;
    cs->failure = status == ODE_OK               ? CS_FAILURE_NONE
                  : status == ODE_STEP_LIMIT     ? CS_FAILURE_STEP_LIMIT
                  : status == ODE_STIFF          ? CS_FAILURE_STIFF
                  : status == ODE_STEP_UNDERFLOW ? CS_FAILURE_STEP_SIZE
                  : status == ODE_BUDGET         ? CS_FAILURE_BUDGET
                  : status == ODE_MODEL_ERROR    ? CS_FAILURE_MODEL
                                                 : CS_FAILURE_SOLVER;
    if (cs->max_wall_time > 0.0)
        cs->wall_used += wall_seconds() - budget.start;

    if (status != ODE_OK || t <= t_end) {
        /* the integrator stopped at the FMU's time: hand over its state */
        memcpy(inst->r + inst->vr_states, xa, n * sizeof(double));
        memcpy(inst->r + inst->vr_derivatives, fa, n * sizeof(double));
        inst->derivatives_valid = f_valid;
        inst->time = status == ODE_OK ? t_end : t;
        cs->ahead = 0;
    } else { /* ahead: the states at t_end from the last step's dense output */
        if (cs->solver == CS_SOLVER_ADAMS)
            ode_adams_evaluate(&cs->adams, fa + n, n, t, xa, t_end,
                               inst->r + inst->vr_states);
        else
            ode_dense_evaluate(&dense, n, t_end, inst->r + inst->vr_states);
        inst->derivatives_valid = 0;
        inst->time = t_end;
        cs->ahead = 1;
    }

    if (status != ODE_OK) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2DoStep: the step from t=%.17g to t=%.17g failed at "
                    "t=%.17g (%s)", currentCommunicationPoint, t_end, t,
                    status == ODE_MODEL_ERROR
                        ? "the model could not be evaluated, see above"
                        : "see above");
        return fmi2_finish(inst, fmi2Error);
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    BEGIN(c, fmi2CancelStep)
    /* unreachable: fmi2DoStep never returns fmi2Pending */
    return fmi2OK;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c,
                                       const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    BEGIN(c, fmi2SetRealInputDerivatives)
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0)
        return fmi2OK;
    log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                "fmi2SetRealInputDerivatives: this FMU has no inputs");
    return fmi2_finish(inst, fmi2Error);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c,
                                        const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[])
{
    BEGIN(c, fmi2GetRealOutputDerivatives)
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0)
        return fmi2OK;
    log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                "fmi2GetRealOutputDerivatives: output derivatives are not "
                "provided (maxOutputDerivativeOrder=\"0\")");
    return fmi2_finish(inst, fmi2Error);
}

static fmi2Status status_not_available(Fmi2Instance *inst, const char *function,
                                       int kind)
{
    log_message(inst, fmi2Warning, LOG_STATUS_WARNING,
                "%s: status kind %d is not available (fmi2DoStep never "
                "returns fmi2Pending)", function, kind);
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s,
                         fmi2Status *value)
{
    BEGIN(c, fmi2GetStatus)
    (void)value;
    return status_not_available(inst, "fmi2GetStatus", (int)s);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s,
                             fmi2Real *value)
{
    BEGIN(c, fmi2GetRealStatus)
    if (s == fmi2LastSuccessfulTime && value != NULL) {
        *value = inst->time;
        return fmi2OK;
    }
    return status_not_available(inst, "fmi2GetRealStatus", (int)s);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Integer *value)
{
    BEGIN(c, fmi2GetIntegerStatus)
    (void)value;
    return status_not_available(inst, "fmi2GetIntegerStatus", (int)s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Boolean *value)
{
    BEGIN(c, fmi2GetBooleanStatus)
    if (s == fmi2Terminated && value != NULL) {
        *value = fmi2False; /* the model never asks to stop */
        return fmi2OK;
    }
    return status_not_available(inst, "fmi2GetBooleanStatus", (int)s);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                               fmi2String *value)
{
    BEGIN(c, fmi2GetStringStatus)
    (void)value;
    return status_not_available(inst, "fmi2GetStringStatus", (int)s);
}
