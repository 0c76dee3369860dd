/*
 * fmi2_instance.h -- the FMI 2.0 instance shared by the files of the
 * hand-written FMI layer: fmi2_common.c (what both interfaces share),
 * fmi2_fmu_state.c (the FMU state), fmi2_model_exchange.c (Model Exchange
 * only) and the Co-Simulation layer, fmi2_co_simulation.c (or, in an FMU
 * without Co-Simulation, fmi2_no_co_simulation.c).  Internal to the FMU:
 * nothing declared here is part of the FMI API, and the functions below
 * should not be exported from the shared library (build with
 * -fvisibility=hidden; the fmi2* functions carry their own export
 * attribute).  Their link names get the FMI2_FUNCTION_PREFIX too
 * (fmi2_prefix.h), so that two FMUs can be linked into one program.
 *
 * Which interfaces an FMU has is decided by the files compiled into it, not
 * by a macro: the shared code calls the Co-Simulation layer's hooks below
 * (fmi2_cs_available() says whether fmi2CoSimulation is supported).
 */
#ifndef FMI2_INSTANCE_H
#define FMI2_INSTANCE_H

#include <stddef.h>

/* The build configuration of this FMU, written next to the sources by
 * generator/build.py, so that rebuilding the binary from the FMU's sources
 * (FMI 2.0 source FMUs carry no compiler flags) gives the same FMU: it
 * defines FMI2_CS_DEFAULT_TOLERANCE (the DefaultExperiment tolerance). */
#include "fmi2_runtime_config.h"

#include "fmi2_prefix.h"
#include "fmi2Functions.h"
/* FMI2_FUNCTION_PREFIX: fmi2Functions.h names every FMI function
 * fmi2FullName(fmi2Xxx); the copy that fmpy ships (and this FMU carries)
 * defines fmi2FullName(name) as name whatever the prefix, the standard's
 * copy as PREFIX##name.  Defined here as the standard's, so that the
 * definitions below this point get the prefix with either header (the
 * prefixed functions then lack fmi2Functions.h's export attribute, as with
 * the standard header, whose FMI2_Export is empty with a prefix: a prefixed
 * build is for static linking). */
#ifdef FMI2_FUNCTION_PREFIX
#undef fmi2FullName
#define fmi2FullName(name) FMI2_PREFIX_PASTE(FMI2_FUNCTION_PREFIX, name)
#endif
#include "model_interface.h"
#include "solvers.h" /* OdeAdams: the Adams method's history is Co-Simulation data */

/* ---- log categories ------------------------------------------------------
 * The categories this FMU declares in <LogCategories> of
 * modelDescription.xml, in this order.  The XML writer mirrors this list
 * (one X(enum constant, "name", "description") per line, so that it can
 * also be read mechanically; tests/runtime checks the test XML against it). */
/* clang-format off */
#define FMI2_LOG_CATEGORIES(X) \
    X(LOG_STATUS_ERROR, "logStatusError", "Errors: why a call returned fmi2Error (always logged)") \
    X(LOG_STATUS_WARNING, "logStatusWarning", "Warnings") \
    X(LOG_SINGULAR_LINEAR_SYSTEMS, "logSingularLinearSystems", "Singular or ill-conditioned linear systems") \
    X(LOG_NONLINEAR_SYSTEMS, "logNonlinearSystems", "Iterations of nonlinear systems") \
    X(LOG_CALLS, "logCalls", "Calls of FMI functions and their arguments") \
    X(LOG_ALL, "logAll", "All of the above")
/* clang-format on */

#define FMI2_LOG_CATEGORY_ENUM_(id, name, description) id,
typedef enum { FMI2_LOG_CATEGORIES(FMI2_LOG_CATEGORY_ENUM_) LOG_N_CATEGORIES } LogCategory;
#undef FMI2_LOG_CATEGORY_ENUM_

/* ---- states of the FMI 2.0 calling sequence ------------------------------
 * One bit each, so that every function can state the set of states it may
 * be called in as a bitmask.  The Co-Simulation states are here so that
 * the common functions' masks already cover them. */
