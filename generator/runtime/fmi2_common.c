/*
 * fmi2_common.c -- the part of the hand-written FMI 2.0 layer that Model
 * Exchange and Co-Simulation share, for every generated model: the
 * instance (fmi2Instantiate, fmi2FreeInstance, fmi2Reset), logging, the
 * calling-sequence state machine, fmi2SetupExperiment, initialization and
 * termination, the variables (fmi2Get* / fmi2Set*), the cached model
 * evaluation and fmi2GetDirectionalDerivative.  The model itself is reached
 * only through `model_info` (model_interface.h).
 *
 * What only one interface has lives beside it: fmi2_model_exchange.c (the
 * importer integrates), fmi2_co_simulation.c (fmi2DoStep, the runtime
 * variables; fmi2_no_co_simulation.c in an FMU without Co-Simulation), and
 * the FMU state in fmi2_fmu_state.c.  Where a shared function depends on
 * the Co-Simulation layer it calls that layer's hooks (fmi2_cs_*,
 * fmi2_instance.h), never an #ifdef: the set of compiled files decides.
 *
 * All model variables are Reals addressed by value reference; the instance
 * keeps them in one array r (parameters, states, derivatives, outputs).
 * There is no global mutable state: two instances in one process are
 * independent.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2_instance.h"

/* ---- log categories ----------------------------------------------------- */

/* Indexed by LogCategory (the descriptions are the XML's, see
 * FMI2_LOG_CATEGORIES). */
#define CATEGORY_NAME_(id, name, description) name,
static const char *const fmi2_log_category_names[LOG_N_CATEGORIES] = {
    FMI2_LOG_CATEGORIES(CATEGORY_NAME_)};
#undef CATEGORY_NAME_

/* ---- allowed states per function (FMI 2.0 standard, section 3.2.3 for ME,
 * 4.2.4 for CS) of the functions both interfaces have; those of one
 * interface, and of the FMU state, are beside their functions.  Fatal
 * allows nothing. ----------------------------------------------------------- */

#define MASK_fmi2SetDebugLogging ALL_LIVE_STATES
#define MASK_fmi2SetupExperiment STATE_INSTANTIATED
#define MASK_fmi2EnterInitializationMode STATE_INSTANTIATED
#define MASK_fmi2ExitInitializationMode STATE_INITIALIZATION_MODE
/* Error is not in the standard's table; accepting it (as a no-op) keeps the
 * importer's usual terminate-then-free clean-up from adding a second,
 * misleading error message after the real one. */
#define MASK_fmi2Terminate                                                     \
    (STATE_EVENT_MODE | STATE_CONTINUOUS_TIME_MODE | STATE_STEP_COMPLETE |     \
     STATE_STEP_FAILED | STATE_ERROR)
#define MASK_fmi2Reset (ALL_LIVE_STATES & ~STATE_STEP_IN_PROGRESS)
#define MASK_fmi2GetReal READABLE_STATES
#define MASK_fmi2GetInteger READABLE_STATES
#define MASK_fmi2GetBoolean READABLE_STATES
#define MASK_fmi2GetString READABLE_STATES
/* Which variables may be set in which state is checked per variable. */
#define MASK_fmi2SetReal                                                       \
    (STATE_INSTANTIATED | STATE_INITIALIZATION_MODE | STATE_EVENT_MODE |       \
     STATE_CONTINUOUS_TIME_MODE | STATE_STEP_COMPLETE)
#define MASK_fmi2SetInteger                                                    \
    (STATE_INSTANTIATED | STATE_INITIALIZATION_MODE | STATE_EVENT_MODE |       \
     STATE_STEP_COMPLETE)
#define MASK_fmi2SetBoolean MASK_fmi2SetInteger
#define MASK_fmi2SetString MASK_fmi2SetInteger
#define MASK_fmi2GetDirectionalDerivative READABLE_STATES

#define INSTANCE(c) ((Fmi2Instance *)(c))

/* Every instance function starts with this: a NULL instance cannot even
 * log, so it just fails. */
