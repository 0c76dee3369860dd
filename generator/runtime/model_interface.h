/*
 * model_interface.h -- the contract between the hand-written FMI 2.0 layer
 * (fmi2_common.c and its neighbours, shared by every model) and the code
 * the generator emits for one model (model.c).
 *
 * Value references are laid out in one contiguous block of reals:
 *
 *   [0, n_parameters)                          parameters (causality="parameter")
 *   [vr_states, vr_states + n_states)          continuous states x
 *   [vr_derivatives, vr_derivatives + n_states) state derivatives der(x)
 *   [vr_outputs, vr_outputs + n_outputs)       computed outputs y (not states)
 *
 * with vr_states = n_parameters, vr_derivatives = vr_states + n_states,
 * vr_outputs = vr_derivatives + n_states.  The FMI layer owns the storage;
 * the model only computes into the arrays it is handed.
 */
#ifndef MODEL_INTERFACE_H
#define MODEL_INTERFACE_H

#include <stddef.h>

/* link names: FMI2_FUNCTION_PREFIX prefixes every global symbol */
#include "fmi2_prefix.h"

/* Status codes returned by the generated functions. */
#define MODEL_OK 0
#define MODEL_ERROR 1 /* the model has logged why through ctx->log_error */

typedef struct ModelContext {
    const double *p;  /* parameter values, n_parameters of them            */
    double *work;     /* n_work doubles of scratch, owned by the instance   */
    int *iwork;       /* n_iwork ints of scratch (pivots), owned likewise   */
    void *instance;   /* opaque: handed back to log_error                   */
    double *memory;   /* n_memory doubles the model keeps between calls: part
                         of the FMU state (saved, restored, serialized)      */
    /* printf-style error message through the importer's logger
     * (category logStatusError).  The model calls it before returning
     * MODEL_ERROR; it never aborts. */
    void (*log_error)(void *instance, const char *fmt, ...);
} ModelContext;

typedef struct ModelInfo {
    const char *model_identifier;
    const char *guid;

    size_t n_parameters;
    size_t n_states;
    size_t n_outputs;   /* computed outputs, excluding states */
    size_t n_work;      /* doubles of scratch for model_evaluate */
    size_t n_iwork;     /* ints of scratch */

    const char *const *parameter_names; /* n_parameters */
    const double *parameter_start;      /* n_parameters */
    const char *const *state_names;     /* n_states */
    const double *state_nominals;       /* n_states, all > 0 */
    const char *const *output_names;    /* n_outputs */

    /* Check parameter values for physical validity (positive masses, finite
     * numbers, ...).  Logs one message per bad parameter, naming it, its
     * value and what is allowed; returns MODEL_ERROR if any is bad. */
    int (*check_parameters)(const ModelContext *ctx);

    /* Initial values of all states (including sensitivity states) at t0
     * from the parameters.  May fail (e.g. an assembly that does not
     * converge), then logs why and returns MODEL_ERROR. */
    int (*initial_state)(const ModelContext *ctx, double t0, double *x);

    /* Right-hand side: dx = f(t, x, p).  If y is not NULL, also computes
     * the n_outputs outputs (which may need the same intermediate solution).
     * Returns MODEL_ERROR (after logging) on a singular system matrix or a
     * non-finite result. */
    int (*evaluate)(const ModelContext *ctx, double t, const double *x,
                    double *dx, double *y);

    /* The first n_model_states states are the model's own; the rest are
     * sensitivity states, one block of n_model_states per design variable. */
    size_t n_model_states;

    /* Exact Jacobian of the model states, J[i * n_model_states + j] =
     * d f_i / d x_j (i, j < n_model_states), at (t, x).  Every diagonal block
     * of the sensitivity system's Jacobian equals this matrix, so an implicit
     * solver factors it once per step.  May be NULL. */
    int (*state_jacobian)(const ModelContext *ctx, double t, const double *x, double *J);

    /* Exact directional derivative with all states as knowns: dv = (df/dx) v
     * (n_states) and, if dy is not NULL, dy = (dh/dx) v (n_outputs); an output
     * that is not differentiable (a norm) gives NAN.  May be NULL. */
    int (*directional_derivative)(const ModelContext *ctx, double t, const double *x,
                                  const double *v, double *dv, double *dy);

    /* 1 if f depends on t explicitly (a prescribed motion, a reference
     * trajectory): the Rosenbrock method then takes df/dt. */
    int time_dependent;

    /* Doubles of model memory (ctx->memory), set by initial_state, kept
     * between calls and part of the FMU state; 0 for none.  Every entry must
     * be finite (a restored FMU state is checked). */
    size_t n_memory;

    /* Called at every accepted point of the integration (Model Exchange:
     * fmi2CompletedIntegratorStep; Co-Simulation: every accepted internal
     * step) with its (t, x): the model may update its memory there, never in
     * evaluate, so that evaluate stays a function of (t, x, p) and the memory.
     * MODEL_ERROR after logging.  May be NULL. */
    int (*accept)(const ModelContext *ctx, double t, const double *x);
} ModelInfo;

/* Defined once by the generated model.c. */
extern const ModelInfo model_info;

