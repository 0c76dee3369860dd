"""The crossing check of the maximal multibody form takes Phi_q from the last
evaluation when that was at the accepted point (codegen_c._PhiQReuse), and
computes it itself otherwise (another point, other parameters), whatever
else was computed in between (a state Jacobian at another point).  The generated model.c is driven here directly
(its ModelInfo: initial_state, evaluate, accept) from a small C program, and
the check's record of Phi_q (the model memory) is compared between the two
ways of getting it: they must agree, a point that differs from the last
evaluation's in a coordinate or in a parameter must not take the stored
Phi_q, and one that is the same must."""
import json
import re
import subprocess
import zipfile

import numpy as np
import pytest

from codesign.generator import generate_fmu
from codesign.generator.build import find_c_compiler
from codesign.generator.loading import load_model

HARNESS = r"""
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "model_interface.h"

static void log_error(void *instance, const char *fmt, ...) {
    va_list ap; (void)instance; va_start(ap, fmt); vfprintf(stderr, fmt, ap); va_end(ap);
    fputc('\n', stderr);
}

typedef struct { ModelContext ctx; double *p, *x0; } Instance;

static Instance *instance(void) {
    const ModelInfo *mi = &model_info;
    Instance *in = calloc(1, sizeof *in);
    in->p = malloc(mi->n_parameters * sizeof(double));
    memcpy(in->p, mi->parameter_start, mi->n_parameters * sizeof(double));
    in->x0 = calloc(mi->n_states, sizeof(double));
    in->ctx.p = in->p;
    in->ctx.work = calloc(mi->n_work, sizeof(double));
    in->ctx.iwork = calloc(mi->n_iwork, sizeof(int));
    in->ctx.memory = calloc(mi->n_memory, sizeof(double));
    in->ctx.log_error = log_error;
    if (mi->initial_state(&in->ctx, 0.0, in->x0) != MODEL_OK) exit(3);
    return in;
}

static void evaluate(Instance *in, double t, const double *x) {
    double *dx = malloc(model_info.n_states * sizeof(double));
    if (model_info.evaluate(&in->ctx, t, x, dx, NULL) != MODEL_OK) exit(4);
    free(dx);
}

static void accept(Instance *in, double t, const double *x, const char *name, int last) {
    if (model_info.accept(&in->ctx, t, x) != MODEL_OK) exit(5);
    printf("\"%s\": [", name);
    for (size_t i = 0; i < model_info.n_memory; i++)
        printf("%s%.17g", i ? ", " : "", in->ctx.memory[i]);
    printf("]%s\n", last ? "" : ",");
}

int main(int argc, char **argv) {
    /* argv: the offset of evaluate's store, a coordinate to move, a parameter to change */
    size_t offset = (size_t)atol(argv[1]);
    int coordinate = atoi(argv[2]), parameter = atoi(argv[3]);
    Instance *a = instance(), *b = instance(), *c = instance(), *d = instance(),
             *e = instance(), *f = instance(), *g = instance(), *h = instance();
    double *J = malloc(model_info.n_model_states * model_info.n_model_states * sizeof(double));
    size_t n = model_info.n_states;
    double *x1 = malloc(n * sizeof(double)), *x2 = malloc(n * sizeof(double));
    const double t1 = 0.01;
    /* a point near the initial pose (the orientation is kept), not on the constraints */
    for (size_t i = 0; i < n; i++) x1[i] = a->x0[i] * (1.0 + 1e-3 * (double)(i % 3)) + 1e-4;
    memcpy(x2, x1, n * sizeof(double));
    x2[coordinate] += 1e-3;
    printf("{\n");
    evaluate(a, t1, x1); accept(a, t1, x1, "stored", 0);      /* the stored Phi_q */
    evaluate(b, 0.0, b->x0); accept(b, t1, x1, "computed", 0); /* computed there */
    evaluate(c, t1, x1); accept(c, t1, x2, "moved", 0);       /* another point */
    accept(d, t1, x2, "moved_computed", 0);
    evaluate(e, t1, x1);
    e->p[parameter] *= 1.01;                                  /* another parameter */
    accept(e, t1, x1, "parameter", 0);
    f->p[parameter] *= 1.01;
    accept(f, t1, x1, "parameter_computed", 0);
    /* the state Jacobian assigns the KKT system too: at another point, after
     * the evaluation, it must not change what accept finds at the evaluation's */
    evaluate(h, t1, x1);
    if (model_info.state_jacobian(&h->ctx, t1, x2, J) != MODEL_OK) exit(7);
    accept(h, t1, x1, "after_jacobian", 0);
    /* the store is what accept takes: double its entries after the evaluation */
    evaluate(g, t1, x1);
    {
        size_t inputs = (size_t)atol(argv[4]);
        if (g->ctx.work[offset] != 1.0) exit(6);   /* the mark */
        for (size_t i = offset + 1 + inputs; i < model_info.n_work; i++) g->ctx.work[i] *= 2.0;
    }
    accept(g, t1, x1, "doubled", 1);
    printf("}\n");
    return 0;
}
"""


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    """The chain of two links without sensitivities: its Phi_q depends on two
    coordinates and two parameters (the link lengths)."""
    out = tmp_path_factory.mktemp("phi_q_reuse")
    fmu = generate_fmu(load_model("fmus/chain.py", "n2"), sensitivities="none",
                       output_dir=out / "fmu").path
    src = out / "sources"
    with zipfile.ZipFile(fmu) as z:
        for name in z.namelist():
            if name.startswith("sources/"):
                z.extract(name, out)
    model = (src / "model.c").read_text()
    offset = int(re.search(r"ctx->work \+ (\d+);   /\* evaluate's Phi_q", model).group(1))
    stamp = re.search(r"if \((seen\[0\] == 1\.0 &&.*?)\) \{", model, re.S).group(1)
    inputs = re.findall(r"same_bits\(seen\[\d+\], ([a-z]\[\d+\]|t)\)", stamp)
    (out / "harness.c").write_text(HARNESS)
    exe = out / "harness"
    sources = [src / f for f in ("model.c", "model_meta.c", "model_derivatives.c",
                                 "assembly.c", "kkt.c", "dense_lu.c")]
    subprocess.run([find_c_compiler(), "-std=c99", "-O2", f"-I{src}", str(out / "harness.c"),
                    *map(str, sources), "-o", str(exe), "-lm"], check=True)
    return exe, offset, inputs


