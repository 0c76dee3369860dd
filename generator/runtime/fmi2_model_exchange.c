/*
 * fmi2_model_exchange.c -- the hand-written FMI 2.0 Model Exchange layer
 * shared by every generated model.  The model itself is reached only
 * through `model_info` (model_interface.h).
 *
 * All variables are Reals addressed by value reference; the instance keeps
 * them in one array r (parameters, states, derivatives, outputs).  There is
 * no global mutable state: two instances in one process are independent.
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "fmi2_instance.h"

/* ---- log categories ----------------------------------------------------- */

#define CATEGORY_NAME_(id, name, description) name,
#define CATEGORY_DESCRIPTION_(id, name, description) description,
const char *const fmi2_log_category_names[LOG_N_CATEGORIES] = {
    FMI2_LOG_CATEGORIES(CATEGORY_NAME_)};
const char *const fmi2_log_category_descriptions[LOG_N_CATEGORIES] = {
    FMI2_LOG_CATEGORIES(CATEGORY_DESCRIPTION_)};
#undef CATEGORY_NAME_
#undef CATEGORY_DESCRIPTION_

/* ---- allowed states per function (FMI 2.0 standard, section 3.2.3 for ME,
 * 4.2.4 for CS).  Where the standard's table and its state-machine figure
 * disagree, both are allowed: fmi2GetDerivatives in InitializationMode
 * (table) and fmi2GetNominalsOfContinuousStates in InitializationMode
 * (figure).  Fatal allows nothing. ---------------------------------------- */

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
#define MASK_FMUSTATE (ALL_LIVE_STATES & ~STATE_STEP_IN_PROGRESS)
#define MASK_fmi2GetFMUstate MASK_FMUSTATE
#define MASK_fmi2SetFMUstate MASK_FMUSTATE
#define MASK_fmi2FreeFMUstate MASK_FMUSTATE
#define MASK_fmi2SerializedFMUstateSize MASK_FMUSTATE
#define MASK_fmi2SerializeFMUstate MASK_FMUSTATE
#define MASK_fmi2DeSerializeFMUstate MASK_FMUSTATE
#define MASK_fmi2GetDirectionalDerivative READABLE_STATES
#define MASK_fmi2EnterEventMode (STATE_EVENT_MODE | STATE_CONTINUOUS_TIME_MODE)
#define MASK_fmi2NewDiscreteStates STATE_EVENT_MODE
#define MASK_fmi2EnterContinuousTimeMode STATE_EVENT_MODE
#define MASK_fmi2CompletedIntegratorStep STATE_CONTINUOUS_TIME_MODE
#define MASK_fmi2SetTime (STATE_EVENT_MODE | STATE_CONTINUOUS_TIME_MODE)
#define MASK_fmi2SetContinuousStates STATE_CONTINUOUS_TIME_MODE
#define MASK_ME_READABLE                                                       \
    (STATE_INITIALIZATION_MODE | STATE_EVENT_MODE |                            \
     STATE_CONTINUOUS_TIME_MODE | STATE_TERMINATED | STATE_ERROR)
#define MASK_fmi2GetEventIndicators MASK_ME_READABLE
#define MASK_fmi2GetContinuousStates MASK_ME_READABLE
#define MASK_fmi2GetDerivatives MASK_ME_READABLE
#define MASK_fmi2GetNominalsOfContinuousStates                                 \
    (STATE_INSTANTIATED | MASK_ME_READABLE)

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
#ifdef FMI2_RUNTIME_CO_SIMULATION
    vr -= (fmi2ValueReference)mi->n_outputs;
    if (vr < CS_N_VARIABLES) {
#define CS_NAME_(id, name, type) name,
        static const char *const names[CS_N_VARIABLES] = {
            FMI2_CS_VARIABLES(CS_NAME_)};
#undef CS_NAME_
        return names[vr];
    }
#endif
    return NULL;
}

static void log_unknown_vr(Fmi2Instance *inst, const char *function,
                           fmi2ValueReference vr)
{
#ifdef FMI2_RUNTIME_CO_SIMULATION
    if (vr >= inst->n_reals && vr < inst->n_reals + CS_N_VARIABLES) {
        char buf[8];
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: value reference %u is %s, which is not a Real "
                    "variable", function, (unsigned)vr,
                    fmi2_variable_name(inst, vr, buf, sizeof buf));
        return;
    }
#endif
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

static int null_argument(Fmi2Instance *inst, const char *function,
                         const char *argument, const void *pointer)
{
    if (pointer != NULL)
        return 0;
    log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                "%s: argument %s must not be NULL", function, argument);
    return 1;
}

static int wrong_state_count(Fmi2Instance *inst, const char *function,
                             const char *argument, size_t given)
{
    if (given == model_info.n_states)
        return 0;
    log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                "%s: %s = %lu, but this FMU has %lu continuous states",
                function, argument, (unsigned long)given,
                (unsigned long)model_info.n_states);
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

/* In Model Exchange the importer's integrator may evaluate the model past the
 * stop time inside a step that it then interpolates back to the stop time
 * (fmpy's CVode does, by up to one step: at most 1/50 of the run with fmpy's
 * maximum step).  fmi2SetTime allows this fraction of the run beyond the stop
 * time; a completed integrator step past the stop time is an error. */
#define FMI2_ME_STOP_TIME_OVERSHOOT 0.05