#define BEGIN(c, name)                                                         \
    Fmi2Instance *inst = INSTANCE(c);                                          \
    if (!fmi2_check_state(inst, MASK_##name, #name))                           \
        return fmi2Error;

/* ---- logging ------------------------------------------------------------ */

/* Importers pass the message to a printf-like function (the FMI 2.0 logger
 * is variadic), so a literal '%' must arrive as "%%". */
static void escape_percent(const char *in, char *out, size_t size)
{
    size_t j = 0;
    for (; *in != '\0' && j + 1 < size; ++in) {
        if (*in == '%') {
            if (j + 2 >= size)
                break;
            out[j++] = '%';
        }
        out[j++] = *in;
    }
    out[j] = '\0';
}

static int log_wanted(const Fmi2Instance *inst, fmi2Status status,
                      LogCategory category)
{
    /* Errors carry the reason the importer needs: never filter them. */
    if (status == fmi2Error || status == fmi2Fatal)
        return 1;
    if (inst->log_enabled[LOG_ALL] || inst->log_enabled[category])
        return 1;
    return status == fmi2Warning && inst->log_enabled[LOG_STATUS_WARNING];
}

static void vlog_message(Fmi2Instance *inst, fmi2Status status,
                         LogCategory category, const char *fmt, va_list ap)
{
    if (inst == NULL || inst->functions.logger == NULL ||
        !log_wanted(inst, status, category))
        return;
    vsnprintf(inst->log_buffer, sizeof inst->log_buffer, fmt, ap);
    escape_percent(inst->log_buffer, inst->log_escaped,
                   sizeof inst->log_escaped);
    inst->functions.logger(inst->functions.componentEnvironment,
                           inst->instance_name, status,
                           fmi2_log_category_names[category],
                           inst->log_escaped);
}

void log_message(Fmi2Instance *inst, fmi2Status status, LogCategory category,
                 const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog_message(inst, status, category, fmt, ap);
    va_end(ap);
}

void log_call(Fmi2Instance *inst, const char *fmt, ...)
{
    va_list ap;
    /* Checked here so that disabled call logging costs no formatting. */
    if (inst == NULL || !(inst->log_enabled[LOG_CALLS] || inst->log_enabled[LOG_ALL]))
        return;
    va_start(ap, fmt);
    vlog_message(inst, fmi2OK, LOG_CALLS, fmt, ap);
    va_end(ap);
}

/* ModelContext.log_error: the model's reason for returning MODEL_ERROR. */
static void model_log_error(void *instance, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog_message((Fmi2Instance *)instance, fmi2Error, LOG_STATUS_ERROR, fmt, ap);
    va_end(ap);
}

/* Before an instance exists (fmi2Instantiate failing) there is no instance
 * buffer; format on the stack. */
static void log_without_instance(const fmi2CallbackFunctions *functions,
                                 fmi2String instance_name, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

static void log_without_instance(const fmi2CallbackFunctions *functions,
                                 fmi2String instance_name, const char *fmt, ...)
{
    char buffer[FMI2_LOG_BUFFER_SIZE], escaped[FMI2_LOG_BUFFER_SIZE];
    va_list ap;
    if (functions == NULL || functions->logger == NULL)
        return;
    va_start(ap, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, ap);
    va_end(ap);
    escape_percent(buffer, escaped, sizeof escaped);
    functions->logger(functions->componentEnvironment,
                      instance_name != NULL ? instance_name : "?", fmi2Error,
                      fmi2_log_category_names[LOG_STATUS_ERROR], escaped);
}

/* ---- state machine ------------------------------------------------------ */

const char *fmi2_state_name(InstanceState state)
{
    switch (state) {
    case STATE_INSTANTIATED: return "Instantiated";
    case STATE_INITIALIZATION_MODE: return "InitializationMode";
    case STATE_EVENT_MODE: return "EventMode";
    case STATE_CONTINUOUS_TIME_MODE: return "ContinuousTimeMode";
    case STATE_STEP_COMPLETE: return "StepComplete";
    case STATE_STEP_IN_PROGRESS: return "StepInProgress";
    case STATE_STEP_FAILED: return "StepFailed";
    case STATE_STEP_CANCELED: return "StepCanceled";
    case STATE_TERMINATED: return "Terminated";
    case STATE_ERROR: return "Error";
    case STATE_FATAL: return "Fatal";
    }
    return "unknown";
}

fmi2Status fmi2_worst(fmi2Status a, fmi2Status b)
{
    /* fmi2Pending (CS only) is not a severity; everything else is ordered. */
    if (a == fmi2Pending)
        return b;
    if (b == fmi2Pending)
        return a;
    return a > b ? a : b;
}

fmi2Status fmi2_finish(Fmi2Instance *inst, fmi2Status status)
{
    if (inst != NULL) {
        if (status == fmi2Fatal)
            inst->state = STATE_FATAL;
        else if (status == fmi2Error && inst->state != STATE_FATAL)
            inst->state = STATE_ERROR;
    }
    return status;
}

int fmi2_check_state(Fmi2Instance *inst, unsigned allowed, const char *function)
{
    if (inst == NULL)
        return 0;
    if (!((unsigned)inst->state & allowed)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: illegal call in state %s", function,
                    fmi2_state_name(inst->state));
        fmi2_finish(inst, fmi2Error);
        return 0;
    }
    return 1;
}

/* ---- variables ---------------------------------------------------------- */

const char *fmi2_variable_name(const Fmi2Instance *inst, fmi2ValueReference vr,
                               char *buf, size_t size)
{
    const ModelInfo *mi = &model_info;
    (void)inst;
    if (vr < mi->n_parameters)
        return mi->parameter_names[vr];
    vr -= (fmi2ValueReference)mi->n_parameters;
    if (vr < mi->n_states)
        return mi->state_names[vr];
    vr -= (fmi2ValueReference)mi->n_states;
    if (vr < mi->n_states) {
        snprintf(buf, size, "der(%s)", mi->state_names[vr]);
        return buf;
    }
    vr -= (fmi2ValueReference)mi->n_states;
    if (vr < mi->n_outputs)
        return mi->output_names[vr];
    vr -= (fmi2ValueReference)mi->n_outputs;
    if (vr < CS_N_VARIABLES && fmi2_cs_available()) {
#define CS_NAME_(id, name, type) name,
        static const char *const names[CS_N_VARIABLES] = {
            FMI2_CS_VARIABLES(CS_NAME_)};
#undef CS_NAME_
        return names[vr];
    }
    return NULL;
}

void fmi2_log_unknown_vr(Fmi2Instance *inst, const char *function,
                         fmi2ValueReference vr)
{
    if (vr >= inst->n_reals && vr < inst->n_reals + CS_N_VARIABLES &&
        fmi2_cs_available()) {
        char buf[8];
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: value reference %u is %s, which is not a Real "
                    "variable", function, (unsigned)vr,
                    fmi2_variable_name(inst, vr, buf, sizeof buf));
        return;
    }
    if (inst->n_reals == 0)
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: unknown value reference %u: this FMU has no Real "
                    "variables", function, (unsigned)vr);
    else
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: unknown value reference %u: the valid value "
                    "references are 0..%lu", function, (unsigned)vr,
                    (unsigned long)(inst->n_reals - 1));
}

