/*
 * cs_loop.c -- one whole Co-Simulation run of an FMU, in C: fmi2Reset,
 * fmi2SetupExperiment, the start values, initialization, then per
 * communication point one fmi2DoStep and the outputs read by fmi2GetReal /
 * fmi2GetInteger / fmi2GetBoolean straight into the caller's tables, and
 * fmi2Terminate.
 *
 * An ordinary FMI 2.0 importer, only not in Python: through ctypes each FMI
 * call costs ~1 us of interpreter work, more than a small model's integration
 * between two output points, and the setup calls alone used to cost more
 * than a short run's integration.  The FMU's functions are passed as
 * addresses (the importer loaded the binary), so this file needs no FMI
 * headers.  Compiled on first use by optimizer/native/__init__.py; the
 * runner's Python twin (_cs_run_python in optimizer/runner.py) makes the same
 * calls where it cannot be compiled.
 */
#include <stddef.h>

typedef int (*ComponentFn)(void *c);  /* fmi2Reset, fmi2*InitializationMode, fmi2Terminate */
typedef int (*SetupExperimentFn)(void *c, int tolerance_defined, double tolerance,
                                 double start, int stop_defined, double stop);
typedef int (*DoStepFn)(void *c, double t, double h, int no_set_prior);
/* fmi2Set* and fmi2Get* of every type: (c, vr[], n, value[]) */
typedef int (*ValuesFn)(void *c, const unsigned int *vr, size_t n, void *value);

/* Which call failed (CsRun.failed); mirrored by _CS_CALLS in runner.py. */
enum { CS_OK, CS_RESET, CS_SETUP_EXPERIMENT, CS_SET, CS_ENTER_INITIALIZATION_MODE,
       CS_EXIT_INITIALIZATION_MODE, CS_DO_STEP, CS_GET, CS_TERMINATE };

/* Everything a run needs, filled by the caller (the ctypes Structure _CsRun
 * in runner.py has the same fields in the same order). */
typedef struct {
    void *component;
    void *reset, *setup_experiment, *enter_initialization_mode,
         *exit_initialization_mode, *do_step, *terminate;
    int do_reset;                  /* the instance has run before */
    int tolerance_defined;
    double tolerance, stop;
    /* start values: group g sets set_counts[g] values set_values[g] of value
     * references set_vrs[g] with set[g] (fmi2SetReal, fmi2SetInteger, ...) */
    int n_sets;
    void *const *set;
    const unsigned int *const *set_vrs;
    const size_t *set_counts;
    const void *const *set_values;
    /* the communication grid: times[0] = 0 .. times[n_steps] = stop */
    const double *times;
    int n_steps;
    /* outputs: group g reads counts[g] value references vrs[g] with get[g]
     * into tables[g], whose rows are row_bytes[g] apart (so a group may fill
     * some columns of a wider table) */
    int n_groups;
    void *const *get;
    const unsigned int *const *vrs;
    const size_t *counts;
    const size_t *row_bytes;
    void *const *tables;
    /* results: the failed call (CS_OK: none), its status, and the start
     * value group (CS_SET) or table row (CS_DO_STEP: the step from that row's
     * time; CS_GET) */
    int failed, status, index;
} CsRun;

static int fail(CsRun *run, int call, int status, int index)
{
    run->failed = call;
    run->status = status;
    run->index = index;
    return call;
}

/* Records row 0 (the state after initialization), then steps from times[k]
 * to times[k + 1] for k = 0 .. n_steps - 1 and records row k + 1. */
static int communicate(CsRun *run)
{
    int k, g, s;
    for (k = -1; k < run->n_steps; ++k) {
        if (k >= 0) {
            s = ((DoStepFn)run->do_step)(run->component, run->times[k],
                                         run->times[k + 1] - run->times[k], 1);
            if (s > 1)             /* fmi2Discard, fmi2Error, fmi2Fatal */
                return fail(run, CS_DO_STEP, s, k);
        }
        for (g = 0; g < run->n_groups; ++g) {
            char *row = (char *)run->tables[g] + (size_t)(k + 1) * run->row_bytes[g];
            s = ((ValuesFn)run->get[g])(run->component, run->vrs[g], run->counts[g], row);
            if (s > 1)
                return fail(run, CS_GET, s, k + 1);
        }
    }
    return CS_OK;
}

/* The whole run; returns run->failed.  A failed call ends it (as fmpy's
 * checked calls would), so fmi2Terminate only follows a complete loop. */
int cs_run(CsRun *run)
{
    void *c = run->component;
    int g, s;
    run->failed = CS_OK;
    if (run->do_reset && (s = ((ComponentFn)run->reset)(c)) > 1)
        return fail(run, CS_RESET, s, 0);
    s = ((SetupExperimentFn)run->setup_experiment)(c, run->tolerance_defined,
                                                   run->tolerance, 0.0, 1, run->stop);
    if (s > 1)
        return fail(run, CS_SETUP_EXPERIMENT, s, 0);
    for (g = 0; g < run->n_sets; ++g) {
        s = ((ValuesFn)run->set[g])(c, run->set_vrs[g], run->set_counts[g],
                                    (void *)run->set_values[g]);
        if (s > 1)
            return fail(run, CS_SET, s, g);
    }
    if ((s = ((ComponentFn)run->enter_initialization_mode)(c)) > 1)
        return fail(run, CS_ENTER_INITIALIZATION_MODE, s, 0);
    if ((s = ((ComponentFn)run->exit_initialization_mode)(c)) > 1)
        return fail(run, CS_EXIT_INITIALIZATION_MODE, s, 0);
    if (communicate(run) != CS_OK)
        return run->failed;
    if ((s = ((ComponentFn)run->terminate)(c)) > 1)
        return fail(run, CS_TERMINATE, s, 0);
    return CS_OK;
}