static double me_time_limit(const Fmi2Instance *inst)
{
    return inst->stop_time +
           FMI2_ME_STOP_TIME_OVERSHOOT * fmax(0.0, inst->stop_time - inst->start_time) +
           fmi2_stop_time_slack(inst->stop_time, 0.0);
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
#ifdef FMI2_RUNTIME_CO_SIMULATION
    fmi2_cs_set_defaults(inst);
#endif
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
#ifdef FMI2_RUNTIME_CO_SIMULATION
    fmi2_cs_free(inst);
#endif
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
#ifdef FMI2_RUNTIME_CO_SIMULATION
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
#else
    if (fmuType != fmi2ModelExchange) {
#endif
        log_without_instance(functions, instanceName,
                             "fmi2Instantiate: fmuType %d is not supported: "
                             "this FMU supports only %s", (int)fmuType,
#ifdef FMI2_RUNTIME_CO_SIMULATION
                             "fmi2ModelExchange (0) and fmi2CoSimulation (1)"
#else
                             "fmi2ModelExchange (0)"
#endif
        );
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
#ifdef FMI2_RUNTIME_CO_SIMULATION
    if (fmuType == fmi2CoSimulation)
        inst->n_saved_reals += FMI2_CS_STATE_SIZE(mi->n_states);
#endif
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
        (mi->directional_derivative != NULL && inst->dd_work == NULL)
#ifdef FMI2_RUNTIME_CO_SIMULATION
        || (fmuType == fmi2CoSimulation && !fmi2_cs_allocate(inst))
#endif
    ) {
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
        if (null_argument(inst, "fmi2SetDebugLogging", "categories[]",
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
#ifdef FMI2_RUNTIME_CO_SIMULATION
    if (inst->type == fmi2CoSimulation) {
        fmi2Status cs = fmi2_cs_start(inst, "fmi2ExitInitializationMode");
        if (cs > fmi2Warning)
            return fmi2_finish(inst, cs);
        status = fmi2_worst(status, cs);
    }
    inst->state = inst->type == fmi2CoSimulation ? STATE_STEP_COMPLETE
                                                 : STATE_EVENT_MODE;
#else
    inst->state = STATE_EVENT_MODE;
#endif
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
    int need_states = 0, need_derivatives = 0, need_outputs = 0;
    size_t i;
    BEGIN(c, fmi2GetReal)
    log_call(inst, "fmi2GetReal(nvr=%lu)", (unsigned long)nvr);

    if (nvr == 0)
        return fmi2OK;
    if (null_argument(inst, "fmi2GetReal", "vr[]", vr) ||
        null_argument(inst, "fmi2GetReal", "value[]", value))
        return fmi2_finish(inst, fmi2Error);

    for (i = 0; i < nvr; ++i) {
        if (vr[i] >= inst->n_reals) {
#ifdef FMI2_RUNTIME_CO_SIMULATION
            fmi2Real dummy;
            if (fmi2_cs_get_real(inst, vr[i], &dummy, "fmi2GetReal") == fmi2OK)
                continue;
#else
            log_unknown_vr(inst, "fmi2GetReal", vr[i]);
#endif
            return fmi2_finish(inst, fmi2Error);
        }
        if (vr[i] >= inst->vr_outputs)
            need_outputs = 1;
        else if (vr[i] >= inst->vr_derivatives)
            need_derivatives = 1;
        else if (vr[i] >= inst->vr_states)
            need_states = 1;
    }

    /* In Error the values are for debugging only: do not evaluate again. */
    if (inst->state != STATE_ERROR) {
        if (need_outputs || need_derivatives)
            status = fmi2_ensure_results(inst, need_outputs, "fmi2GetReal");
        else if (need_states && inst->state == STATE_INITIALIZATION_MODE)
            status = fmi2_ensure_initial_state(inst, "fmi2GetReal");
        if (status > fmi2Warning)
            return fmi2_finish(inst, status);
    }
    for (i = 0; i < nvr; ++i) {
#ifdef FMI2_RUNTIME_CO_SIMULATION
        if (vr[i] >= inst->n_reals) {
            fmi2_cs_get_real(inst, vr[i], &value[i], "fmi2GetReal");
            continue;
        }
#endif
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
    if (null_argument(inst, "fmi2SetReal", "vr[]", vr) ||
        null_argument(inst, "fmi2SetReal", "value[]", value))
        return fmi2_finish(inst, fmi2Error);

    /* Check everything first, so that a rejected call changes nothing. */
    for (i = 0; i < nvr; ++i) {
        const char *name =
            fmi2_variable_name(inst, vr[i], name_buf, sizeof name_buf);
#ifdef FMI2_RUNTIME_CO_SIMULATION
        if (vr[i] >= inst->n_reals) {
            if (fmi2_cs_set_real(inst, vr[i], value[i], 0, "fmi2SetReal") !=
                fmi2OK)
                bad = 1;
            continue;
        }
#endif
        if (name == NULL) {
            log_unknown_vr(inst, "fmi2SetReal", vr[i]);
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
#ifdef FMI2_RUNTIME_CO_SIMULATION
        if (vr[i] >= inst->n_reals) {
            fmi2_cs_set_real(inst, vr[i], value[i], 1, "fmi2SetReal");
            continue; /* solver settings: the model results stay valid */
        }
#endif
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

#ifdef FMI2_RUNTIME_CO_SIMULATION
/* The Co-Simulation runtime variables are the only non-Real ones.  Setters
 * check every value first, so that a rejected call changes nothing. */
#define RUNTIME_GET(type, Type)                                                \
    size_t i;                                                                  \
    BEGIN(c, fmi2Get##Type)                                                    \
    log_call(inst, "fmi2Get" #Type "(nvr=%lu)", (unsigned long)nvr);          \
    if (nvr == 0)                                                              \
        return fmi2OK;                                                         \
    if (null_argument(inst, "fmi2Get" #Type, "vr[]", vr) ||                   \
        null_argument(inst, "fmi2Get" #Type, "value[]", value))               \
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
    log_call(inst, "fmi2Set" #Type "(nvr=%lu)", (unsigned long)nvr);          \
    if (nvr == 0)                                                              \
        return fmi2OK;                                                         \
    if (null_argument(inst, "fmi2Set" #Type, "vr[]", vr) ||                   \
        null_argument(inst, "fmi2Set" #Type, "value[]", value))               \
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

#else /* no Co-Simulation runtime: this FMU has only Reals */

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, fmi2Integer value[])
{
    BEGIN(c, fmi2GetInteger)
    (void)value;
    return no_variables(inst, "fmi2GetInteger", "Integer", vr, nvr);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, fmi2Boolean value[])
{
    BEGIN(c, fmi2GetBoolean)
    (void)value;
    return no_variables(inst, "fmi2GetBoolean", "Boolean", vr, nvr);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, const fmi2Integer value[])
{
    BEGIN(c, fmi2SetInteger)
    (void)value;
    return no_variables(inst, "fmi2SetInteger", "Integer", vr, nvr);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, const fmi2Boolean value[])
{
    BEGIN(c, fmi2SetBoolean)
    (void)value;
    return no_variables(inst, "fmi2SetBoolean", "Boolean", vr, nvr);
}

#endif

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

/* ---- FMU state ------------------------------------------------------------
 * In memory, a snapshot is a Snapshot header followed by the n_saved_reals
 * reals (the value-referenced reals, then a Co-Simulation instance's
 * integrator state).  Serialized, it is a versioned, self-checking byte blob (see
 * serialize_snapshot); the work arrays are scratch and not part of it. */

#define SNAPSHOT_MAGIC 0x53594d46u /* "SYMF" */

typedef struct Snapshot {
    unsigned magic;
    const ModelInfo *model; /* identity: which model's layout this is */
    size_t n_reals;
    InstanceState state;
    fmi2Boolean tolerance_defined, stop_time_defined;
    fmi2Real tolerance, start_time, stop_time, time;
    int initial_state_valid, derivatives_valid, outputs_valid;
    fmi2Type type;
    Fmi2CoSimulationData cs; /* solver settings and step-size history */
    double r[]; /* n_reals */
} Snapshot;

static int valid_snapshot(Fmi2Instance *inst, const char *function,
                          const Snapshot *s)
{
    if (s == NULL) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: FMUstate must not be NULL", function);
        return 0;
    }
    if (s->magic != SNAPSHOT_MAGIC || s->model != &model_info ||
        s->n_reals != inst->n_saved_reals) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: FMUstate was not created by fmi2GetFMUstate or "
                    "fmi2DeSerializeFMUstate of %s (or it was freed)",
                    function, model_info.model_identifier);
        return 0;
    }
    if (s->type != inst->type) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: FMUstate belongs to a %s instance, this is a %s "
                    "instance", function,
                    s->type == fmi2CoSimulation ? "Co-Simulation"
                                                : "Model Exchange",
                    inst->type == fmi2CoSimulation ? "Co-Simulation"
                                                   : "Model Exchange");
        return 0;
    }
    return 1;
}

static void take_snapshot(const Fmi2Instance *inst, Snapshot *s)
{
    s->magic = SNAPSHOT_MAGIC;
    s->model = &model_info;
    s->n_reals = inst->n_saved_reals;
    s->state = inst->state;
    s->tolerance_defined = inst->tolerance_defined;
    s->stop_time_defined = inst->stop_time_defined;
    s->tolerance = inst->tolerance;
    s->start_time = inst->start_time;
    s->stop_time = inst->stop_time;
    s->time = inst->time;
    s->initial_state_valid = inst->initial_state_valid;
    s->derivatives_valid = inst->derivatives_valid;
    s->outputs_valid = inst->outputs_valid;
    s->type = inst->type;
    s->cs = inst->cs;
    if (inst->n_saved_reals > 0)
        memcpy(s->r, inst->r, inst->n_saved_reals * sizeof(double));
}

static Snapshot *allocate_snapshot(Fmi2Instance *inst, const char *function)
{
    Snapshot *s = (Snapshot *)inst->functions.allocateMemory(
        1, sizeof(Snapshot) + inst->n_saved_reals * sizeof(double));
    if (s == NULL)
        log_message(inst, fmi2Error, LOG_STATUS_ERROR, "%s: out of memory",
                    function);
    return s;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Snapshot *s;
    BEGIN(c, fmi2GetFMUstate)
    log_call(inst, "fmi2GetFMUstate");
    if (null_argument(inst, "fmi2GetFMUstate", "FMUstate", FMUstate))
        return fmi2_finish(inst, fmi2Error);

    /* A non-NULL *FMUstate is an earlier snapshot the standard lets us
     * overwrite in place. */
    s = (Snapshot *)*FMUstate;
    if (s != NULL) {
        if (!valid_snapshot(inst, "fmi2GetFMUstate", s))
            return fmi2_finish(inst, fmi2Error);
    } else {
        s = allocate_snapshot(inst, "fmi2GetFMUstate");
        if (s == NULL)
            return fmi2_finish(inst, fmi2Error);
    }
    take_snapshot(inst, s);
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    const Snapshot *s = (const Snapshot *)FMUstate;
    BEGIN(c, fmi2SetFMUstate)
    log_call(inst, "fmi2SetFMUstate");
    if (!valid_snapshot(inst, "fmi2SetFMUstate", s))
        return fmi2_finish(inst, fmi2Error);

    inst->state = s->state;
    inst->tolerance_defined = s->tolerance_defined;
    inst->stop_time_defined = s->stop_time_defined;
    inst->tolerance = s->tolerance;
    inst->start_time = s->start_time;
    inst->stop_time = s->stop_time;
    inst->time = s->time;
    inst->initial_state_valid = s->initial_state_valid;
    inst->derivatives_valid = s->derivatives_valid;
    inst->outputs_valid = s->outputs_valid;
    inst->cs = s->cs;
    if (inst->n_saved_reals > 0)
        memcpy(inst->r, s->r, inst->n_saved_reals * sizeof(double));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Snapshot *s;
    BEGIN(c, fmi2FreeFMUstate)
    log_call(inst, "fmi2FreeFMUstate");
    if (FMUstate == NULL || *FMUstate == NULL)
        return fmi2OK;
    s = (Snapshot *)*FMUstate;
    if (!valid_snapshot(inst, "fmi2FreeFMUstate", s))
        return fmi2_finish(inst, fmi2Error);
    s->magic = 0; /* so that a second free or a later use is detected */
    inst->functions.freeMemory(s);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Serialized layout, version 5, native byte order (the blob is only read
 * back by the same binary):
 *   char     magic[8] = "SYMFMI2S"
 *   uint32   version = BLOB_VERSION
 *   uint32   L = strlen(GUID);   char guid[L]
 *   uint64   n_reals
 *   int32    state
 *   int32    flags (bit 0 tolerance_defined, 1 stop_time_defined,
 *                   2 initial_state_valid, 3 derivatives_valid,
 *                   4 outputs_valid, 5 Co-Simulation instance)
 *   double   tolerance, start_time, stop_time, time
 *   byte     cs[sizeof(Fmi2CoSimulationData)]  (the struct as in memory)
 *   double   r[n_reals]  (n_saved_reals: with the integrator state)
 *   uint64   FNV-1a hash of all preceding bytes
 */
#define BLOB_MAGIC "SYMFMI2S"
#define BLOB_VERSION 6u /* 6: DOP853 (its dense output: 8 vectors), stiffness counts, cs_failure */
#define BLOB_FIXED_SIZE                                                        \
    (8 + 4 + 4 + 8 + 4 + 4 + 4 * 8 + sizeof(Fmi2CoSimulationData) + 8)

static size_t blob_size(size_t guid_length, size_t n_reals)
{
    return BLOB_FIXED_SIZE + guid_length + n_reals * sizeof(double);
}

static uint64_t fnv1a(const unsigned char *p, size_t n)
{
    uint64_t h = 14695981039346656037u;
    size_t i;
    for (i = 0; i < n; ++i) {
        h ^= p[i];
        h *= 1099511628211u;
    }
    return h;
}

static unsigned char *put(unsigned char *p, const void *v, size_t n)
{
    memcpy(p, v, n);
    return p + n;
}

static const unsigned char *get(const unsigned char *p, void *v, size_t n)
{
    memcpy(v, p, n);
    return p + n;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate,
                                      size_t *size)
{
    BEGIN(c, fmi2SerializedFMUstateSize)
    log_call(inst, "fmi2SerializedFMUstateSize");
    if (!valid_snapshot(inst, "fmi2SerializedFMUstateSize",
                        (const Snapshot *)FMUstate) ||
        null_argument(inst, "fmi2SerializedFMUstateSize", "size", size))
        return fmi2_finish(inst, fmi2Error);
    *size = blob_size(strlen(model_info.guid), inst->n_saved_reals);
    return fmi2OK;
}


fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    const Snapshot *s = (const Snapshot *)FMUstate;
    size_t guid_length, needed;
    unsigned char *p;
    uint32_t u32;
    int32_t i32;
    uint64_t u64;
    BEGIN(c, fmi2SerializeFMUstate)
    log_call(inst, "fmi2SerializeFMUstate(size=%lu)", (unsigned long)size);
    if (!valid_snapshot(inst, "fmi2SerializeFMUstate", s) ||
        null_argument(inst, "fmi2SerializeFMUstate", "serializedState",
                      serializedState))
        return fmi2_finish(inst, fmi2Error);

    guid_length = strlen(model_info.guid);
    needed = blob_size(guid_length, s->n_reals);
    if (size < needed) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2SerializeFMUstate: size = %lu is too small: the "
                    "serialized state needs %lu bytes (see "
                    "fmi2SerializedFMUstateSize)", (unsigned long)size,
                    (unsigned long)needed);
        return fmi2_finish(inst, fmi2Error);
    }

    p = (unsigned char *)serializedState;
    p = put(p, BLOB_MAGIC, 8);
    u32 = BLOB_VERSION;
    p = put(p, &u32, 4);
    u32 = (uint32_t)guid_length;
    p = put(p, &u32, 4);
    p = put(p, model_info.guid, guid_length);
    u64 = (uint64_t)s->n_reals;
    p = put(p, &u64, 8);
    i32 = (int32_t)s->state;
    p = put(p, &i32, 4);
    i32 = (s->tolerance_defined ? 1 : 0) | (s->stop_time_defined ? 2 : 0) |
          (s->initial_state_valid ? 4 : 0) | (s->derivatives_valid ? 8 : 0) |
          (s->outputs_valid ? 16 : 0) |
          (s->type == fmi2CoSimulation ? 32 : 0);
    p = put(p, &i32, 4);
    p = put(p, &s->tolerance, 8);
    p = put(p, &s->start_time, 8);
    p = put(p, &s->stop_time, 8);
    p = put(p, &s->time, 8);
    p = put(p, &s->cs, sizeof s->cs);
    if (s->n_reals > 0)
        p = put(p, s->r, s->n_reals * sizeof(double));
    u64 = fnv1a((const unsigned char *)serializedState,
                (size_t)(p - (unsigned char *)serializedState));
    put(p, &u64, 8);
    return fmi2OK;
}

static int known_state(int32_t state)
{
    switch (state) {
    case STATE_INSTANTIATED: case STATE_INITIALIZATION_MODE:
    case STATE_EVENT_MODE: case STATE_CONTINUOUS_TIME_MODE:
    case STATE_STEP_COMPLETE: case STATE_STEP_IN_PROGRESS:
    case STATE_STEP_FAILED: case STATE_STEP_CANCELED:
    case STATE_TERMINATED: case STATE_ERROR: case STATE_FATAL:
        return 1;
    }
    return 0;
}

/* The states an instance of `type` can be in when it takes a snapshot. */
static int possible_state(InstanceState state, fmi2Type type)
{
    const unsigned me = STATE_INSTANTIATED | STATE_INITIALIZATION_MODE |
                        STATE_EVENT_MODE | STATE_CONTINUOUS_TIME_MODE |
                        STATE_TERMINATED | STATE_ERROR;
    const unsigned cs = STATE_INSTANTIATED | STATE_INITIALIZATION_MODE |
                        STATE_STEP_COMPLETE | STATE_TERMINATED | STATE_ERROR;
    return ((unsigned)state & (type == fmi2CoSimulation ? cs : me)) != 0;
}

#define STATE_INVALID(...)                                                     \
    do {                                                                       \
        char what_[256];                                                       \
        snprintf(what_, sizeof what_, __VA_ARGS__);                            \
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,                         \
                    "%s: the FMU state is not valid: %s", fn, what_);          \
        return 0;                                                              \
    } while (0)

/* Every field of a deserialized snapshot, against what this FMU itself can
 * produce; logs the first problem and returns 0. */
static int valid_restored_state(Fmi2Instance *inst, const char *fn,
                                const Snapshot *s, int32_t flags)
{
    const ModelInfo *mi = &model_info;
    const double *r = s->r;
    size_t i;
    if (flags & ~63)
        STATE_INVALID("unknown flags 0x%lx", (unsigned long)(flags & ~63));
    if (!possible_state(s->state, s->type))
        STATE_INVALID("a %s instance cannot be in state %s",
                      s->type == fmi2CoSimulation ? "Co-Simulation"
                                                  : "Model Exchange",
                      fmi2_state_name(s->state));
    if (!isfinite(s->tolerance) || (s->tolerance_defined && !(s->tolerance > 0.0)))
        STATE_INVALID("tolerance = %g (%s)", s->tolerance,
                      s->tolerance_defined ? "positive and finite" : "finite");
    if (!isfinite(s->start_time) || !isfinite(s->stop_time) || !isfinite(s->time))
        STATE_INVALID("start time %g, stop time %g and time %g must be finite",
                      s->start_time, s->stop_time, s->time);
    if (s->stop_time_defined) {
        double limit = s->stop_time + fmi2_stop_time_slack(s->stop_time, 0.0);
        if (s->type == fmi2ModelExchange)
            limit += FMI2_ME_STOP_TIME_OVERSHOOT * fmax(0.0, s->stop_time - s->start_time);
        if (!(s->stop_time >= s->start_time))
            STATE_INVALID("stop time %.17g is before the start time %.17g",
                          s->stop_time, s->start_time);
        if (s->time > limit)
            STATE_INVALID("time %.17g is past the stop time %.17g", s->time,
                          s->stop_time);
    }
    if (s->outputs_valid && !s->derivatives_valid)
        STATE_INVALID("the outputs are marked valid, the derivatives are not");
    for (i = 0; i < mi->n_parameters; ++i)
        if (!isfinite(r[i]))
            STATE_INVALID("parameter %s = %g is not finite", mi->parameter_names[i], r[i]);
    for (i = 0; i < mi->n_states; ++i)
        if (!isfinite(r[inst->vr_states + i]))
            STATE_INVALID("state %s = %g is not finite", mi->state_names[i],
                          r[inst->vr_states + i]);
    if (s->derivatives_valid)
        for (i = 0; i < mi->n_states; ++i)
            if (!isfinite(r[inst->vr_derivatives + i]))
                STATE_INVALID("der(%s) = %g is not finite", mi->state_names[i],
                              r[inst->vr_derivatives + i]);
    if (s->outputs_valid)
        for (i = 0; i < mi->n_outputs; ++i)
            if (!isfinite(r[inst->vr_outputs + i]))
                STATE_INVALID("output %s = %g is not finite", mi->output_names[i],
                              r[inst->vr_outputs + i]);
    for (i = 0; i < mi->n_memory; ++i)
        if (!isfinite(r[inst->n_saved_reals - mi->n_memory + i]))
            STATE_INVALID("the model's memory %lu is not finite (%g)",
                          (unsigned long)i, r[inst->n_saved_reals - mi->n_memory + i]);
    /* past initialization the parameters must have passed the model's check */
    if (s->initial_state_valid || !(s->state & (STATE_INSTANTIATED |
                                                 STATE_INITIALIZATION_MODE))) {
        ModelContext ctx = inst->ctx;
        ctx.p = r;
        if (mi->check_parameters(&ctx) != MODEL_OK)
            STATE_INVALID("its parameter values are not allowed (see above)");
    }
#ifdef FMI2_RUNTIME_CO_SIMULATION
    return fmi2_cs_valid_state(inst, &s->cs,
                               s->type == fmi2CoSimulation ? r + inst->n_reals : NULL,
                               s->type == fmi2CoSimulation, s->time,
                               s->stop_time_defined, s->stop_time, fn);
#else
    /* no Co-Simulation: its data stays as instantiated, all zero */
    if (s->cs.solver != 0 || s->cs.ahead != 0 || s->cs.f_ahead_valid != 0 ||
        s->cs.rtol != 0.0 || s->cs.h_next != 0.0 || s->cs.max_steps != 0)
        STATE_INVALID("Co-Simulation data in a Model Exchange only FMU");
    return 1;
#endif
}
#undef STATE_INVALID

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c,
                                   const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate)
{
    static const char *const fn = "fmi2DeSerializeFMUstate";
    const unsigned char *p = (const unsigned char *)serializedState;
    size_t guid_length = strlen(model_info.guid);
    char magic[8];
    uint32_t version, blob_guid_length;
    uint64_t n_reals, hash;
    int32_t state, flags;
    Snapshot *s;
    BEGIN(c, fmi2DeSerializeFMUstate)
    log_call(inst, "fmi2DeSerializeFMUstate(size=%lu)", (unsigned long)size);
    if (null_argument(inst, fn, "serializedState", serializedState) ||
        null_argument(inst, fn, "FMUstate", FMUstate))
        return fmi2_finish(inst, fmi2Error);

    /* Validate everything before touching memory beyond what was checked:
     * a foreign or truncated blob must be an error, not a crash. */
    if (size < 16) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: size = %lu is too small for a serialized FMU state",
                    fn, (unsigned long)size);
        return fmi2_finish(inst, fmi2Error);
    }
    p = get(p, magic, 8);
    p = get(p, &version, 4);
    p = get(p, &blob_guid_length, 4);
    if (memcmp(magic, BLOB_MAGIC, 8) != 0) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: this is not a serialized FMU state of this runtime",
                    fn);
        return fmi2_finish(inst, fmi2Error);
    }
    if (version != BLOB_VERSION) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: serialized FMU state has format version %lu, this "
                    "binary reads version %u", fn, (unsigned long)version,
                    BLOB_VERSION);
        return fmi2_finish(inst, fmi2Error);
    }
    if (blob_guid_length != guid_length || size < 16 + guid_length ||
        memcmp(p, model_info.guid, guid_length) != 0) {
        char guid[101];
        int shown = (size > 16) ? (int)(size - 16) : 0, k;
        if ((size_t)shown > blob_guid_length)
            shown = (int)blob_guid_length;
        if (shown > 100)
            shown = 100;
        /* the blob's bytes, printable ASCII only: a message must stay text */
        for (k = 0; k < shown; ++k)
            guid[k] = (p[k] >= 0x20 && p[k] < 0x7f) ? (char)p[k] : '?';
        guid[shown] = '\0';
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: the serialized FMU state belongs to a different model "
                    "(GUID \"%s\", expected \"%s\")", fn, guid, model_info.guid);
        return fmi2_finish(inst, fmi2Error);
    }
    p += guid_length;
    if (size < 16 + guid_length + 8) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: size = %lu: the serialized FMU state is truncated",
                    fn, (unsigned long)size);
        return fmi2_finish(inst, fmi2Error);
    }
    p = get(p, &n_reals, 8);
    if (size >= (size_t)(p - (const unsigned char *)serializedState) + 8) {
        /* the flags come next: say so if the state is of the other kind of
         * instance (their sizes differ too, by the integrator state) */
        memcpy(&flags, p + 4, 4);
        if (((flags & 32) != 0) != (inst->type == fmi2CoSimulation)) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "%s: the serialized state belongs to a %s instance, "
                        "this is a %s instance", fn,
                        (flags & 32) ? "Co-Simulation" : "Model Exchange",
                        inst->type == fmi2CoSimulation ? "Co-Simulation"
                                                       : "Model Exchange");
            return fmi2_finish(inst, fmi2Error);
        }
    }
    if (n_reals != (uint64_t)inst->n_saved_reals ||
        size != blob_size(guid_length, inst->n_saved_reals)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: size = %lu with %lu reals does not match this model "
                    "(%lu reals, %lu bytes): the serialized state is "
                    "corrupted", fn, (unsigned long)size,
                    (unsigned long)n_reals, (unsigned long)inst->n_saved_reals,
                    (unsigned long)blob_size(guid_length, inst->n_saved_reals));
        return fmi2_finish(inst, fmi2Error);
    }
    memcpy(&hash, (const unsigned char *)serializedState + size - 8, 8);
    if (hash != fnv1a((const unsigned char *)serializedState, size - 8)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: checksum mismatch: the serialized state is corrupted",
                    fn);
        return fmi2_finish(inst, fmi2Error);
    }
    p = get(p, &state, 4);
    p = get(p, &flags, 4);
    if (!known_state(state)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: invalid state %ld in the serialized state", fn,
                    (long)state);
        return fmi2_finish(inst, fmi2Error);
    }

    /* The standard makes the result a new FMU state (*FMUstate is output
     * only). */
    s = allocate_snapshot(inst, fn);
    if (s == NULL)
        return fmi2_finish(inst, fmi2Error);
    s->magic = SNAPSHOT_MAGIC;
    s->model = &model_info;
    s->n_reals = inst->n_saved_reals;
    s->state = (InstanceState)state;
    s->tolerance_defined = (flags & 1) ? fmi2True : fmi2False;
    s->stop_time_defined = (flags & 2) ? fmi2True : fmi2False;
    s->initial_state_valid = (flags & 4) != 0;
    s->derivatives_valid = (flags & 8) != 0;
    s->outputs_valid = (flags & 16) != 0;
    s->type = (flags & 32) ? fmi2CoSimulation : fmi2ModelExchange;
    p = get(p, &s->tolerance, 8);
    p = get(p, &s->start_time, 8);
    p = get(p, &s->stop_time, 8);
    p = get(p, &s->time, 8);
    p = get(p, &s->cs, sizeof s->cs);
    if (inst->n_saved_reals > 0)
        get(p, s->r, inst->n_saved_reals * sizeof(double));
    /* a checksum only catches accidents: a forged state (a recomputed
     * checksum) must not crash or silently mislead the FMU either */
    if (!valid_restored_state(inst, fn, s, flags)) {
        s->magic = 0;
        inst->functions.freeMemory(s);
        return fmi2_finish(inst, fmi2Error);
    }
    *FMUstate = s;
    return fmi2OK;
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
    if (null_argument(inst, fn, "vUnknown_ref[]", vUnknown_ref) ||
        null_argument(inst, fn, "dvUnknown[]", dvUnknown) ||
        (nKnown > 0 && (null_argument(inst, fn, "vKnown_ref[]", vKnown_ref) ||
                        null_argument(inst, fn, "dvKnown[]", dvKnown))))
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
                log_unknown_vr(inst, fn, vr);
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
                log_unknown_vr(inst, fn, vr);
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