int fmi2_null_argument(Fmi2Instance *inst, const char *function,
                       const char *argument, const void *pointer)
{
    if (pointer != NULL)
        return 0;
    log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                "%s: argument %s must not be NULL", function, argument);
    return 1;
}

/* ---- the stop time ---------------------------------------------------------
 * FMI 2.0 (fmi2SetupExperiment): with a defined stop time, computing past it
 * is an error.  Communication points are computed as start + n h, so a step
 * may end a little past it by rounding. */
double fmi2_stop_time_slack(double stop_time, double step)
{
    return 1e-9 * fmax(1.0, fmax(fabs(stop_time), fabs(step)));
}

/* ---- model evaluation with caching ---------------------------------------*/

void fmi2_invalidate_results(Fmi2Instance *inst)
{
    inst->derivatives_valid = 0;
    inst->outputs_valid = 0;
}

static void invalidate_parameters(Fmi2Instance *inst)
{
    inst->initial_state_valid = 0;
    fmi2_invalidate_results(inst);
}

fmi2Status fmi2_ensure_initial_state(Fmi2Instance *inst, const char *function)
{
    const ModelInfo *mi = &model_info;
    double *x = inst->r + inst->vr_states;
    size_t i;

    if (inst->initial_state_valid)
        return fmi2OK;

    /* The model logs each bad parameter itself, naming it. */
    if (mi->check_parameters(&inst->ctx) != MODEL_OK) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: invalid parameter values (see the messages above)",
                    function);
        return fmi2Error;
    }
    if (mi->initial_state(&inst->ctx, inst->time, x) != MODEL_OK) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: the initial state could not be computed at t=%.17g",
                    function, inst->time);
        return fmi2Error;
    }
    for (i = 0; i < mi->n_states; ++i) {
        if (!isfinite(x[i])) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "%s: the initial value of %s is not finite (%g) at "
                        "t=%.17g", function, mi->state_names[i], x[i],
                        inst->time);
            return fmi2Error;
        }
    }
    inst->initial_state_valid = 1;
    fmi2_invalidate_results(inst); /* they belonged to the old x */
    return fmi2OK;
}

fmi2Status fmi2_ensure_results(Fmi2Instance *inst, int with_outputs,
                               const char *function)
{
    const ModelInfo *mi = &model_info;
    double *x = inst->r + inst->vr_states;
    double *dx = inst->r + inst->vr_derivatives;
    double *y = inst->r + inst->vr_outputs;
    size_t i;

    if (inst->state == STATE_INITIALIZATION_MODE) {
        fmi2Status s = fmi2_ensure_initial_state(inst, function);
        if (s > fmi2Warning)
            return s;
    }
    if (inst->derivatives_valid && (!with_outputs || inst->outputs_valid))
        return fmi2OK;

    fmi2_invalidate_results(inst);
    if (mi->evaluate(&inst->ctx, inst->time, x, dx, with_outputs ? y : NULL) !=
        MODEL_OK) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: the model equations could not be evaluated at "
                    "t=%.17g", function, inst->time);
        return fmi2Error;
    }
    /* An integrator fed with NaN/Inf fails far from the cause; name the
     * first bad variable here instead. */
    for (i = 0; i < mi->n_states; ++i) {
        if (!isfinite(dx[i])) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "%s: der(%s) is not finite (%g) at t=%.17g", function,
                        mi->state_names[i], dx[i], inst->time);
            return fmi2Error;
        }
    }
    if (with_outputs) {
        for (i = 0; i < mi->n_outputs; ++i) {
            if (!isfinite(y[i])) {
                log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                            "%s: %s is not finite (%g) at t=%.17g", function,
                            mi->output_names[i], y[i], inst->time);
                return fmi2Error;
            }
        }
        inst->outputs_valid = 1;
    }
    inst->derivatives_valid = 1;
    return fmi2OK;
}