/* ---- numerical helpers the FMI runtime provides to generated code ---- */

/* In-place LU factorization with partial pivoting of the n x n row-major
 * matrix A; piv receives n pivot indices.  Returns -1 on success, otherwise
 * the index of the first column whose pivot is zero or not finite, or
 * below rel_tol times the largest entry of A in magnitude. */
int dense_lu_factor(int n, double *A, int *piv, double rel_tol);

/* Solve A z = b in place (b becomes z) with the factors from
 * dense_lu_factor. */
void dense_lu_solve(int n, const double *LU, const int *piv, double *b);

/* The singularity check of the multibody KKT solves: F holds the factor
 * L diag(d) L^T of the unit-diagonal Schur complement S~ (m x m, norm1 its
 * 1-norm), solve(F, b) solves S~ x = b in place.  Sets *rcond to the
 * estimated reciprocal condition of S~ and returns -1 if it is at least
 * min_rcond, otherwise the row most involved in the near-dependence.  y
 * holds m doubles. */
int kkt_condition_check(int m, const double *F, void (*solve)(const double *F, double *b),
                        double norm1, double min_rcond, double *y, double *rcond);

/* ---- consistent initialisation of constrained (multibody) models ---- */

/* The generated part of a constrained model, for assemble_initial_state.
 * The state vector starts with the n coordinates q, then their n
 * velocities dq; after the n_model_states model states follow n_sens
 * sensitivity blocks of n_model_states each, in the same order. */
typedef struct ConstraintSystem {
    const char *what;               /* "initial assembly", "coordinate partitioning" */
    int n;                          /* moving coordinates */
    int m;                          /* constraint rows Phi */
    int n_model_states;
    int n_sens;
    const char *const *row_labels;  /* m labels naming the joint of each row */
    const int *independent;         /* n - m coordinate indices held, or NULL */
    double tolerance;               /* on max |Phi_i| */
    int max_iterations;
    int polish;                     /* Newton steps taken after the tolerance is met:
                                     * 1 makes the solution independent of the warm
                                     * start to rounding (a smooth right-hand side) */
    /* Phi (m) and Phi_q (m x n, row-major) at (t, x) */
    void (*phi)(const double *p, double t, const double *x, double *phi, double *phi_q);
    /* Phi_q dq + Phi_t (m) at (t, x) */
    void (*velocity)(const double *p, double t, const double *x, double *psi);
    /* per design variable j, out[j*m + i]: d Phi_i / d p_j along the sensitivity
     * block j of x (Phi_p + Phi_q q_p), and the same for the velocity
     * constraints (psi_p + psi_q q_p + Phi_q dq_p) */
    void (*position_sensitivity)(const double *p, double t, const double *x, double *out);
    void (*velocity_sensitivity)(const double *p, double t, const double *x, double *out);
    /* > 0: give up (MODEL_ERROR, after logging) if max |Phi_i| at the guess
     * exceeds it: Newton from a guess far off the constraints may converge to
     * another assembly of the mechanism.  0: no limit. */
    double max_start_residual;
    /* n flags, or NULL: the coordinate's initial velocity is given (kept
     * independent where the constraints allow it; a dependent one that
     * disagrees with the velocity constraints is an error).  NULL for the
     * minimal form's evaluations, which hold the FMU's velocities. */
    const int *given_velocity;
    const char *const *coordinate_labels; /* n, for messages */
    /* Optional (both NULL), with `independent`: the generated LU of B =
     * Phi_q[:, dependent] (m x m) on its structural nonzeros, in a pivot
     * sequence fixed at generation time.  sparse_factor writes it to F from
     * Phi_q and returns 0 where that sequence is not safe (the dense pivoted
     * LU is used then); sparse_solve turns count right-hand sides, m apart,
     * into B^-1 b in place. */
    int (*sparse_factor)(const double *phi_q, double *F);
    void (*sparse_solve)(const double *F, double *b, int count);
} ConstraintSystem;

/* Doubles and ints of scratch that assemble_initial_state needs. */
#define ASSEMBLY_WORK(n, m, ns) ((size_t)(m) * (2 + (n) + (m) + ((ns) > 0 ? (ns) : 1)) + (n))
#define ASSEMBLY_IWORK(n, m) ((size_t)(n) + 2 * (size_t)(m))

/* Given a guess x (coordinates, velocities and their sensitivities from the
 * model's initial-value expressions), make it consistent: Newton on
 * Phi(q, t0) = 0 for the dependent coordinates (independent ones held at
 * their given values), then Phi_q dq = -Phi_t for the dependent velocities,
 * then the sensitivities from the differentiated constraints (thesis
 * 3.1.3).  The independent coordinates are those declared, or chosen by
 * Gaussian elimination with full pivoting of Phi_q (coordinates with a
 * given initial velocity last).  The guess of an independent velocity is
 * kept, a dependent one replaced (and checked where given_velocity says it
 * was given).  On failure (no
 * convergence, rank-deficient Phi_q) logs the worst row and its joint and
 * returns MODEL_ERROR. */
int assemble_initial_state(const ModelContext *ctx, const ConstraintSystem *cs, double t0,
                           double *x);

#endif /* MODEL_INTERFACE_H */