/* ---- Model Exchange ----------------------------------------------------- */

fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    BEGIN(c, fmi2EnterEventMode)
    log_call(inst, "fmi2EnterEventMode");
    inst->state = STATE_EVENT_MODE;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo)
{
    BEGIN(c, fmi2NewDiscreteStates)
    log_call(inst, "fmi2NewDiscreteStates");
    if (null_argument(inst, "fmi2NewDiscreteStates", "eventInfo", eventInfo))
        return fmi2_finish(inst, fmi2Error);
    /* A purely continuous model: no events, nothing to iterate. */
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    BEGIN(c, fmi2EnterContinuousTimeMode)
    log_call(inst, "fmi2EnterContinuousTimeMode");
    inst->state = STATE_CONTINUOUS_TIME_MODE;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation)
{
    BEGIN(c, fmi2CompletedIntegratorStep)
    (void)noSetFMUStatePriorToCurrentPoint; /* no history is kept */
    log_call(inst, "fmi2CompletedIntegratorStep");
    if (null_argument(inst, "fmi2CompletedIntegratorStep", "enterEventMode",
                      enterEventMode) ||
        null_argument(inst, "fmi2CompletedIntegratorStep",
                      "terminateSimulation", terminateSimulation))
        return fmi2_finish(inst, fmi2Error);
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    if (model_info.accept != NULL &&
        model_info.accept(&inst->ctx, inst->time, inst->r + inst->vr_states) !=
            MODEL_OK) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2CompletedIntegratorStep: the model could not take the "
                    "step at t=%.17g (see the message above)", inst->time);
        return fmi2_finish(inst, fmi2Error);
    }
    if (inst->stop_time_defined &&
        inst->time > inst->stop_time + fmi2_stop_time_slack(inst->stop_time, 0.0)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2CompletedIntegratorStep: the step completed at "
                    "t=%.17g, past the stop time %.17g of fmi2SetupExperiment",
                    inst->time, inst->stop_time);
        return fmi2_finish(inst, fmi2Error);
    }
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    BEGIN(c, fmi2SetTime)
    log_call(inst, "fmi2SetTime(%.17g)", time);
    if (!isfinite(time)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2SetTime: time = %g is not finite", time);
        return fmi2_finish(inst, fmi2Error);
    }
    if (inst->stop_time_defined && time > me_time_limit(inst)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2SetTime: time = %.17g is past the stop time %.17g of "
                    "fmi2SetupExperiment (an integrator may evaluate up to "
                    "%.17g inside a step it interpolates back)", time,
                    inst->stop_time, me_time_limit(inst));
        return fmi2_finish(inst, fmi2Error);
    }
    if (time != inst->time) {
        inst->time = time;
        fmi2_invalidate_results(inst);
    }
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[],
                                   size_t nx)
{
    size_t i;
    BEGIN(c, fmi2SetContinuousStates)
    log_call(inst, "fmi2SetContinuousStates(nx=%lu)", (unsigned long)nx);
    if (wrong_state_count(inst, "fmi2SetContinuousStates", "nx", nx))
        return fmi2_finish(inst, fmi2Error);
    if (nx == 0)
        return fmi2OK;
    if (null_argument(inst, "fmi2SetContinuousStates", "x[]", x))
        return fmi2_finish(inst, fmi2Error);
    for (i = 0; i < nx; ++i) {
        if (!isfinite(x[i])) {
            log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                        "fmi2SetContinuousStates: %s = %g is not finite at "
                        "t=%.17g", model_info.state_names[i], x[i],
                        inst->time);
            return fmi2_finish(inst, fmi2Error);
        }
    }
    memcpy(inst->r + inst->vr_states, x, nx * sizeof(double));
    fmi2_invalidate_results(inst);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[],
                              size_t nx)
{
    fmi2Status status = fmi2OK;
    BEGIN(c, fmi2GetDerivatives)
    log_call(inst, "fmi2GetDerivatives(nx=%lu)", (unsigned long)nx);
    if (wrong_state_count(inst, "fmi2GetDerivatives", "nx", nx))
        return fmi2_finish(inst, fmi2Error);
    if (nx == 0)
        return fmi2OK;
    if (null_argument(inst, "fmi2GetDerivatives", "derivatives[]",
                      derivatives))
        return fmi2_finish(inst, fmi2Error);
    if (inst->state != STATE_ERROR) { /* Error: debugging values only */
        status = fmi2_ensure_results(inst, 0, "fmi2GetDerivatives");
        if (status > fmi2Warning)
            return fmi2_finish(inst, status);
    }
    memcpy(derivatives, inst->r + inst->vr_derivatives, nx * sizeof(double));
    return status;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[],
                                  size_t ni)
{
    BEGIN(c, fmi2GetEventIndicators)
    (void)eventIndicators;
    log_call(inst, "fmi2GetEventIndicators(ni=%lu)", (unsigned long)ni);
    if (ni != 0) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2GetEventIndicators: ni = %lu, but this FMU has no "
                    "event indicators", (unsigned long)ni);
        return fmi2_finish(inst, fmi2Error);
    }
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    BEGIN(c, fmi2GetContinuousStates)
    log_call(inst, "fmi2GetContinuousStates(nx=%lu)", (unsigned long)nx);
    if (wrong_state_count(inst, "fmi2GetContinuousStates", "nx", nx))
        return fmi2_finish(inst, fmi2Error);
    if (nx == 0)
        return fmi2OK;
    if (null_argument(inst, "fmi2GetContinuousStates", "x[]", x))
        return fmi2_finish(inst, fmi2Error);
    if (inst->state == STATE_INITIALIZATION_MODE) {
        fmi2Status status =
            fmi2_ensure_initial_state(inst, "fmi2GetContinuousStates");
        if (status > fmi2Warning)
            return fmi2_finish(inst, status);
    }
    memcpy(x, inst->r + inst->vr_states, nx * sizeof(double));
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c,
                                             fmi2Real x_nominal[], size_t nx)
{
    BEGIN(c, fmi2GetNominalsOfContinuousStates)
    log_call(inst, "fmi2GetNominalsOfContinuousStates(nx=%lu)",
             (unsigned long)nx);
    if (wrong_state_count(inst, "fmi2GetNominalsOfContinuousStates", "nx", nx))
        return fmi2_finish(inst, fmi2Error);
    if (nx == 0)
        return fmi2OK;
    if (null_argument(inst, "fmi2GetNominalsOfContinuousStates",
                      "x_nominal[]", x_nominal))
        return fmi2_finish(inst, fmi2Error);
    memcpy(x_nominal, model_info.state_nominals, nx * sizeof(double));
    return fmi2OK;
}