/* ---- creation, destruction ---------------------------------------------- */

static void set_start_values(Fmi2Instance *inst)
{
    const ModelInfo *mi = &model_info;
    size_t i;
    for (i = 0; i < inst->n_saved_reals; ++i)
        inst->r[i] = 0.0;
    for (i = 0; i < mi->n_parameters; ++i)
        inst->r[i] = mi->parameter_start[i];
    inst->tolerance_defined = fmi2False;
    inst->tolerance = 0.0;
    inst->start_time = 0.0;
    inst->stop_time_defined = fmi2False;
    inst->stop_time = 0.0;
    inst->time = 0.0;
    fmi2_cs_set_defaults(inst);
    invalidate_parameters(inst);
}

static void free_instance(Fmi2Instance *inst)
{
    fmi2CallbackFreeMemory free_memory = inst->functions.freeMemory;
    if (inst->instance_name != NULL)
        free_memory(inst->instance_name);
    if (inst->r != NULL)
        free_memory(inst->r);
    if (inst->work != NULL)
        free_memory(inst->work);
    if (inst->iwork != NULL)
        free_memory(inst->iwork);
    if (inst->dd_work != NULL)
        free_memory(inst->dd_work);
    fmi2_cs_free(inst);
    free_memory(inst);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                              fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    const ModelInfo *mi = &model_info;
    Fmi2Instance *inst;
    size_t i, name_length;

    (void)fmuResourceLocation; /* the generated models need no resources */
    (void)visible;

    if (functions == NULL)
        return NULL; /* not even a logger to say why */
    if (functions->allocateMemory == NULL || functions->freeMemory == NULL) {
        log_without_instance(functions, instanceName,
                             "fmi2Instantiate: the callbacks allocateMemory "
                             "and freeMemory must not be NULL");
        return NULL;
    }
    if (instanceName == NULL) {
        log_without_instance(functions, instanceName,
                             "fmi2Instantiate: instanceName must not be NULL");
        return NULL;
    }
    if (fmuType != fmi2ModelExchange &&
        !(fmuType == fmi2CoSimulation && fmi2_cs_available())) {
        log_without_instance(functions, instanceName,
                             "fmi2Instantiate: fmuType %d is not supported: "
                             "this FMU supports only %s", (int)fmuType,
                             fmi2_cs_available()
                                 ? "fmi2ModelExchange (0) and fmi2CoSimulation (1)"
                                 : "fmi2ModelExchange (0)");
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, mi->guid) != 0) {
        log_without_instance(functions, instanceName,
                             "fmi2Instantiate: GUID mismatch: the importer "
                             "passed \"%s\" but this binary of %s has \"%s\" "
                             "(modelDescription.xml and binary do not belong "
                             "together)",
                             fmuGUID != NULL ? fmuGUID : "(NULL)",
                             mi->model_identifier, mi->guid);
        return NULL;
    }

    inst = (Fmi2Instance *)functions->allocateMemory(1, sizeof *inst);
    if (inst == NULL) {
        log_without_instance(functions, instanceName,
                             "fmi2Instantiate: out of memory");
        return NULL;
    }
    /* allocateMemory is calloc-like, but do not rely on it for pointers. */
    memset(inst, 0, sizeof *inst);
    inst->functions = *functions;
    inst->type = fmuType;

    inst->vr_states = mi->n_parameters;
    inst->vr_derivatives = inst->vr_states + mi->n_states;
    inst->vr_outputs = inst->vr_derivatives + mi->n_states;
    inst->n_reals = inst->vr_outputs + mi->n_outputs;
    /* Co-Simulation keeps its integrator's own state after the reals (see
     * cs_state in fmi2_instance.h): part of every FMU state. */
    inst->n_saved_reals = inst->n_reals;
    if (fmuType == fmi2CoSimulation)
        inst->n_saved_reals += FMI2_CS_STATE_SIZE(mi->n_states);
    inst->n_saved_reals += mi->n_memory;

    /* Everything the instance will ever need is allocated here, once. */
    name_length = strlen(instanceName);
    inst->instance_name = (char *)functions->allocateMemory(name_length + 1, 1);
    if (inst->n_saved_reals > 0)
        inst->r = (double *)functions->allocateMemory(inst->n_saved_reals,
                                                      sizeof(double));
    inst->cs_state = inst->r != NULL ? inst->r + inst->n_reals : NULL;
    if (mi->n_work > 0)
        inst->work = (double *)functions->allocateMemory(mi->n_work,
                                                         sizeof(double));
    if (mi->n_iwork > 0)
        inst->iwork = (int *)functions->allocateMemory(mi->n_iwork,
                                                       sizeof(int));
    if (mi->directional_derivative != NULL)
        inst->dd_work = (double *)functions->allocateMemory(
            2 * mi->n_states + mi->n_outputs + 1, sizeof(double));
    if (inst->instance_name == NULL || (inst->n_reals > 0 && inst->r == NULL) ||
        (mi->n_work > 0 && inst->work == NULL) ||
        (mi->n_iwork > 0 && inst->iwork == NULL) ||
        (mi->directional_derivative != NULL && inst->dd_work == NULL) ||
        (fmuType == fmi2CoSimulation && !fmi2_cs_allocate(inst))) {
        log_without_instance(functions, instanceName,
                             "fmi2Instantiate: out of memory");
        free_instance(inst);
        return NULL;
    }
    memcpy(inst->instance_name, instanceName, name_length + 1);

    inst->ctx.p = inst->r;
    inst->ctx.work = inst->work;
    inst->ctx.iwork = inst->iwork;
    inst->ctx.instance = inst;
    inst->ctx.log_error = model_log_error;
    inst->ctx.memory = mi->n_memory > 0
                           ? inst->r + inst->n_saved_reals - mi->n_memory
                           : NULL;

    for (i = 0; i < LOG_N_CATEGORIES; ++i)
        inst->log_enabled[i] = loggingOn ? 1 : 0;

    set_start_values(inst);
    inst->state = STATE_INSTANTIATED;
    log_call(inst, "fmi2Instantiate(%s, GUID %s)", instanceName, fmuGUID);
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    /* Allowed in every state: refusing would only leak the instance. */
    Fmi2Instance *inst = INSTANCE(c);
    if (inst == NULL)
        return;
    log_call(inst, "fmi2FreeInstance");
    free_instance(inst);
}