typedef enum {
    STATE_INSTANTIATED = 1 << 0,
    STATE_INITIALIZATION_MODE = 1 << 1,
    STATE_EVENT_MODE = 1 << 2,           /* ME */
    STATE_CONTINUOUS_TIME_MODE = 1 << 3, /* ME */
    STATE_STEP_COMPLETE = 1 << 4,        /* CS */
    STATE_STEP_IN_PROGRESS = 1 << 5,     /* CS */
    STATE_STEP_FAILED = 1 << 6,          /* CS */
    STATE_STEP_CANCELED = 1 << 7,        /* CS */
    STATE_TERMINATED = 1 << 8,
    STATE_ERROR = 1 << 9,
    STATE_FATAL = 1 << 10
} InstanceState;

/* Every state but Fatal. */
#define ALL_LIVE_STATES                                                        \
    (STATE_INSTANTIATED | STATE_INITIALIZATION_MODE | STATE_EVENT_MODE |       \
     STATE_CONTINUOUS_TIME_MODE | STATE_STEP_COMPLETE |                        \
     STATE_STEP_IN_PROGRESS | STATE_STEP_FAILED | STATE_STEP_CANCELED |        \
     STATE_TERMINATED | STATE_ERROR)
/* Values are usable (for debugging only in Error). */
#define READABLE_STATES                                                        \
    (STATE_INITIALIZATION_MODE | STATE_EVENT_MODE |                            \
     STATE_CONTINUOUS_TIME_MODE | STATE_STEP_COMPLETE | STATE_STEP_FAILED |    \
     STATE_STEP_CANCELED | STATE_TERMINATED | STATE_ERROR)

#define FMI2_LOG_BUFFER_SIZE 1024

/* ---- Co-Simulation runtime variables --------------------------------------
 * The embedded solver's parameters and statistics belong to the runtime, not
 * to the model: they follow the model's Real block in the value-reference
 * layout, at n_model_reals + offset (one number per variable, whatever its
 * type, so that value references stay unique).  The XML writer
 * (generator/model_description.py) mirrors this list; one
 * V(enum constant, "name", type) per line so that it can be read
 * mechanically.  Model Exchange instances accept and ignore the parameters. */
/* clang-format off */
#define FMI2_CS_VARIABLES(V) \
    V(CS_RTOL, "cs_rtol", Real) \
    V(CS_ATOL_SCALE, "cs_atol_scale", Real) \
    V(CS_MAX_STEP, "cs_max_step", Real) \
    V(CS_INITIAL_STEP, "cs_initial_step", Real) \
    V(CS_SOLVER, "cs_solver", Enumeration) \
    V(CS_MAX_STEPS, "cs_max_steps", Integer) \
    V(CS_SENSITIVITY_ERROR_CONTROL, "cs_sensitivity_error_control", Boolean) \
    V(CS_INTERPOLATE, "cs_interpolate", Boolean) \
    V(CS_SENSITIVITY_COUPLING, "cs_sensitivity_coupling", Boolean) \
    V(CS_MAX_TOTAL_STEPS, "cs_max_total_steps", Integer) \
    V(CS_MAX_WALL_TIME, "cs_max_wall_time", Real) \
    V(CS_STEPS, "cs_steps", Integer) \
    V(CS_REJECTED_STEPS, "cs_rejected_steps", Integer) \
    V(CS_RHS_EVALUATIONS, "cs_rhs_evaluations", Integer) \
    V(CS_JACOBIAN_EVALUATIONS, "cs_jacobian_evaluations", Integer) \
    V(CS_LU_DECOMPOSITIONS, "cs_lu_decompositions", Integer) \
    V(CS_STABILITY_LIMITED_STEPS, "cs_stability_limited_steps", Integer) \
    V(CS_FAILURE, "cs_failure", Enumeration) \
    V(CS_STIFF, "cs_stiff", Boolean)
/* clang-format on */

#define FMI2_CS_VARIABLE_ENUM_(id, name, type) id,
typedef enum { FMI2_CS_VARIABLES(FMI2_CS_VARIABLE_ENUM_) CS_N_VARIABLES } CsVariable;
#undef FMI2_CS_VARIABLE_ENUM_

