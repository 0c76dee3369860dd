/*
 * fmi2_no_co_simulation.c -- the Co-Simulation layer of an FMU without
 * Co-Simulation: compiled instead of fmi2_co_simulation.c (and solvers.c)
 * into a Model Exchange only FMU.
 *
 * It owns what fmi2_co_simulation.c owns in an FMU with Co-Simulation: the
 * hooks that fmi2_common.c and fmi2_fmu_state.c call (fmi2_instance.h),
 * here refusing (no runtime variables, fmi2CoSimulation not supported, the
 * Co-Simulation data of an FMU state all zero), and the Co-Simulation
 * functions of the FMI API, here stubs that fail with a message: exported
 * so that importers which look up the full FMI 2.0 symbol set find it.
 * The generated FMUs have Co-Simulation (generator/build.py does not ship
 * this file); the runtime's own tests build a Model Exchange only FMU.
 */
#include "fmi2_instance.h"

#define INSTANCE(c) ((Fmi2Instance *)(c))

/* ---- hooks of the Co-Simulation layer ------------------------------------ */

int fmi2_cs_available(void) { return 0; }

void fmi2_cs_set_defaults(Fmi2Instance *inst)
{
    (void)inst; /* the Co-Simulation data stays as instantiated, all zero */
}

int fmi2_cs_allocate(Fmi2Instance *inst)
{
    (void)inst; /* not reached: fmi2Instantiate refuses fmi2CoSimulation */
    return 0;
}

void fmi2_cs_free(Fmi2Instance *inst) { (void)inst; }

/* No runtime variables: every value reference past the model's Reals is
 * unknown. */
fmi2Status fmi2_cs_get_real(Fmi2Instance *inst, fmi2ValueReference vr, fmi2Real *value,
                            const char *function)
{
    (void)value;
    fmi2_log_unknown_vr(inst, function, vr);
    return fmi2Error;
}

fmi2Status fmi2_cs_set_real(Fmi2Instance *inst, fmi2ValueReference vr, fmi2Real value,
                            int apply, const char *function)
{
    (void)value;
    (void)apply;
    fmi2_log_unknown_vr(inst, function, vr);
    return fmi2Error;
}

fmi2Status fmi2_cs_get_integer(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Integer *value, const char *function)
{
    (void)value;
    fmi2_log_unknown_vr(inst, function, vr);
    return fmi2Error;
}

fmi2Status fmi2_cs_set_integer(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Integer value, int apply, const char *function)
{
    (void)value;
    (void)apply;
    fmi2_log_unknown_vr(inst, function, vr);
    return fmi2Error;
}

fmi2Status fmi2_cs_get_boolean(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Boolean *value, const char *function)
{
    (void)value;
    fmi2_log_unknown_vr(inst, function, vr);
    return fmi2Error;
}

fmi2Status fmi2_cs_set_boolean(Fmi2Instance *inst, fmi2ValueReference vr,
                               fmi2Boolean value, int apply, const char *function)
{
    (void)value;
    (void)apply;
    fmi2_log_unknown_vr(inst, function, vr);
    return fmi2Error;
}

fmi2Status fmi2_cs_start(Fmi2Instance *inst, const char *function)
{
    (void)inst; /* not reached: there are no Co-Simulation instances */
    (void)function;
    return fmi2OK;
}

int fmi2_cs_valid_state(Fmi2Instance *inst, const Fmi2CoSimulationData *cs,
                        const double *cs_state, int co_simulation, double time,
                        int stop_time_defined, double stop_time, const char *function)
{
    (void)cs_state;
    (void)co_simulation;
    (void)time;
    (void)stop_time_defined;
    (void)stop_time;
    /* no Co-Simulation: its data stays as instantiated, all zero */
    if (cs->solver != 0 || cs->ahead != 0 || cs->f_ahead_valid != 0 ||
        cs->rtol != 0.0 || cs->h_next != 0.0 || cs->max_steps != 0) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "%s: the FMU state is not valid: %s", function,
                    "Co-Simulation data in a Model Exchange only FMU");
        return 0;
    }
    return 1;
}

/* ---- the Co-Simulation functions of the FMI API ------------------------- */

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