/* ---- inquiry and logging ------------------------------------------------ */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                               size_t nCategories,
                               const fmi2String categories[])
{
    fmi2Status status = fmi2OK;
    size_t i, j;
    BEGIN(c, fmi2SetDebugLogging)

    if (nCategories == 0) {
        for (j = 0; j < LOG_N_CATEGORIES; ++j)
            inst->log_enabled[j] = loggingOn ? 1 : 0;
    } else {
        if (fmi2_null_argument(inst, "fmi2SetDebugLogging", "categories[]",
                               categories))
            return fmi2_finish(inst, fmi2Error);
        for (i = 0; i < nCategories; ++i) {
            int found = 0;
            for (j = 0; j < LOG_N_CATEGORIES; ++j) {
                if (categories[i] != NULL &&
                    strcmp(categories[i], fmi2_log_category_names[j]) == 0) {
                    inst->log_enabled[j] = loggingOn ? 1 : 0;
                    found = 1;
                }
            }
            if (!found) {
                char known[256] = "";
                for (j = 0; j < LOG_N_CATEGORIES; ++j) {
                    if (j > 0)
                        strncat(known, ", ", sizeof known - strlen(known) - 1);
                    strncat(known, fmi2_log_category_names[j],
                            sizeof known - strlen(known) - 1);
                }
                log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                            "fmi2SetDebugLogging: unknown log category \"%s\" "
                            "(this FMU has: %s)",
                            categories[i] != NULL ? categories[i] : "(NULL)",
                            known);
                status = fmi2_worst(status, fmi2Error);
            }
        }
    }
    log_call(inst, "fmi2SetDebugLogging(loggingOn=%d, nCategories=%lu)",
             (int)loggingOn, (unsigned long)nCategories);
    return fmi2_finish(inst, status);
}

/* ---- initialization, termination, reset --------------------------------- */

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    BEGIN(c, fmi2SetupExperiment)
    log_call(inst, "fmi2SetupExperiment(toleranceDefined=%d, tolerance=%g, "
             "startTime=%.17g, stopTimeDefined=%d, stopTime=%.17g)",
             (int)toleranceDefined, tolerance, startTime, (int)stopTimeDefined,
             stopTime);

    if (!isfinite(startTime)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2SetupExperiment: startTime = %g is not finite",
                    startTime);
        return fmi2_finish(inst, fmi2Error);
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2SetupExperiment: stopTime = %g must be finite and "
                    "not before startTime = %g", stopTime, startTime);
        return fmi2_finish(inst, fmi2Error);
    }
    if (toleranceDefined && !(isfinite(tolerance) && tolerance > 0.0)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2SetupExperiment: tolerance = %g must be positive and "
                    "finite", tolerance);
        return fmi2_finish(inst, fmi2Error);
    }
    inst->tolerance_defined = toleranceDefined ? fmi2True : fmi2False;
    /* undefined values are meaningless: kept as 0, so that an FMU state
     * holds only finite numbers */
    inst->tolerance = toleranceDefined ? tolerance : 0.0;
    inst->start_time = startTime;
    inst->stop_time_defined = stopTimeDefined ? fmi2True : fmi2False;
    inst->stop_time = stopTimeDefined ? stopTime : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    BEGIN(c, fmi2EnterInitializationMode)
    log_call(inst, "fmi2EnterInitializationMode");
    inst->time = inst->start_time;
    inst->state = STATE_INITIALIZATION_MODE;
    invalidate_parameters(inst); /* the initial state depends on t0 */
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    fmi2Status status;
    BEGIN(c, fmi2ExitInitializationMode)
    log_call(inst, "fmi2ExitInitializationMode");

    status = fmi2_ensure_initial_state(inst, "fmi2ExitInitializationMode");
    if (status > fmi2Warning)
        return fmi2_finish(inst, status);
    if (inst->type == fmi2CoSimulation) {
        fmi2Status cs = fmi2_cs_start(inst, "fmi2ExitInitializationMode");
        if (cs > fmi2Warning)
            return fmi2_finish(inst, cs);
        status = fmi2_worst(status, cs);
    }
    inst->state = inst->type == fmi2CoSimulation ? STATE_STEP_COMPLETE
                                                 : STATE_EVENT_MODE;
    return status;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    BEGIN(c, fmi2Terminate)
    log_call(inst, "fmi2Terminate");
    if (inst->state != STATE_ERROR) /* an error stays visible until reset */
        inst->state = STATE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    BEGIN(c, fmi2Reset)
    log_call(inst, "fmi2Reset");
    /* As if freshly instantiated; the logging settings are kept. */
    set_start_values(inst);
    inst->state = STATE_INSTANTIATED;
    return fmi2OK;
}