/* Values of the cs_solver enumeration. */
#define CS_SOLVER_DORMAND_PRINCE 1
#define CS_SOLVER_ROSENBROCK 2
#define CS_SOLVER_DOP853 3
#define CS_SOLVER_ADAMS 4

/* Values of the cs_failure enumeration: why the last fmi2DoStep failed, so
 * that an importer can react without reading the message (which says more).
 * Mirrored by CS_FAILURE_ITEMS of generator/model_description.py. */
#define CS_FAILURE_NONE 0
#define CS_FAILURE_STEP_LIMIT 1 /* cs_max_steps did not reach the communication point */
#define CS_FAILURE_STIFF 2      /* the same, the explicit method stability-limited */
#define CS_FAILURE_STEP_SIZE 3  /* the step size fell below rounding */
#define CS_FAILURE_BUDGET 4     /* cs_max_total_steps or cs_max_wall_time spent */
#define CS_FAILURE_MODEL 5      /* the model could not be evaluated */
#define CS_FAILURE_SOLVER 6     /* a non-finite Jacobian or stage, a singular matrix */
#define CS_FAILURE_LAST 6

/* Everything of the Co-Simulation layer that an FMU state must capture:
 * plain data, copied and serialized as a whole. */
typedef struct Fmi2CoSimulationData {
    /* parameters (see fmi2_co_simulation.c for meaning and defaults) */
    double rtol;
    int rtol_set; /* cs_rtol set explicitly: it wins over fmi2SetupExperiment */
    double atol_scale;
    double max_step;
    double initial_step;
    int solver;
    int max_steps;
    int sensitivity_error_control;
    int interpolate; /* step past communication points, interpolate there */
    int sensitivity_coupling; /* Rosenbrock: W with the blocks B_j */
    /* the run's budget since initialization (0: none): internal step attempts,
     * and wall time spent in fmi2DoStep (wall_used so far) */
    int max_total_steps;
    double max_wall_time;
    double wall_used;
    /* statistics since initialization */
    int steps, rejected_steps, rhs_evaluations, jacobian_evaluations,
        lu_decompositions;
    /* step-size control carried from one communication step to the next */
    double h_next;   /* proposal for the next step; 0: not yet known */
    double err_prev; /* previous accepted error norm (PI controller) */
    /* cs_interpolate: the integrator may be ahead of the communication point
     * (ahead = 1): at t_ahead, with its state and derivative in cs_state and
     * the dense output of its last step (from dense_t_old, length dense_h). */
    int ahead;
    int f_ahead_valid;
    double t_ahead, dense_t_old, dense_h;
    /* stiffness detection of the explicit methods (OdeHistory) */
    int stiff_steps, nonstiff_steps, stability_limited_steps;
    int failure; /* cs_failure: CS_FAILURE_* of the last fmi2DoStep */
    /* the Adams method's history (its divided differences: in cs_state) */
    OdeAdams adams;
} Fmi2CoSimulationData;

/* doubles of the integrator state of a Co-Simulation instance with n states:
 * x (n), f (n), then the Runge-Kutta methods' dense-output coefficients (8 n,
 * ODE_DENSE_VECTORS of solvers.h) or, in the same place, the Adams method's
 * divided differences (ODE_ADAMS_COLUMNS n) */
#define FMI2_CS_DENSE_SIZE(n)                                                  \
    ((ODE_ADAMS_COLUMNS > ODE_DENSE_VECTORS ? ODE_ADAMS_COLUMNS : ODE_DENSE_VECTORS) * (n))
#define FMI2_CS_STATE_SIZE(n) (2 * (n) + FMI2_CS_DENSE_SIZE(n))