/* ---- Co-Simulation ------------------------------------------------------
 * Exported as stubs so that importers which look up the full FMI 2.0
 * symbol set find it; a Co-Simulation build (FMI2_RUNTIME_CO_SIMULATION)
 * gets the real ones from fmi2_co_simulation.c. */

#ifndef FMI2_RUNTIME_CO_SIMULATION

static fmi2Status not_co_simulation(fmi2Component c, const char *function)
{
    Fmi2Instance *inst = INSTANCE(c);
    if (inst == NULL)
        return fmi2Error;
    log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                "%s: not a co-simulation FMU", function);
    return fmi2_finish(inst, fmi2Error);
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c,
                                       const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return not_co_simulation(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c,
                                        const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return not_co_simulation(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)currentCommunicationPoint;
    (void)communicationStepSize;
    (void)noSetFMUStatePriorToCurrentPoint;
    return not_co_simulation(c, "fmi2DoStep");
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return not_co_simulation(c, "fmi2CancelStep");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s,
                         fmi2Status *value)
{
    (void)s;
    (void)value;
    return not_co_simulation(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s,
                             fmi2Real *value)
{
    (void)s;
    (void)value;
    return not_co_simulation(c, "fmi2GetRealStatus");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Integer *value)
{
    (void)s;
    (void)value;
    return not_co_simulation(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Boolean *value)
{
    (void)s;
    (void)value;
    return not_co_simulation(c, "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                               fmi2String *value)
{
    (void)s;
    (void)value;
    return not_co_simulation(c, "fmi2GetStringStatus");
}

#endif /* FMI2_RUNTIME_CO_SIMULATION */