/* ---- getting and setting values ----------------------------------------- */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[],
                       size_t nvr, fmi2Real value[])
{
    fmi2Status status = fmi2OK;
    int need_states = 0, need_derivatives = 0, need_outputs = 0, runtime, model = 1;
    fmi2ValueReference largest = 0;
    size_t i;
    BEGIN(c, fmi2GetReal)
    log_call(inst, "fmi2GetReal(nvr=%lu)", (unsigned long)nvr);

    if (nvr == 0)
        return fmi2OK;
    if (fmi2_null_argument(inst, "fmi2GetReal", "vr[]", vr) ||
        fmi2_null_argument(inst, "fmi2GetReal", "value[]", value))
        return fmi2_finish(inst, fmi2Error);

    /* What must be up to date follows from the largest of the model's value
     * references, as r holds parameters < states < derivatives < outputs:
     * one pass (this call runs at every communication point) */
    for (i = 0; i < nvr; ++i)
        largest = vr[i] > largest ? vr[i] : largest;
    runtime = largest >= inst->n_reals;
    if (runtime) { /* the model's own among them decide, if any */
        largest = 0;
        model = 0;
        for (i = 0; i < nvr; ++i) {
            if (vr[i] >= inst->n_reals) {
                /* a runtime variable, or unknown (the Co-Simulation layer logs) */
                fmi2Real dummy;
                if (fmi2_cs_get_real(inst, vr[i], &dummy, "fmi2GetReal") == fmi2OK)
                    continue;
                return fmi2_finish(inst, fmi2Error);
            }
            model = 1;
            largest = vr[i] > largest ? vr[i] : largest;
        }
    }
    if (model && largest >= inst->vr_outputs)
        need_outputs = 1;
    else if (model && largest >= inst->vr_derivatives)
        need_derivatives = 1;
    else if (model && largest >= inst->vr_states)
        need_states = 1;

    /* In Error the values are for debugging only: do not evaluate again. */
    if (inst->state != STATE_ERROR) {
        if (need_outputs || need_derivatives)
            status = fmi2_ensure_results(inst, need_outputs, "fmi2GetReal");
        else if (need_states && inst->state == STATE_INITIALIZATION_MODE)
            status = fmi2_ensure_initial_state(inst, "fmi2GetReal");
        if (status > fmi2Warning)
            return fmi2_finish(inst, status);
    }
    if (!runtime) {
        for (i = 0; i < nvr; ++i)
            value[i] = inst->r[vr[i]];
        return status;
    }
    for (i = 0; i < nvr; ++i) {
        if (vr[i] >= inst->n_reals) {
            fmi2_cs_get_real(inst, vr[i], &value[i], "fmi2GetReal");
            continue;
        }
        value[i] = inst->r[vr[i]];
    }
    return status;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[],
                       size_t nvr, const fmi2Real value[])
{
    const ModelInfo *mi = &model_info;
    char name_buf[256];
    int bad = 0, model_changed = 0;
    size_t i;
    BEGIN(c, fmi2SetReal)
    log_call(inst, "fmi2SetReal(nvr=%lu)", (unsigned long)nvr);

    if (nvr == 0)
        return fmi2OK;
    if (fmi2_null_argument(inst, "fmi2SetReal", "vr[]", vr) ||
        fmi2_null_argument(inst, "fmi2SetReal", "value[]", value))
        return fmi2_finish(inst, fmi2Error);

    /* Check everything first, so that a rejected call changes nothing. */
    for (i = 0; i < nvr; ++i) {
        const char *name =
            fmi2_variable_name(inst, vr[i], name_buf, sizeof name_buf);
        if (vr[i] >= inst->n_reals) {
            /* a runtime variable, or unknown (the Co-Simulation layer logs) */
            if (fmi2_cs_set_real(inst, vr[i], value[i], 0, "fmi2SetReal") !=
                fmi2OK)
                bad = 1;
            continue;
        }
        if (name == NULL) {
            fmi2_log_unknown_vr(inst, "fmi2SetReal", vr[i]);
            bad = 1;
        } else if (vr[i] >= mi->n_parameters) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "fmi2SetReal: %s (value reference %u) is not "
                        "settable: it is calculated", name, (unsigned)vr[i]);
            bad = 1;
        } else if (!(inst->state &
                     (STATE_INSTANTIATED | STATE_INITIALIZATION_MODE))) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "fmi2SetReal: parameter %s cannot be set in state %s: "
                        "it is fixed (variability=\"fixed\"); set it before "
                        "fmi2ExitInitializationMode or after fmi2Reset",
                        name, fmi2_state_name(inst->state));
            bad = 1;
        } else if (!isfinite(value[i])) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "fmi2SetReal: parameter %s = %g is not finite", name,
                        value[i]);
            bad = 1;
        }
    }
    if (bad)
        return fmi2_finish(inst, fmi2Error);

    for (i = 0; i < nvr; ++i) {
        log_call(inst, "fmi2SetReal: %s = %.17g",
                 fmi2_variable_name(inst, vr[i], name_buf, sizeof name_buf),
                 value[i]);
        if (vr[i] >= inst->n_reals) {
            fmi2_cs_set_real(inst, vr[i], value[i], 1, "fmi2SetReal");
            continue; /* solver settings: the model results stay valid */
        }
        inst->r[vr[i]] = value[i];
        model_changed = 1;
    }
    if (model_changed)
        invalidate_parameters(inst);
    return fmi2OK;
}

