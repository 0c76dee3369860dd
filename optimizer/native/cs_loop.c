/*
 * cs_loop.c -- the communication loop of a Co-Simulation run, in C: per
 * communication point one fmi2DoStep, then the outputs read by fmi2GetReal /
 * fmi2GetInteger / fmi2GetBoolean straight into the caller's tables.
 *
 * An ordinary FMI 2.0 importer loop, only not in Python: through ctypes each
 * FMI call costs ~1 us of interpreter work, more than a small model's
 * integration between two output points.  The FMU's functions are passed as
 * addresses (the importer loaded the binary), so this file needs no FMI
 * headers.  Compiled on first use by optimizer/native/__init__.py.
 */
#include <stddef.h>

typedef int (*DoStepFn)(void *c, double t, double h, int no_set_prior);
/* fmi2GetReal, fmi2GetInteger, fmi2GetBoolean: (c, vr[], n, value[]) */
typedef int (*GetFn)(void *c, const unsigned int *vr, size_t n, void *value);

/* Records row 0 (the state after initialization), then steps from times[k]
 * to times[k + 1] for k = 0 .. n_steps - 1 and records row k + 1.  Group g
 * reads counts[g] value references vrs[g] with get[g] into tables[g], whose
 * rows are row_bytes[g] apart (so a group may fill some columns of a wider
 * table).  Returns -1 on success; else the row whose fmi2DoStep (*what = 0)
 * or fmi2Get* (*what = 1) failed, with its status in *status. */
int cs_run_loop(void *component, void *do_step, const double *times, int n_steps,
                int n_groups, void *const *get, const unsigned int *const *vrs,
                const size_t *counts, const size_t *row_bytes, void *const *tables,
                int *status, int *what)
{
    DoStepFn step = (DoStepFn)do_step;
    int k, g, s;
    for (k = -1; k < n_steps; ++k) {
        if (k >= 0) {
            s = step(component, times[k], times[k + 1] - times[k], 1);
            if (s > 1) { /* fmi2Discard, fmi2Error, fmi2Fatal */
                *status = s;
                *what = 0;
                return k;
            }
        }
        for (g = 0; g < n_groups; ++g) {
            char *row = (char *)tables[g] + (size_t)(k + 1) * row_bytes[g];
            s = ((GetFn)get[g])(component, vrs[g], counts[g], row);
            if (s > 1) {
                *status = s;
                *what = 1;
                return k + 1;
            }
        }
    }
    return -1;
}