typedef struct Fmi2Instance {
    /* From fmi2Instantiate; copied so that the FMU does not depend on the
     * importer keeping its struct alive. */
    fmi2CallbackFunctions functions;
    char *instance_name; /* own copy, allocated with functions.allocateMemory */
    fmi2Type type;

    InstanceState state;

    /* fmi2SetupExperiment */
    fmi2Boolean tolerance_defined;
    fmi2Real tolerance;
    fmi2Real start_time;
    fmi2Boolean stop_time_defined;
    fmi2Real stop_time;

    fmi2Real time;

    /* All reals, indexed by value reference (see model_interface.h):
     * p = r, x = r + vr_states, dx = r + vr_derivatives, y = r + vr_outputs. */
    double *r;
    size_t n_reals;
    /* r has n_saved_reals >= n_reals doubles: after the value-referenced
     * reals, a Co-Simulation instance's integrator state (cs_state = r +
     * n_reals), then the model's memory (model_info.n_memory doubles,
     * ctx.memory), so that FMU states capture them with the rest. */
    size_t n_saved_reals;
    double *cs_state;
    size_t vr_states, vr_derivatives, vr_outputs;

    double *work; /* model_info.n_work doubles of model scratch */
    int *iwork;   /* model_info.n_iwork ints of model scratch */

    /* fmi2GetDirectionalDerivative: seed (n_states), df/dx seed (n_states),
     * dh/dx seed (n_outputs); NULL if the model provides none. */
    double *dd_work;

    /* Co-Simulation (only used by fmi2_co_simulation.c): settings, statistics
     * and step-size history (part of the FMU state), and the solver's
     * scratch, allocated once at instantiation of a CoSimulation instance. */
    Fmi2CoSimulationData cs;
    double *cs_work;
    int *cs_iwork;

    /* Handed to every model function: p = r, work, iwork, this instance. */
    ModelContext ctx;

    /* Caches.  initial_state_valid: the states in r are the model's
     * initial_state for the current parameters (only meaningful up to
     * fmi2ExitInitializationMode).  derivatives_valid / outputs_valid: the
     * dx / y blocks of r belong to the current (time, x, p). */
    int initial_state_valid;
    int derivatives_valid;
    int outputs_valid;

    int log_enabled[LOG_N_CATEGORIES];
    char log_buffer[FMI2_LOG_BUFFER_SIZE];  /* vsnprintf target */
    char log_escaped[FMI2_LOG_BUFFER_SIZE]; /* '%' doubled: importers printf it */
} Fmi2Instance;

/* ---- internal API of fmi2_common.c, for the other files of the layer ---- */

/* Format a message and pass it to the importer's logger.  Error and fatal
 * messages always go through; others only if `category` (or logAll) is
 * enabled. */