/* Integer, Boolean and String: this FMU has none. */
static fmi2Status no_variables(Fmi2Instance *inst, const char *function,
                               const char *type, const fmi2ValueReference vr[],
                               size_t nvr)
{
    if (nvr == 0)
        return fmi2OK;
    if (vr == NULL)
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: this FMU has no %s variables", function, type);
    else
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: unknown value reference %u: this FMU has no %s "
                    "variables", function, (unsigned)vr[0], type);
    return fmi2_finish(inst, fmi2Error);
}

/* The Co-Simulation runtime variables are the only non-Real ones; without
 * the Co-Simulation layer this FMU has none.  Setters check every value
 * first, so that a rejected call changes nothing. */
#define RUNTIME_GET(type, Type)                                                \
    size_t i;                                                                  \
    BEGIN(c, fmi2Get##Type)                                                    \
    if (!fmi2_cs_available())                                                  \
        return no_variables(inst, "fmi2Get" #Type, #Type, vr, nvr);            \
    log_call(inst, "fmi2Get" #Type "(nvr=%lu)", (unsigned long)nvr);          \
    if (nvr == 0)                                                              \
        return fmi2OK;                                                         \
    if (fmi2_null_argument(inst, "fmi2Get" #Type, "vr[]", vr) ||              \
        fmi2_null_argument(inst, "fmi2Get" #Type, "value[]", value))          \
        return fmi2_finish(inst, fmi2Error);                                   \
    for (i = 0; i < nvr; ++i)                                                  \
        if (fmi2_cs_get_##type(inst, vr[i], &value[i], "fmi2Get" #Type) !=    \
            fmi2OK)                                                            \
            return fmi2_finish(inst, fmi2Error);                               \
    return fmi2OK;

#define RUNTIME_SET(type, Type)                                                \
    size_t i;                                                                  \
    int pass;                                                                  \
    BEGIN(c, fmi2Set##Type)                                                    \
    if (!fmi2_cs_available())                                                  \
        return no_variables(inst, "fmi2Set" #Type, #Type, vr, nvr);            \
    log_call(inst, "fmi2Set" #Type "(nvr=%lu)", (unsigned long)nvr);          \
    if (nvr == 0)                                                              \
        return fmi2OK;                                                         \
    if (fmi2_null_argument(inst, "fmi2Set" #Type, "vr[]", vr) ||              \
        fmi2_null_argument(inst, "fmi2Set" #Type, "value[]", value))          \
        return fmi2_finish(inst, fmi2Error);                                   \
    for (pass = 0; pass < 2; ++pass)                                           \
        for (i = 0; i < nvr; ++i)                                              \
            if (fmi2_cs_set_##type(inst, vr[i], value[i], pass,               \
                                   "fmi2Set" #Type) != fmi2OK)                 \
                return fmi2_finish(inst, fmi2Error);                           \
    return fmi2OK;

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, fmi2Integer value[])
{
    RUNTIME_GET(integer, Integer)
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, fmi2Boolean value[])
{
    RUNTIME_GET(boolean, Boolean)
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, const fmi2Integer value[])
{
    RUNTIME_SET(integer, Integer)
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, const fmi2Boolean value[])
{
    RUNTIME_SET(boolean, Boolean)
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[],
                         size_t nvr, fmi2String value[])
{
    BEGIN(c, fmi2GetString)
    (void)value;
    return no_variables(inst, "fmi2GetString", "String", vr, nvr);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[],
                         size_t nvr, const fmi2String value[])
{
    BEGIN(c, fmi2SetString)
    (void)value;
    return no_variables(inst, "fmi2SetString", "String", vr, nvr);
}

/* ---- partial derivatives ------------------------------------------------ */

/* Knowns are continuous states (FMI 2.0 Model Exchange: states and inputs;
 * this FMU has no inputs).  Unknowns are derivatives, outputs, or states
 * (whose rows are the identity).  One call of the generated, exact
 * forward-mode directional derivative per request: the seeds of all knowns
 * are assembled into one direction v (a known listed twice adds up), and
 * every unknown is read off (df/dx) v or (dh/dx) v. */
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c,
                                        const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    static const char *const fn = "fmi2GetDirectionalDerivative";
    const ModelInfo *mi = &model_info;
    char name_buf[256];
    double *v, *dv, *dy;
    int need_outputs = 0;
    size_t i;
    BEGIN(c, fmi2GetDirectionalDerivative)
    log_call(inst, "fmi2GetDirectionalDerivative(nUnknown=%lu, nKnown=%lu)",
             (unsigned long)nUnknown, (unsigned long)nKnown);

    if (mi->directional_derivative == NULL || inst->dd_work == NULL) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: directional derivatives are not provided by this "
                    "FMU", fn);
        return fmi2_finish(inst, fmi2Error);
    }
    if (nUnknown == 0)
        return fmi2OK;
    if (fmi2_null_argument(inst, fn, "vUnknown_ref[]", vUnknown_ref) ||
        fmi2_null_argument(inst, fn, "dvUnknown[]", dvUnknown) ||
        (nKnown > 0 && (fmi2_null_argument(inst, fn, "vKnown_ref[]", vKnown_ref) ||
                        fmi2_null_argument(inst, fn, "dvKnown[]", dvKnown))))
        return fmi2_finish(inst, fmi2Error);

    v = inst->dd_work;
    dv = v + mi->n_states;
    dy = dv + mi->n_states;
    for (i = 0; i < mi->n_states; ++i)
        v[i] = 0.0;
    for (i = 0; i < nKnown; ++i) {
        fmi2ValueReference vr = vKnown_ref[i];
        if (vr < inst->vr_states || vr >= inst->vr_derivatives) {
            const char *name = fmi2_variable_name(inst, vr, name_buf,
                                                  sizeof name_buf);
            if (name == NULL)
                fmi2_log_unknown_vr(inst, fn, vr);
            else
                log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                            "%s: known %s (value reference %u) is not a "
                            "continuous state: the knowns must be states "
                            "(this FMU has no inputs)", fn, name,
                            (unsigned)vr);
            return fmi2_finish(inst, fmi2Error);
        }
        if (!isfinite(dvKnown[i])) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "%s: the seed of %s is not finite (%g)", fn,
                        mi->state_names[vr - inst->vr_states], dvKnown[i]);
            return fmi2_finish(inst, fmi2Error);
        }
        v[vr - inst->vr_states] += dvKnown[i];
    }
    for (i = 0; i < nUnknown; ++i) {
        fmi2ValueReference vr = vUnknown_ref[i];
        if (vr >= inst->vr_outputs && vr < inst->n_reals) {
            need_outputs = 1;
        } else if (vr < inst->vr_states || vr >= inst->n_reals) {
            const char *name = fmi2_variable_name(inst, vr, name_buf,
                                                  sizeof name_buf);
            if (name == NULL)
                fmi2_log_unknown_vr(inst, fn, vr);
            else
                log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                            "%s: unknown %s (value reference %u) is not a "
                            "state derivative, an output or a state", fn,
                            name, (unsigned)vr);
            return fmi2_finish(inst, fmi2Error);
        }
    }

    if (inst->state == STATE_INITIALIZATION_MODE) {
        fmi2Status status = fmi2_ensure_initial_state(inst, fn);
        if (status > fmi2Warning)
            return fmi2_finish(inst, status);
    }
    if (mi->directional_derivative(&inst->ctx, inst->time,
                                   inst->r + inst->vr_states, v, dv,
                                   need_outputs ? dy : NULL) != MODEL_OK) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: the directional derivative could not be evaluated "
                    "at t=%.17g (see the message above)", fn, inst->time);
        return fmi2_finish(inst, fmi2Error);
    }

    for (i = 0; i < nUnknown; ++i) {
        fmi2ValueReference vr = vUnknown_ref[i];
        double d;
        if (vr >= inst->vr_outputs)
            d = dy[vr - inst->vr_outputs];
        else if (vr >= inst->vr_derivatives)
            d = dv[vr - inst->vr_derivatives];
        else
            d = v[vr - inst->vr_states];
        if (!isfinite(d)) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "%s: the directional derivative of %s is not finite "
                        "(%g) at t=%.17g%s", fn,
                        fmi2_variable_name(inst, vr, name_buf, sizeof name_buf),
                        d, inst->time,
                        vr >= inst->vr_outputs
                            ? ": this output is not differentiable here"
                            : "");
            return fmi2_finish(inst, fmi2Error);
        }
        dvUnknown[i] = d;
    }
    return fmi2OK;
}
