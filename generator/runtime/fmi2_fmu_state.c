/*
 * fmi2_fmu_state.c -- the FMU state of both interfaces: fmi2GetFMUstate,
 * fmi2SetFMUstate, fmi2FreeFMUstate and the serialized form
 * (fmi2SerializedFMUstateSize, fmi2SerializeFMUstate,
 * fmi2DeSerializeFMUstate), with the validation of a restored state.
 *
 * A file of its own because it owns a format: the serialized layout and its
 * version (BLOB_VERSION) change together with Fmi2Instance and
 * Fmi2CoSimulationData (fmi2_instance.h), and with nothing else.  What a
 * restored state's Co-Simulation data must satisfy is the Co-Simulation
 * layer's to say (fmi2_cs_valid_state).
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "fmi2_instance.h"

#define MASK_FMUSTATE (ALL_LIVE_STATES & ~STATE_STEP_IN_PROGRESS)
#define MASK_fmi2GetFMUstate MASK_FMUSTATE
#define MASK_fmi2SetFMUstate MASK_FMUSTATE
#define MASK_fmi2FreeFMUstate MASK_FMUSTATE
#define MASK_fmi2SerializedFMUstateSize MASK_FMUSTATE
#define MASK_fmi2SerializeFMUstate MASK_FMUSTATE
#define MASK_fmi2DeSerializeFMUstate MASK_FMUSTATE

#define INSTANCE(c) ((Fmi2Instance *)(c))

#define BEGIN(c, name)                                                         \
    Fmi2Instance *inst = INSTANCE(c);                                          \
    if (!fmi2_check_state(inst, MASK_##name, #name))                           \
        return fmi2Error;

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

/* fmi2GetFMUstate and fmi2FreeFMUstate take the address of the importer's
 * variable that holds the state.  An importer that passes the state itself
 * (fmusim 0.0.39's fmi2FreeFMUstate does) would make us follow the state's
 * first bytes as a pointer and crash: recognise the state by its magic
 * number (the first bytes of an importer's pointer variable are an address,
 * never it). */
static int is_the_state_itself(const fmi2FMUstate *FMUstate)
{
    unsigned first;
    memcpy(&first, (const void *)FMUstate, sizeof first);
    return first == SNAPSHOT_MAGIC;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Snapshot *s;
    BEGIN(c, fmi2GetFMUstate)
    log_call(inst, "fmi2GetFMUstate");
    if (fmi2_null_argument(inst, "fmi2GetFMUstate", "FMUstate", FMUstate))
        return fmi2_finish(inst, fmi2Error);

    if (is_the_state_itself(FMUstate)) {
        log_message(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2GetFMUstate: FMUstate is an FMU state, not the address "
                    "of the variable that holds one (the argument the standard "
                    "asks for)");
        return fmi2_finish(inst, fmi2Error);
    }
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
    if (FMUstate == NULL)
        return fmi2OK;
    if (is_the_state_itself(FMUstate)) {
        s = (Snapshot *)(void *)FMUstate;
        if (!valid_snapshot(inst, "fmi2FreeFMUstate", s))
            return fmi2_finish(inst, fmi2Error);
        log_message(inst, fmi2Warning, LOG_STATUS_WARNING,
                    "fmi2FreeFMUstate: FMUstate is an FMU state, not the address "
                    "of the variable that holds one (the argument the standard "
                    "asks for): freed it; the importer's variable still points "
                    "to it and must not be used again");
        s->magic = 0;
        inst->functions.freeMemory(s);
        return fmi2Warning;
    }
    if (*FMUstate == NULL)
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
/* 8: the Adams history's pending difference; 7: the Adams method (its
 * history, 14 vectors); 6: DOP853, stiffness counts, cs_failure */
#define BLOB_VERSION 8u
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
        fmi2_null_argument(inst, "fmi2SerializedFMUstateSize", "size", size))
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
        fmi2_null_argument(inst, "fmi2SerializeFMUstate", "serializedState",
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
    /* the Co-Simulation layer's data: that layer knows what it may hold
     * (fmi2_co_simulation.c; fmi2_no_co_simulation.c: all zero) */
    return fmi2_cs_valid_state(inst, &s->cs,
                               s->type == fmi2CoSimulation ? r + inst->n_reals : NULL,
                               s->type == fmi2CoSimulation, s->time,
                               s->stop_time_defined, s->stop_time, fn);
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
    if (fmi2_null_argument(inst, fn, "serializedState", serializedState) ||
        fmi2_null_argument(inst, fn, "FMUstate", FMUstate))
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