def run(harness, coordinate, parameter):
    exe, offset, inputs = harness
    proc = subprocess.run([str(exe), str(offset), str(coordinate), str(parameter),
                           str(len(inputs))], capture_output=True, text=True, check=True)
    return {k: np.array(v) for k, v in json.loads(proc.stdout).items()}


def test_the_stored_phi_q_depends_on_coordinates_and_lengths(harness):
    _, _, inputs = harness
    coordinates = [i for i in inputs if i.startswith("x[")]
    parameters = [i for i in inputs if i.startswith("p[")]
    assert coordinates and parameters and "t" not in inputs


def test_stored_and_computed_phi_q_agree_and_other_points_compute_their_own(harness):
    _, _, inputs = harness
    coordinate = int(next(i for i in inputs if i.startswith("x["))[2:-1])
    parameter = int(next(i for i in inputs if i.startswith("p["))[2:-1])
    m = run(harness, coordinate, parameter)
    # the record is Phi_q (row-major) and the time
    np.testing.assert_allclose(m["stored"], m["computed"], rtol=1e-15, atol=1e-15)
    assert m["stored"][-1] == 0.01
    # a moved coordinate or a changed length: the check's own Phi_q, not the store
    np.testing.assert_array_equal(m["moved"], m["moved_computed"])
    assert not np.allclose(m["moved"], m["stored"], rtol=1e-6, atol=0)
    np.testing.assert_array_equal(m["parameter"], m["parameter_computed"])
    # a state Jacobian at another point in between leaves the evaluation's
    # Phi_q as it was
    np.testing.assert_allclose(m["after_jacobian"], m["computed"], rtol=1e-15, atol=1e-15)
    assert not np.allclose(m["parameter"], m["stored"], rtol=1e-6, atol=0)
    # the same point: the stored entries are the ones taken (doubled, so is the
    # record's Phi_q, its structural zeros aside)
    moving = np.abs(m["stored"][:-1]) > 0
    np.testing.assert_allclose(m["doubled"][:-1][moving], 2 * m["stored"][:-1][moving],
                               rtol=1e-15)
