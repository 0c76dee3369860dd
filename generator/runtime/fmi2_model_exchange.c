/*
 * fmi2_model_exchange.c -- the functions only Model Exchange has: event
 * and continuous-time mode, fmi2SetTime, fmi2SetContinuousStates,
 * fmi2GetDerivatives, fmi2GetEventIndicators, fmi2GetContinuousStates,
 * fmi2GetNominalsOfContinuousStates and fmi2CompletedIntegratorStep.
 *
 * Here the importer integrates: these functions only move (t, x) and read
 * the cached model results of fmi2_common.c, which owns the instance, the
 * variables and everything both interfaces share.  Its Co-Simulation
 * counterpart is fmi2_co_simulation.c.
 */
#include <math.h>
#include <string.h>

#include "fmi2_instance.h"

/* Allowed states (FMI 2.0 standard, section 3.2.3).  Where the standard's
 * table and its state-machine figure disagree, both are allowed:
 * fmi2GetDerivatives in InitializationMode (table) and
 * fmi2GetNominalsOfContinuousStates in InitializationMode (figure). */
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

#define BEGIN(c, name)                                                         \
    Fmi2Instance *inst = INSTANCE(c);                                          \
    if (!fmi2_check_state(inst, MASK_##name, #name))                           \
        return fmi2Error;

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


/* In Model Exchange the importer's integrator may evaluate the model past the
 * stop time inside a step that it then interpolates back to the stop time
 * (see FMI2_ME_STOP_TIME_OVERSHOOT in fmi2_instance.h). */
static double me_time_limit(const Fmi2Instance *inst)
{
    return inst->stop_time +
           FMI2_ME_STOP_TIME_OVERSHOOT * fmax(0.0, inst->stop_time - inst->start_time) +
           fmi2_stop_time_slack(inst->stop_time, 0.0);
}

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
    if (fmi2_null_argument(inst, "fmi2NewDiscreteStates", "eventInfo", eventInfo))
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
    if (fmi2_null_argument(inst, "fmi2CompletedIntegratorStep", "enterEventMode",
                           enterEventMode) ||
        fmi2_null_argument(inst, "fmi2CompletedIntegratorStep",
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
    if (fmi2_null_argument(inst, "fmi2SetContinuousStates", "x[]", x))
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
    if (fmi2_null_argument(inst, "fmi2GetDerivatives", "derivatives[]",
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
    if (fmi2_null_argument(inst, "fmi2GetContinuousStates", "x[]", x))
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
    if (fmi2_null_argument(inst, "fmi2GetNominalsOfContinuousStates",
                           "x_nominal[]", x_nominal))
        return fmi2_finish(inst, fmi2Error);
    memcpy(x_nominal, model_info.state_nominals, nx * sizeof(double));
    return fmi2OK;
}
