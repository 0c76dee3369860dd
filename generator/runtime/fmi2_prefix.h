/*
 * fmi2_prefix.h -- the link names of every global symbol of an FMU that is
 * not an FMI function: the runtime's internal functions (external linkage
 * because they are shared between its files) and the generated model's
 * tables and functions.
 *
 * FMI 2.0 lets an importer compile a source FMU with
 * -DFMI2_FUNCTION_PREFIX=<prefix> (fmi2Functions.h then names the FMI
 * functions <prefix>fmi2Xxx; see fmi2_instance.h for fmpy's copy of the
 * header), so that several FMUs can be linked statically into one program.
 * Then every name below gets the same prefix, and two FMUs with different
 * prefixes share no global symbol.  Hidden visibility would not do: it
 * only keeps symbols out of a shared library's export table, a static link
 * still joins them.  Without a prefix every name is as written.
 *
 * Included by model_interface.h and solvers.h, hence by every runtime and
 * generated source before its first declaration.  A new function or object
 * with external linkage must be listed here (or be static):
 * tests/runtime/test_function_prefix.py checks the objects with nm.
 */
#ifndef FMI2_PREFIX_H
#define FMI2_PREFIX_H

#define FMI2_PREFIX_PASTE_(a, b) a##b
#define FMI2_PREFIX_PASTE(a, b) FMI2_PREFIX_PASTE_(a, b)

#ifdef FMI2_FUNCTION_PREFIX
#define FMI2_PREFIXED(name) FMI2_PREFIX_PASTE(FMI2_FUNCTION_PREFIX, name)
#else
#define FMI2_PREFIXED(name) name
#endif

/* fmi2_common.c (fmi2_instance.h) */
#define log_message FMI2_PREFIXED(log_message)
#define log_call FMI2_PREFIXED(log_call)
#define fmi2_check_state FMI2_PREFIXED(fmi2_check_state)
#define fmi2_state_name FMI2_PREFIXED(fmi2_state_name)
#define fmi2_finish FMI2_PREFIXED(fmi2_finish)
#define fmi2_worst FMI2_PREFIXED(fmi2_worst)
#define fmi2_null_argument FMI2_PREFIXED(fmi2_null_argument)
#define fmi2_log_unknown_vr FMI2_PREFIXED(fmi2_log_unknown_vr)
#define fmi2_invalidate_results FMI2_PREFIXED(fmi2_invalidate_results)
#define fmi2_ensure_initial_state FMI2_PREFIXED(fmi2_ensure_initial_state)
#define fmi2_ensure_results FMI2_PREFIXED(fmi2_ensure_results)
#define fmi2_stop_time_slack FMI2_PREFIXED(fmi2_stop_time_slack)
#define fmi2_variable_name FMI2_PREFIXED(fmi2_variable_name)

/* the Co-Simulation layer's hooks (fmi2_co_simulation.c or
 * fmi2_no_co_simulation.c; fmi2_instance.h) */
#define fmi2_cs_available FMI2_PREFIXED(fmi2_cs_available)
#define fmi2_cs_set_defaults FMI2_PREFIXED(fmi2_cs_set_defaults)
#define fmi2_cs_allocate FMI2_PREFIXED(fmi2_cs_allocate)
#define fmi2_cs_free FMI2_PREFIXED(fmi2_cs_free)
#define fmi2_cs_get_real FMI2_PREFIXED(fmi2_cs_get_real)
#define fmi2_cs_set_real FMI2_PREFIXED(fmi2_cs_set_real)
#define fmi2_cs_get_integer FMI2_PREFIXED(fmi2_cs_get_integer)
#define fmi2_cs_set_integer FMI2_PREFIXED(fmi2_cs_set_integer)
#define fmi2_cs_get_boolean FMI2_PREFIXED(fmi2_cs_get_boolean)
#define fmi2_cs_set_boolean FMI2_PREFIXED(fmi2_cs_set_boolean)
#define fmi2_cs_start FMI2_PREFIXED(fmi2_cs_start)
#define fmi2_cs_valid_state FMI2_PREFIXED(fmi2_cs_valid_state)

/* solvers.c (solvers.h) */
#define ode_integrate FMI2_PREFIXED(ode_integrate)
#define ode_dense_evaluate FMI2_PREFIXED(ode_dense_evaluate)
#define ode_work_size FMI2_PREFIXED(ode_work_size)
#define ode_iwork_size FMI2_PREFIXED(ode_iwork_size)
#define ode_adams_integrate FMI2_PREFIXED(ode_adams_integrate)
#define ode_adams_evaluate FMI2_PREFIXED(ode_adams_evaluate)
#define ode_adams_invalid FMI2_PREFIXED(ode_adams_invalid)

/* numerical helpers for generated code: dense_lu.c, kkt.c, assembly.c
 * (model_interface.h) */
#define dense_lu_factor FMI2_PREFIXED(dense_lu_factor)
#define dense_lu_solve FMI2_PREFIXED(dense_lu_solve)
#define kkt_condition_check FMI2_PREFIXED(kkt_condition_check)
#define assemble_initial_state FMI2_PREFIXED(assemble_initial_state)

/* the generated model: model.c, model_derivatives.c, model_meta.c */
#define model_info FMI2_PREFIXED(model_info)
#define model_guid FMI2_PREFIXED(model_guid)
#define model_state_nominals FMI2_PREFIXED(model_state_nominals)
#define model_state_jacobian FMI2_PREFIXED(model_state_jacobian)
#define model_directional_derivative FMI2_PREFIXED(model_directional_derivative)

#endif /* FMI2_PREFIX_H */
