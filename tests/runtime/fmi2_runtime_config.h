/* Build configuration of the runtime test FMU (see fmi2_instance.h):
 * Model Exchange only, unless the compiler defines
 * FMI2_RUNTIME_CO_SIMULATION. */
#ifndef FMI2_RUNTIME_CONFIG_H
#define FMI2_RUNTIME_CONFIG_H
#endif
