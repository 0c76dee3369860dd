/* Build configuration of the runtime test FMU (see fmi2_instance.h): empty
 * (the default Co-Simulation tolerance).  Whether it has Co-Simulation is
 * decided by the sources compiled: fmi2_co_simulation.c and solvers.c, or
 * fmi2_no_co_simulation.c for Model Exchange only. */
#ifndef FMI2_RUNTIME_CONFIG_H
#define FMI2_RUNTIME_CONFIG_H
#endif