void log_message(Fmi2Instance *inst, fmi2Status status, LogCategory category,
                 const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;

/* Logs "function(...)" in category logCalls if that is enabled. */
void log_call(Fmi2Instance *inst, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;

/* 1 if inst is in one of the states of `allowed`; otherwise logs
 * "<function>: illegal call in state <state>", enters STATE_ERROR and
 * returns 0. */
int fmi2_check_state(Fmi2Instance *inst, unsigned allowed, const char *function);

/* Name of a state for messages. */
const char *fmi2_state_name(InstanceState state);

/* Every fmi2 function returns through this: a status of fmi2Error or worse
 * puts the instance into STATE_ERROR / STATE_FATAL. */
fmi2Status fmi2_finish(Fmi2Instance *inst, fmi2Status status);

/* The worse of two statuses. */
fmi2Status fmi2_worst(fmi2Status a, fmi2Status b);

/* 1 (after logging "<function>: argument <argument> must not be NULL") if
 * pointer is NULL, else 0. */
int fmi2_null_argument(Fmi2Instance *inst, const char *function,
                       const char *argument, const void *pointer);

/* Logs why vr is not the value reference of a Real variable: a runtime
 * variable of another type, or unknown (naming the valid range). */
void fmi2_log_unknown_vr(Fmi2Instance *inst, const char *function,
                         fmi2ValueReference vr);

/* Drop the cached derivatives and outputs (after a change of t or x). */
void fmi2_invalidate_results(Fmi2Instance *inst);

/* Make the states in r the model's initial state for the current
 * parameters at inst->time (check_parameters + initial_state), unless they
 * already are.  fmi2Error after logging on failure. */
fmi2Status fmi2_ensure_initial_state(Fmi2Instance *inst, const char *function);

/* Make the derivative block (with_outputs: and the output block) of r valid
 * for (inst->time, x in r, p in r), evaluating the model if needed and
 * checking that the results are finite.  fmi2Error after logging on
 * failure. */
fmi2Status fmi2_ensure_results(Fmi2Instance *inst, int with_outputs,
                               const char *function);

/* ---- hooks of the Co-Simulation layer ---------------------------------------
 * Called by fmi2_common.c and fmi2_fmu_state.c; defined by
 * fmi2_co_simulation.c, or by fmi2_no_co_simulation.c in an FMU without
 * Co-Simulation (there: no runtime variables, every value reference past the
 * model's Reals unknown). */
/* 1 if this FMU has Co-Simulation (fmi2Instantiate accepts
 * fmi2CoSimulation, the runtime variables exist), 0 if not. */
int fmi2_cs_available(void);
/* Start values of the runtime variables (instantiate, reset). */
void fmi2_cs_set_defaults(Fmi2Instance *inst);
/* Allocate the solver scratch of a CoSimulation instance; 0 if out of
 * memory.  fmi2_cs_free releases it. */
int fmi2_cs_allocate(Fmi2Instance *inst);
void fmi2_cs_free(Fmi2Instance *inst);
/* The runtime variables by value reference (vr >= inst->n_reals).  Return
 * fmi2Error after logging for an unknown value reference, a wrong type, a
 * state in which a parameter may not be set, or a bad value.  The setters
 * only check with apply = 0 and check and store with apply = 1, so that a
 * rejected fmi2Set* call changes nothing. */
fmi2Status fmi2_cs_get_real(Fmi2Instance *inst, fmi2ValueReference vr, fmi2Real *value,
                            const char *function);
fmi2Status fmi2_cs_set_real(Fmi2Instance *inst, fmi2ValueReference vr, fmi2Real value,
                            int apply, const char *function);
fmi2Status fmi2_cs_get_integer(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Integer *value, const char *function);
fmi2Status fmi2_cs_set_integer(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Integer value, int apply, const char *function);
fmi2Status fmi2_cs_get_boolean(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Boolean *value, const char *function);
fmi2Status fmi2_cs_set_boolean(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Boolean value, int apply, const char *function);
/* At fmi2ExitInitializationMode of a CoSimulation instance: check the
 * settings against the model (fmi2Error naming the parameter) and reset the
 * statistics and the step-size history. */
fmi2Status fmi2_cs_start(Fmi2Instance *inst, const char *function);
/* Whether the Co-Simulation data and integrator state of a restored FMU state
 * (fmi2DeSerializeFMUstate) are consistent: enumerations, finite positive
 * tolerances and step sizes, flags that agree with each other, a finite
 * integrator state where it is used.  `time` is the FMU's time, `co_simulation`
 * whether it is a Co-Simulation instance's (only those can be ahead), cs_state
 * its integrator state (NULL for Model Exchange).  Logs the first problem and
 * returns 0.  (fmi2_no_co_simulation.c checks only that the data is all
 * zero, as instantiated.) */
int fmi2_cs_valid_state(Fmi2Instance *inst, const Fmi2CoSimulationData *cs,
                        const double *cs_state, int co_simulation, double time,
                        int stop_time_defined, double stop_time, const char *function);

/* How far past a defined stop time the FMU may be asked to compute: a
 * floating-point slack relative to the stop time (communication points
 * computed as start + n h). */
double fmi2_stop_time_slack(double stop_time, double step);

/* In Model Exchange the importer's integrator may evaluate the model past the
 * stop time inside a step that it then interpolates back to the stop time
 * (fmpy's CVode does, by up to one step: at most 1/50 of the run with fmpy's
 * maximum step).  fmi2SetTime allows this fraction of the run beyond the stop
 * time; a completed integrator step past the stop time is an error. */
#define FMI2_ME_STOP_TIME_OVERSHOOT 0.05

/* Name of the variable with value reference vr (e.g. "m", "x", "der(x)");
 * NULL if vr is out of range. der() names are formatted into buf. */
const char *fmi2_variable_name(const Fmi2Instance *inst, fmi2ValueReference vr,
                               char *buf, size_t size);

#endif /* FMI2_INSTANCE_H */
