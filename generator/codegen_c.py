"""C code of one model: the part of an FMU that differs between models.

Emits `model.c` implementing `ModelInfo` (runtime/model_interface.h), and
the model's exact Jacobian and directional derivative in a second file
(DERIVATIVES_FILE), compiled beside it.  One
common-subexpression pass per function; the temporaries are emitted in
stages around the numeric linear solves:

    stage 0: A and b                     (of x, t, p)  -> LU factor, solve z
    stage 1: the Jacobian blocks' entries (also of z), applied to every
             sensitivity column S_j in a loop           -> solve dz_j, same LU
    stage 2: derivatives dx, and dS_j/dt in a loop over j

The sensitivity systems are never expanded per design variable: each entry
of r_x, g_x, g_z, r_p, ... (sensitivity.JacobianBlocks) is one local, and
the code grows with the blocks' nonzeros.  No matrix is ever inverted
symbolically.  The output is a pure function of the model, so the same
model gives the same bytes.
"""
from __future__ import annotations

import sympy as sp
from sympy.printing.c import C99CodePrinter

from .elimination import minimum_degree_plan, threshold_lu_plan
from .schur_c import SchurSolve
from .visual import is_visual_output
from .sensitivity import Differentiator, SensitivitySystem, sparse_jacobian

__all__ = ["ccode", "generate_model_sources", "generate_model_meta_c"]

SINGULAR_PIVOT_TOLERANCE = 1e-14


def _repeated_squaring(b, e):
    """b**e (e >= 1) as C products by repeated squaring: the repeated factor
    is the same expression, which the compiler evaluates once (b**5 is three
    multiplications)."""
    if e == 1:
        return b
    half = _repeated_squaring(b, e // 2)
    return f"({half})*({half})" + (f"*{b}" if e % 2 else "")


class _Printer(C99CodePrinter):
    """C99 printer that writes integer powers as products (faster than pow)."""

    def _print_Pow(self, expr):
        base, exp = expr.base, expr.exp
        if exp.is_Integer and 2 <= abs(int(exp)) <= 4:
            b = self._print(base) if base.is_Atom else f"({self._print(base)})"
            prod = "*".join([b] * abs(int(exp)))
            return f"({prod})" if exp > 0 else f"(1.0/({prod}))"
        # up to 16 on a symbol or an array element (a quintic reference motion's
        # t**5: pow was a quarter of an evaluation of the double slider); a
        # compound base keeps pow rather than repeating its text
        if exp.is_Integer and 5 <= abs(int(exp)) <= 16 and (base.is_Atom or base.is_Indexed):
            prod = _repeated_squaring(self._print(base), abs(int(exp)))
            return f"({prod})" if exp > 0 else f"(1.0/({prod}))"
        if exp == -1:
            b = self._print(base) if base.is_Atom else f"({self._print(base)})"
            return f"(1.0/{b})"
        return super()._print_Pow(expr)

    def _print_NumberSymbol(self, expr):
        """pi, E, ...: a double literal; strict C99's math.h has no M_PI or M_E."""
        return repr(float(expr))

    _print_Pi = _print_Exp1 = _print_NumberSymbol


# no math.h macros (M_PI, M_SQRT2, M_LN2, ...): -std=c99 does not declare them
_printer = _Printer({"math_macros": {}})


def ccode(expr):
    """The C99 of a SymPy expression, as the generated model code writes it.

    Small integer powers become products (faster than pow), and pi and e
    become double literals (strict C99 has no M_PI).

    Parameters
    ----------
    expr : sympy.Expr
        The expression.

    Returns
    -------
    str
        Its C.

    Examples
    --------
    >>> import sympy as sp
    >>> x = sp.Symbol("x")
    >>> ccode(x**2 + sp.sin(x) / 3)
    '(x*x) + (1.0/3.0)*sin(x)'
    """
    return _printer.doprint(expr)


def _c_string(s):
    """A C string literal of any text, in plain ASCII: quotes and backslashes
    escaped, '?' too (no trigraph under -std=c99), and every other character
    outside printable ASCII (a newline, a control character, UTF-8 bytes) as
    three-digit octal escapes, which never run into the next character.

    >>> print(_c_string('pin\\n#error "x" ??/ \u00b0'))
    "pin\\012#error \\"x\\" \\?\\?/ \\302\\260"
    """
    out = []
    for byte in s.encode("utf-8"):
        char = chr(byte)
        if char in '"\\?':
            out.append("\\" + char)
        elif 0x20 <= byte < 0x7f:
            out.append(char)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _c_double(v):
    return repr(float(v))


class _SymbolMap:
    """Replaces model symbols by C array accesses (p[i], x[i], z[k], dz[..])."""

    def __init__(self, sens: SensitivitySystem):
        base = sens.base
        self.nz = len(base.unknowns)
        self.ns = len(sens.design_variables)
        subs = {}
        for i, p in enumerate(base.parameters):
            subs[p.symbol] = sp.Symbol(f"p[{i}]", real=True)
        for i, s in enumerate(sens.states):
            subs[s.symbol] = sp.Symbol(f"x[{i}]", real=True)
        for k, zk in enumerate(base.unknowns):
            subs[zk] = sp.Symbol(f"z[{k}]", real=True)
        for j, dz in enumerate(sens.unknown_sensitivities):
            for k, d in enumerate(dz):
                subs[d] = sp.Symbol(f"dz[{j * self.nz + k}]", real=True)
        subs[base.time] = sp.Symbol("t", real=True)
        self.subs = subs
        self._memo = {}
        self.level = {}
        for k in base.unknowns:
            self.level[subs[k]] = 1
        for dz in sens.unknown_sensitivities:
            for d in dz:
                self.level[subs[d]] = 2

    def __call__(self, expr):
        # remembered: the same equations and Jacobian entries are mapped for
        # every function that uses them
        out = self._memo.get(expr) if isinstance(expr, sp.Basic) else None
        if out is None:
            out = sp.sympify(expr).xreplace(self.subs)
            if isinstance(expr, sp.Basic):
                self._memo[expr] = out
        return out


def _cse(exprs, prefix):
    symbols = sp.numbered_symbols(prefix, real=True)
    return sp.cse(exprs, symbols=symbols, order="canonical")


def _emit_assignments(lines, replacements, indent="    "):
    for sym, value in replacements:
        lines.append(f"{indent}const double {sym} = {ccode(value)};")


class _DenseSolve:
    """A z = b by dense LU with partial pivoting (mass matrices, general KKT)."""

    def __init__(self, base, smap):
        self.nz = len(base.unknowns)
        self.name = base.system_matrix_name
        self.matrix_targets = [(f"A[{k}]", smap(e)) for k, e in enumerate(base.system_matrix)]

    def factor_lines(self):
        return [
            f"    info = dense_lu_factor({self.nz}, A, piv, {SINGULAR_PIVOT_TOLERANCE!r});",
            "    if (info >= 0) {",
            f'        ctx->log_error(ctx->instance, "the {self.name} is singular at '
            f't = %.17g: no pivot for %s; the configuration is singular or a '
            f'parameter makes it degenerate", t, unknown_names[info]);',
            "        return MODEL_ERROR;",
            "    }",
            self.solve("z"),
        ]

    def file_scope_lines(self):
        return []

    def solve(self, vector, columns=1):
        """Solve in place for `columns` vectors nz apart, starting at `vector`."""
        if columns == 1:
            return f"    dense_lu_solve({self.nz}, A, piv, {vector});"
        return (f"    for (int j = 0; j < {columns}; j++) "
                f"dense_lu_solve({self.nz}, A, piv, {vector} + j * {self.nz});")


def _linear_solver(base, smap):
    return SchurSolve(base, smap) if getattr(base, "kkt_blocks", None) else _DenseSolve(base, smap)


def _emit_workspace(L, nz, ns, extra=(), solver=None):
    L.append("    const double *p = ctx->p;")
    L.append(f"    double *A = ctx->work;                 /* {nz} x {nz}, row-major */")
    L.append(f"    double *z = ctx->work + {nz * nz};     /* solved unknowns */")
    L.append(f"    double *dz = ctx->work + {nz * nz + nz};  /* their sensitivities, {ns} columns */")
    offset = nz * nz + nz + nz * ns
    for name, size, comment in extra:
        L.append(f"    double *{name} = ctx->work + {offset};  /* {comment} */")
        offset += size
    L.append("    int *piv = ctx->iwork;")
    L.append("    int info;")
    L.append("    (void)p; (void)t; (void)dz; (void)info;")
    if solver is not None and hasattr(solver, "declarations"):
        L.extend(solver.declarations())
    return offset


def _emit_staged(L, stages, level):
    """Emit stages of assignments around numeric solves.

    `stages`: (comment, [(target, expr)], lines to emit after the stage).
    One CSE pass over all of them; a temporary is emitted in the first stage
    whose inputs it needs (`level`: symbol -> stage index where it exists)."""
    exprs = [e for _, targets, _ in stages for _, e in targets]
    rep, red = _cse(exprs, "w")
    by_level = {}
    for sym, value in rep:
        lv = max((level.get(x, 0) for x in value.free_symbols), default=0)
        level[sym] = lv
        by_level.setdefault(lv, []).append((sym, value))
    k = 0
    for stage, (comment, targets, after) in enumerate(stages):
        L.append(f"    /* stage {stage}: {comment} */")
        _emit_assignments(L, by_level.get(stage, []))
        for target, _ in targets:
            L.append(f"    {target} = {ccode(red[k])};")
            k += 1
        L.extend(after)
    # temporaries only needed past the last stage cannot exist: every level is a stage


# the second generated file: the exact state Jacobian and the directional
# derivative (build.py compiles it on its own, beside model.c)
DERIVATIVES_FILE = "model_derivatives.c"


def generate_model_sources(sens: SensitivitySystem, model_identifier: str, guid: str,
                           emit=None) -> dict:
    """The C sources of one model: model.c, and its derivatives in a second file.

    Unless the model is in minimal form (no generated Jacobian), the second
    file, DERIVATIVES_FILE, holds state_jacobian and directional_derivative:
    a separate translation unit, so that it compiles beside model.c and with
    its own flags.

    Parameters
    ----------
    sens : SensitivitySystem
        The model's equations with their sensitivities.
    model_identifier : str
        The FMU's model identifier.
    guid : str
        The GUID written into the code (generator/build.py passes a
        placeholder; the real one is in model_meta.c).
    emit : callable, optional
        emit(name, text) is called with each file as soon as it is complete,
        model.c first: the build compiles model.c while the derivatives are
        generated.

    Returns
    -------
    dict
        {file name: C source}, model.c first.
    """
    base = sens.base
    smap = _SymbolMap(sens)
    nz, ns = smap.nz, smap.ns
    nx = len(sens.fmu_states)
    reduced = sens.is_reduced
    full_suffix = "_full" if reduced else ""
    ny = len(sens.outputs)
    A = base.system_matrix
    n_work = nz * nz + nz + nz * ns
    L = []
    head = [f"/* Generated by codesign-fmi for model {base.name}: do not edit.",
            f" * {nx} states ({len(base.states)} model states, {ns} design variables),",
            f" * {nz} solved unknowns, {ny} outputs. */",
            "#include <math.h>",
            "#include <stddef.h>",
            "#include <stdint.h>",
            "#include <string.h>",
            '#include "model_interface.h"',
            ""]
    L.extend(head)

    # ---- tables -------------------------------------------------------
    def table(ctype, name, items, fmt, L=L):
        if not items:
            L.append(f"static const {ctype} {name}[1] = {{0}};")
            return
        L.append(f"static const {ctype} {name}[{len(items)}] = {{")
        for it in items:
            L.append(f"    {fmt(it)},")
        L.append("};")

    table("char *const", "parameter_names", [p.name for p in base.parameters], _c_string)
    table("double", "parameter_start", [p.value for p in base.parameters], _c_double)
    table("char *const", "state_names", [s.name for s in sens.fmu_states], _c_string)
    # GUID and state nominals live in model_meta.c (generate_model_meta_c): a probe
    # simulation may rescale the nominals without recompiling this file
    L.append("extern const char model_guid[];")
    L.append("extern const double model_state_nominals[];")
    table("char *const", "output_names", [o.name for o in sens.outputs], _c_string)
    table("char *const", "unknown_names", base.unknown_names, _c_string)
    if getattr(base, "kkt_blocks", None):
        table("char *const", "coordinate_names", [c.name for c in base.constraints.coordinates],
              _c_string)
    L.append("")

    # ---- parameter check ---------------------------------------------
    L.append("static int check_parameters(const ModelContext *ctx) {")
    L.append("    const double *p = ctx->p;")
    L.append("    int status = MODEL_OK;")
    L.append(f"    for (size_t i = 0; i < {len(base.parameters)}; i++) {{")
    L.append("        if (!isfinite(p[i])) {")
    L.append('            ctx->log_error(ctx->instance, "parameter %s = %g is not allowed: '
             'it must be a finite number", parameter_names[i], p[i]);')
    L.append("            status = MODEL_ERROR;")
    L.append("        }")
    L.append("    }")
    for i, p in enumerate(base.parameters):
        if p.positive:
            cond, rule = f"p[{i}] > 0", "it must be positive (> 0)"
        elif p.nonnegative:
            cond, rule = f"p[{i}] >= 0", "it must be >= 0"
        else:
            continue
        L.append(f"    if (isfinite(p[{i}]) && !({cond})) {{")
        L.append(f'        ctx->log_error(ctx->instance, "parameter {p.name} = %g is not allowed: '
                 f'{rule}", p[{i}]);')
        L.append("        status = MODEL_ERROR;")
        L.append("    }")
    L.append("    return status;")
    L.append("}")
    L.append("")

    # ---- initial state -------------------------------------------------
    cons = base.constraints
    if cons is not None:
        assembly_work, assembly_iwork, phi_q, sparse_lu = _emit_constraint_functions(
            L, sens, smap)
    else:
        assembly_work = assembly_iwork = 0
        sparse_lu = False
    # the maximal form checks at every accepted point that the mechanism did not
    # pass through a singular configuration since the last one
    crossing = cons is not None and not reduced and len(cons.phi) > 0
    solver = _linear_solver(base, smap)
    reuse = None
    if crossing:
        # past every other use of the workspace (evaluate's, the derivatives
        # file's, the assembly's and the check's own): evaluate's Phi_q
        offset = max(nz * nz + nz + nz * ns, _state_jacobian_work(nz, ns, len(base.states)),
                     _directional_work(nz, ns), assembly_work,
                     _crossing_scratch(len(cons.coordinates), len(cons.phi)))
        reuse = _PhiQReuse.of(solver, phi_q, len(cons.coordinates), smap, offset)
        if reuse is not None:
            n_work = max(n_work, offset + reuse.size)
        _emit_crossing_check(L, len(cons.coordinates), len(cons.phi), sorted(phi_q), reuse)
    t0 = sp.Symbol("t0", real=True)
    init = [smap(sp.sympify(s.initial).xreplace({base.time: t0})) for s in sens.states]
    init = [e.xreplace({sp.Symbol("t", real=True): t0}) for e in init]
    rep, red = _cse(init, "w")
    L.append(f"static int initial_state{full_suffix}(const ModelContext *ctx, double t0, double *x) {{")
    L.append("    const double *p = ctx->p;")
    L.append("    (void)p; (void)t0;")
    if cons is not None:
        L.append("    /* a guess from the model's initial-value expressions ... */")
    # most initial values (of sensitivities, velocities) are 0: one loop, then the others
    L.append(f"    for (int i = 0; i < {len(red)}; i++) x[i] = 0.0;")
    _emit_assignments(L, rep)
    for i, e in enumerate(red):
        if e != 0:
            L.append(f"    x[{i}] = {ccode(e)};")
    if crossing:
        L.append("    /* ... made consistent with the constraints; its orientation recorded */")
        L.append("    if (assemble_initial_state(ctx, &constraint_system, t0, x) != MODEL_OK)")
        L.append("        return MODEL_ERROR;")
        L.append("    record_orientation(ctx, t0, x);")
        L.append("    return MODEL_OK;")
    elif cons is not None:
        L.append("    /* ... made consistent with the constraints */")
        L.append("    return assemble_initial_state(ctx, &constraint_system, t0, x);")
    else:
        L.append("    return MODEL_OK;")
    L.append("}")
    L.append("")

    # ---- evaluate: derivatives (and outputs) ---------------------------
    L.extend(solver.file_scope_lines())
    factor = solver.factor_lines()
    a_b = solver.matrix_targets + [(f"z[{k}]", smap(e)) for k, e in enumerate(base.system_rhs)]
    blocks = _BlockCode(sens, smap)
    dx = [(f"dx[{i}]", smap(s.derivative)) for i, s in enumerate(base.states)]
    L.append(f"static int evaluate{full_suffix}(const ModelContext *ctx, double t, const double *x,")
    L.append("                    double *dx, double *y) {")
    _emit_workspace(L, nz, ns, solver=solver)
    kept = reuse.store_lines() if reuse is not None else []
    _emit_staged(L, [(f"{base.system_matrix_name} and right-hand side", a_b, kept + factor),
                     ("Jacobian blocks; sensitivity right-hand sides, same matrix",
                      blocks.targets(*blocks.SENSITIVITY_KEYS) if ns else [],
                      blocks.sensitivity_lines("x", "dz", solver)),
                     ("derivatives", dx, blocks.derivative_lines("x", "dz", "dx"))],
                 dict(smap.level))
    blocks.emit_outputs(L, "y")
    L.append("    return MODEL_OK;")
    L.append("}")
    L.append("")

    # ---- exact Jacobian of the model states, and directional derivatives --
    n_memory = _crossing_memory(len(cons.coordinates), len(cons.phi)) if crossing else 0
    if reduced:
        # the derivatives of the minimal form pass through a Newton solve: no
        # generated Jacobian (yet); importers fall back to finite differences
        jac_work = tangent_work = 0
        n_work, n_memory = _emit_minimal_form(L, sens, max(n_work, assembly_work,
                                                           nz * nz + nz + nz * ns), sparse_lu)
    else:
        # workspace of the derivatives file's functions (_emit_workspace: the
        # common part, then zx; tz and tdz)
        jac_work = _state_jacobian_work(nz, ns, len(base.states))
        tangent_work = _directional_work(nz, ns)
        L.append(f"/* in {DERIVATIVES_FILE} */")
        L.append(_STATE_JACOBIAN + ";")
        L.append(_DIRECTIONAL_DERIVATIVE + ";")
        L.append("")
    n_work = max(n_work, jac_work, tangent_work)

    L.append("const ModelInfo model_info = {")
    L.append(f"    {_c_string(model_identifier)},")
    L.append("    model_guid,")
    n_work = max(n_work, assembly_work, 1)
    n_iwork = max(nz, assembly_iwork, 1)
    L.append(f"    {len(base.parameters)}, {nx}, {ny}, {n_work}, {n_iwork},")
    L.append("    parameter_names, parameter_start, state_names, model_state_nominals, output_names,")
    L.append("    check_parameters, initial_state, evaluate,")
    n_model = len(base.kept_model_states())
    L.append(f"    {n_model}, {'NULL' if reduced else 'model_state_jacobian'}, "
             f"{'NULL' if reduced else 'model_directional_derivative'},")
    L.append(f"    {int(_depends_on_time(sens))},")
    L.append(f"    {n_memory}, {'accept' if reduced or crossing else 'NULL'}")
    L.append("};")
    files = {"model.c": "\n".join(L) + "\n"}
    if emit is not None:
        emit("model.c", files["model.c"])
    if not reduced:
        # the derivatives file: what its functions' error messages and solves use
        D = [line.replace("*/", f"\n * The exact state Jacobian and directional derivative. */")
             if k == 2 else line for k, line in enumerate(head)]
        table("char *const", "unknown_names", base.unknown_names, _c_string, D)
        if getattr(base, "kkt_blocks", None):
            table("char *const", "coordinate_names",
                  [c.name for c in base.constraints.coordinates], _c_string, D)
        D.append("")
        D.extend(solver.file_scope_lines())
        sizes = (_emit_state_jacobian(D, sens, smap, a_b, factor, solver, blocks),
                 _emit_directional_derivative(D, sens, smap, a_b, factor, solver, blocks))
        if sizes != (jac_work, tangent_work):
            raise AssertionError(f"workspace {sizes} != {(jac_work, tangent_work)}")
        files[DERIVATIVES_FILE] = "\n".join(D) + "\n"
        if emit is not None:
            emit(DERIVATIVES_FILE, files[DERIVATIVES_FILE])
    return files


_STATE_JACOBIAN = "int model_state_jacobian(const ModelContext *ctx, double t, const double *x, double *J)"
_DIRECTIONAL_DERIVATIVE = ("int model_directional_derivative(const ModelContext *ctx, double t, "
                           "const double *x,\n                                 const double *v, "
                           "double *dv, double *dy)")


def _depends_on_time(sens: SensitivitySystem) -> bool:
    """Whether the right-hand side depends on t explicitly (a prescribed motion,
    a reference): the Rosenbrock method then needs df/dt (solvers.c).  The model's
    own equations decide: a sensitivity equation is their derivative in p, which
    has t only where they have."""
    base, t = sens.base, sens.base.time
    exprs = [s.derivative for s in base.states] + list(base.system_matrix) + list(base.system_rhs)
    return any(sp.sympify(e).has(t) for e in exprs)


def generate_model_meta_c(guid, nominals) -> str:
    """The small generated file with the GUID and the state nominals (model_meta.c).

    Kept apart from model.c so that a change of nominals (a probe) recompiles
    only this file.

    Parameters
    ----------
    guid : str
        The FMU's GUID.
    nominals : list of float
        The nominal of each FMU state.

    Returns
    -------
    str
        The C source.
    """
    L = ["/* Generated by codesign-fmi: the GUID and the state nominals of the model. */",
         # for the link names (fmi2_prefix.h: FMI2_FUNCTION_PREFIX)
         '#include "model_interface.h"',
         f"const char model_guid[] = {_c_string(guid)};",
         f"const double model_state_nominals[{max(len(nominals), 1)}] = {{"]
    L += [f"    {_c_double(v)}," for v in nominals] or ["    1.0,"]
    L.append("};")
    return "\n".join(L) + "\n"


def _directional(expr, symbols, directions, diff):
    """sum_i d expr / d symbols_i * directions_i, skipping absent symbols
    (diff: a sensitivity.Differentiator)."""
    expr = sp.sympify(expr)
    present = expr.free_symbols
    return sp.Add(*[diff(expr, s) * d for s, d in zip(symbols, directions) if s in present])


def _emit_state_jacobian(L, sens: SensitivitySystem, smap, a_b, factor, solver, blocks):
    """J = dg/dx of the model states (no sensitivity states): every diagonal
    block of the sensitivity system's Jacobian is this matrix (Rosenbrock).
    Column i: A zx_i = -r_x e_i, then J e_i = g_x e_i + g_z zx_i."""
    base = sens.base
    nb, nz, ns = len(base.states), len(base.unknowns), len(sens.design_variables)
    lines = [f"    for (int i = 0; i < {nz * nb}; i++) zx[i] = 0.0;"]
    lines += [f"    zx[{c * nz + r}] = -{name};" for r, c, name in blocks.names("rx")]
    lines.append(solver.solve("zx", nb))
    lines.append(f"    for (int i = 0; i < {nb * nb}; i++) J[i] = 0.0;")
    lines += [f"    J[{r * nb + c}] = {name};" for r, c, name in blocks.names("gx")]
    rows = _row_sums(blocks.names("gz"), "col")
    if rows:
        lines.append(f"    for (int i = 0; i < {nb}; i++) {{")
        lines.append(f"        const double *col = zx + (size_t){nz} * i;")
        lines += [f"        J[{r * nb} + i] += {terms};" for r, terms in rows.items()]
        lines.append("    }")
    L.append(_STATE_JACOBIAN + " {")
    size = _emit_workspace(L, nz, ns, [("zx", nz * nb, f"dz/dx, {nb} columns")], solver)
    _emit_staged(L, [("system matrix and right-hand side", a_b, factor),
                     ("the Jacobian blocks; dz/dx by the same factorization, then J",
                      blocks.targets("rx", "gx", "gz"), lines)], dict(smap.level))
    L.append("    return MODEL_OK;")
    L.append("}")
    L.append("")
    return size


def _emit_directional_derivative(L, sens: SensitivitySystem, smap, a_b, factor, solver, blocks):
    """dv = (d f / d x) v and dy = (d h / d x) v for the whole state vector,
    sensitivity states included (fmi2GetDirectionalDerivative with the states
    as knowns).  Forward mode through the solves.  With the blocks E_x, E_z,
    E_p of E = (r, g, h) (sensitivity.JacobianBlocks) and K the derivative of
    each of their entries along e = (v_0 on the model states, tz on z):

        A tz    = -r_x v_0,                     dv_0 = g_x v_0 + g_z tz
        A tdz_j = -(K_rx S_j + K_rz dz_j + r_x v_j + K_rp e_j)
        dv_j    = K_gx S_j + K_gz dz_j + g_x v_j + g_z tdz_j + K_gp e_j

    (v_j, S_j: column j of v and of the sensitivity states), so each entry is
    differentiated once, not the expanded sensitivity system a second time."""
    base = sens.base
    nb, nz, ns = len(base.states), len(base.unknowns), len(sens.design_variables)
    level = dict(smap.level)
    tz = [sp.Symbol(f"tz[{k}]", real=True) for k in range(nz)]
    for sym in tz:
        level[sym] = 3
    if ns:
        blocks.add_tangents([sp.Symbol(f"v[{i}]", real=True) for i in range(nb)], tz)
    rx_v = _row_sums(blocks.names("rx"), "v")
    tz_lines = [f"    tz[{r}] = {_negated(rx_v.get(r))};" for r in range(nz)]
    tz_lines.append(solver.solve("tz"))
    dv_lines = [f"    dv[{r}] = {t};" for r, t in
                _sum_rows(nb, _row_sums(blocks.names("gx"), "v"),
                          _row_sums(blocks.names("gz"), "tz")).items()]
    tdz_lines = []
    if ns:
        rows = _sum_rows(nz, _row_sums(blocks.names("Krx"), "S"),
                         _row_sums(blocks.names("Krz"), "d"), _row_sums(blocks.names("rx"), "vj"),
                         empty=None)
        tdz_lines += _column_loop(ns, [("S", "x", nb, 1), ("d", "dz", nz, 0), ("vj", "v", nb, 1),
                                       ("o", "tdz", nz, 0)],
                                  [f"o[{r}] = {_negated(t)};" for r, t in rows.items()])
        tdz_lines += [f"    tdz[{c * nz + r}] -= {name};" for r, c, name in blocks.names("Krp")]
        tdz_lines.append(solver.solve("tdz", ns))
        rows = _sum_rows(nb, _row_sums(blocks.names("Kgx"), "S"),
                         _row_sums(blocks.names("Kgz"), "d"), _row_sums(blocks.names("gx"), "vj"),
                         _row_sums(blocks.names("gz"), "td"))
        dv_lines += _column_loop(ns, [("S", "x", nb, 1), ("d", "dz", nz, 0), ("vj", "v", nb, 1),
                                      ("td", "tdz", nz, 0), ("o", "dv", nb, 1)],
                                 [f"o[{r}] = {t};" for r, t in rows.items()])
        dv_lines += [f"    dv[{(c + 1) * nb + r}] += {name};" for r, c, name in blocks.names("Kgp")]
    L.append(_DIRECTIONAL_DERIVATIVE + " {")
    size = _emit_workspace(L, nz, ns, [("tz", nz, "dz/dx v"), ("tdz", nz * ns, "d(dz_j)/dx v")],
                           solver)
    tangents = ["Krx", "Krz", "Krp", "Kgx", "Kgz", "Kgp"] if ns else []
    _emit_staged(L, [("system matrix and right-hand side", a_b, factor),
                     ("Jacobian blocks; sensitivity right-hand sides, same matrix",
                      blocks.targets(*(blocks.SENSITIVITY_KEYS if ns else ("rx", "gx", "gz"))),
                      blocks.sensitivity_lines("x", "dz", solver)),
                     ("tangent of the solved unknowns", [], tz_lines),
                     ("the blocks' derivatives along (v_0, tz); tangent of the sensitivities' "
                      "unknowns", blocks.targets(*tangents), tdz_lines),
                     ("directional derivative of the right-hand side", [], dv_lines)], level)
    blocks.emit_output_tangents(L, "dy")
    L.append("    return MODEL_OK;")
    L.append("}")
    L.append("")
    return size


def _state_jacobian_work(nz, ns, nb):
    """Workspace of model_state_jacobian (_emit_workspace's part, then zx)."""
    return nz * nz + nz + nz * ns + nz * nb


def _directional_work(nz, ns):
    """Workspace of model_directional_derivative (_emit_workspace's part, tz, tdz)."""
    return nz * nz + nz + nz * ns + nz + nz * ns


def _crossing_scratch(n, m):
    """Workspace of accept: Phi, Phi_q (m x n) and C (m x m)."""
    return m + m * n + m * m


class _PhiQReuse:
    """Phi_q of the last evaluation, kept for the crossing check.

    An accepted point is the point of the solver's last evaluation (the
    Runge-Kutta methods' last stage, the Adams corrector's evaluation), and
    evaluate has just computed Phi_q there for the KKT system: accept takes
    it instead of computing it again (constraint_phi and its sines and
    cosines, half of the check).  evaluate stores a mark (1.0, in case the
    workspace starts zeroed), the inputs Phi_q's entries depend on (t, the
    coordinates and parameters they use) and the entries; accept uses them
    only if every input is the same bit for bit as its own, and else calls
    constraint_phi, so the check is what it was whatever called evaluate
    last (a Jacobian, outputs, a restored state, another point).  Built only
    where the KKT system's Phi_q is the constraint functions' entry for entry
    (the same SymPy expressions), which holds for the Schur-complement solve
    of the maximal multibody form.
    """

    def __init__(self, offset, inputs, entries):
        self.offset = offset
        self.inputs = inputs          # C names of Phi_q's inputs: t, x[i], p[i]
        self.entries = entries        # [(index in Phi_q row-major, index in Phi)]
        self.size = 1 + len(inputs) + len(entries)

    @classmethod
    def of(cls, solver, phi_q, n, smap, offset):
        """The reuse for this model, or None where the KKT system's Phi_q is not
        the constraint functions' one, `phi_q` ({(row, column): entry}, n
        coordinates): a dense KKT solve, other expressions."""
        if not isinstance(solver, SchurSolve):
            return None
        order = solver.plan.order
        entries, inputs = [], set()
        for position, (k, col, value) in enumerate(solver.phi):
            row = order[k]
            if phi_q.get((row, col)) != value:
                return None
            entries.append((row * n + col, position))
            inputs |= smap(value).free_symbols
        if len(entries) != len(phi_q):
            return None
        names = sorted((str(v) for v in inputs),
                       key=lambda s: (s[0], int(s[2:-1]) if "[" in s else -1))
        return cls(offset, names, entries)

    def store_lines(self):
        """evaluate's C: the mark, the inputs and Phi_q's entries (Phi)."""
        first = 1 + len(self.inputs)
        lines = ["    /* Phi_q here, for the crossing check at an accepted point (accept) */",
                 f"    ctx->work[{self.offset}] = 1.0;"]
        lines += [f"    ctx->work[{self.offset + 1 + i}] = {name};"
                  for i, name in enumerate(self.inputs)]
        lines.append(f"    for (int k = 0; k < {len(self.entries)}; k++) "
                     f"ctx->work[{self.offset + first} + k] = Phi[k];")
        return lines

    def take_lines(self, m, n):
        """accept's C: Phi_q from evaluate's store if its inputs are the same,
        else from constraint_phi."""
        first = self.offset + 1 + len(self.inputs)
        same = " &&\n        ".join(
            [f"seen[0] == 1.0"] + [f"same_bits(seen[{1 + i}], {name})"
                                   for i, name in enumerate(self.inputs)])
        lines = [f"    const double *seen = ctx->work + {self.offset};   "
                 "/* evaluate's Phi_q at its last point */",
                 f"    if ({same}) {{",
                 f"        for (int k = 0; k < {m * n}; k++) phi_q[k] = 0.0;"]
        lines += [f"        phi_q[{dense}] = seen[{first - self.offset + k}];"
                  for dense, k in self.entries]
        lines += ["    } else {",
                  "        constraint_phi(p, t, x, phi, phi_q);",
                  "    }"]
        return lines


def _crossing_memory(n, m):
    """Model memory of the crossing check: Phi_q (m x n) at the last accepted
    point, and its time."""
    return m * n + 1


def _crossing_products(n, m, pattern):
    """The C statements of C = Phi_q(t) Phi_q(t0)^T (m x m, Phi_q m x n with the
    structural nonzeros `pattern`) as sums over the columns rows i and j share,
    in increasing column order: the values of a loop over Phi_q(t)'s nonzeros
    (a product with a structural zero adds a zero), without its branches and
    strided reads, which were most of the check's cost at every accepted step
    (chain N = 8)."""
    columns = {}
    for r, c in pattern:
        columns.setdefault(r, set()).add(c)
    lines = []
    for i in range(m):
        for j in range(m):
            shared = sorted(columns.get(i, set()) & columns.get(j, set()))
            if shared:
                terms = " + ".join(f"phi_q[{i * n + c}]*old[{j * n + c}]" for c in shared)
                lines.append(f"    C[{i * m + j}] = {terms};")
    return lines


# the crossing check's LU without pivoting: a pivot below this share of its
# diagonal (or not positive) hands the decision to the pivoted LU
CROSSING_PIVOT_SHARE = 1e-3
# ... and above this many elimination updates on C's pattern (a dense C of
# about 30 constraints) the unpivoted LU is not written out
CROSSING_MAX_UPDATES = 4000


def _crossing_elimination(m, pattern):
    """The statements of an LU of C without pivoting, in place, on C's
    pattern (rows sharing a column of Phi_q) and its fill, that return 0 as
    soon as a pivot is not above CROSSING_PIVOT_SHARE of its original
    diagonal's size (so not positive either); None if a diagonal entry is
    structurally zero or the elimination is larger than
    CROSSING_MAX_UPDATES.  The rows and columns are taken in a minimum-degree
    order of C's (symmetric) pattern, which leaves det C as it is: on the
    loader 379 updates instead of the natural order's 903."""
    columns = {}
    for r, c in pattern:
        columns.setdefault(r, set()).add(c)
    coupled = {(i, j) for i in range(m) for j in range(m)
               if columns.get(i, set()) & columns.get(j, set())}
    if any((k, k) not in coupled for k in range(m)):
        return None
    # C's pattern is symmetric, so its LU's fill is the Cholesky fill the plan
    # gives: column k of L and row k of U are nonzero in the same positions
    plan = minimum_degree_plan(m, coupled)
    order = plan.order
    if sum(len(c) ** 2 for c in plan.columns) > CROSSING_MAX_UPDATES:
        return None

    def at(i, j):   # entry (i, j) of the reordered C, in C's storage
        return f"C[{order[i] * m + order[j]}]"
    lines = [f"    const double diagonal[{m}] = {{"
             + ", ".join(at(k, k) for k in range(m)) + "};", "    double l;"]
    for k, nonzero in enumerate(plan.columns):
        lines.append(f"    if (!({at(k, k)} > {CROSSING_PIVOT_SHARE!r} * fabs(diagonal[{k}]))) "
                     f"return 0;")
        for i in nonzero:
            lines.append(f"    l = {at(i, k)} / {at(k, k)};")
            lines += [f"    {at(i, j)} -= l * {at(k, j)};" for j in nonzero]
    return lines


def _emit_crossing_check(L, n, m, pattern, reuse=None):
    """accept() of the maximal multibody form: a singular configuration, where
    Phi_q loses rank, can lie between two evaluations of the derivatives, which
    then never see it (the KKT condition check fires only close to it: an
    integrator's large step passes a parallelogram four-bar's collinear pose).
    Passing through it turns the orientation of Phi_q's row space: det(Phi_q(t1)
    Phi_q(t0)^T) changes sign between accepted points t0, t1 exactly then
    (passing close does not), so a negative or vanishing determinant is an
    error.  Phi_q(t0) is model memory (part of the FMU state); the scratch is
    assemble_initial_state's.  With `reuse` (_PhiQReuse), Phi_q(t1) is the last
    evaluation's where that was at t1."""
    L.append(f"/* crossing check: memory = Phi_q ({m} x {n}) at the last accepted point, "
             f"then its time */")
    L.append("static void record_orientation(const ModelContext *ctx, double t, const double *x) {")
    L.append(f"    double *phi = ctx->work, *phi_q = phi + {m};")
    L.append("    constraint_phi(ctx->p, t, x, phi, phi_q);")
    L.append(f"    for (int i = 0; i < {m * n}; i++) ctx->memory[i] = phi_q[i];")
    L.append(f"    ctx->memory[{m * n}] = t;")
    if reuse is not None:   # defined even where the workspace is not zeroed
        L.append(f"    ctx->work[{reuse.offset}] = 0.0;   /* no Phi_q of evaluate's kept yet */")
    L.append("}")
    L.append("")
    L.append("/* C = Phi_q(t) Phi_q(t0)^T over the structural nonzeros the rows share */")
    L.append("static void orientation_product(const double *phi_q, const double *old, "
             "double *C) {")
    L.append(f"    for (int k = 0; k < {m * m}; k++) C[k] = 0.0;")
    L.extend(_crossing_products(n, m, pattern))
    L.append("}")
    L.append("")
    elimination = _crossing_elimination(m, pattern)
    if elimination is not None:
        L.append("/* 1 if det C > 0 for certain: for a step's motion C is near Phi_q Phi_q^T,")
        L.append(" * symmetric positive definite, and its LU without pivoting (on C's pattern,")
        L.append(" * in place) has positive pivots, none small against its diagonal; 0 leaves")
        L.append(" * the decision (and the message) to the pivoted LU */")
        L.append("static int orientation_kept(double *C) {")
        L.extend(elimination)
        L.append("    return 1;")
        L.append("}")
        L.append("")
    if reuse is not None:
        L.append("/* a == b bit for bit (a sign of zero or a NaN included) */")
        L.append("static int same_bits(double a, double b) {")
        L.append("    uint64_t u, v;")
        L.append("    memcpy(&u, &a, sizeof u);")
        L.append("    memcpy(&v, &b, sizeof v);")
        L.append("    return u == v;")
        L.append("}")
        L.append("")
    L.append("static int accept(const ModelContext *ctx, double t, const double *x) {")
    L.append("    const double *p = ctx->p;")
    L.append(f"    double *phi = ctx->work, *phi_q = phi + {m}, *C = phi_q + {m * n};")
    L.append("    const double *old = ctx->memory;")
    L.append(f"    int *piv = ctx->iwork, *row = piv + {m}, info, negative = 0, worst = 0;")
    if reuse is not None:
        L.extend(reuse.take_lines(m, n))
    else:
        L.append("    constraint_phi(p, t, x, phi, phi_q);")
    L.append("    orientation_product(phi_q, old, C);")
    if elimination is not None:
        L.append("    if (orientation_kept(C)) {   /* the usual case */")
        L.append(f"        for (int k = 0; k < {m * n}; k++) ctx->memory[k] = phi_q[k];")
        L.append(f"        ctx->memory[{m * n}] = t;")
        L.append("        return MODEL_OK;")
        L.append("    }")
        L.append("    orientation_product(phi_q, old, C);   /* overwritten by the LU */")
    L.append(f"    info = dense_lu_factor({m}, C, piv, 0.0);")
    L.append(f"    for (int k = 0; k < {m}; k++) row[k] = k;   /* which constraint row is where */")
    L.append(f"    for (int k = 0; k < (info < 0 ? {m} : info + 1); k++) {{")
    L.append("        int r = row[k]; row[k] = row[piv[k]]; row[piv[k]] = r;")
    L.append("    }")
    L.append("    if (info < 0) {   /* the sign of det C: of the pivots and the interchanges */")
    L.append(f"        for (int k = 0; k < {m}; k++) {{")
    L.append(f"            if (C[k * {m} + k] < 0.0) negative = !negative;")
    L.append("            if (piv[k] != k) negative = !negative;")
    L.append(f"            if (fabs(C[k * {m} + k]) < fabs(C[worst * {m} + worst])) worst = k;")
    L.append("        }")
    L.append("    } else {")
    L.append("        worst = info;")
    L.append("    }")
    L.append("    if (info >= 0 || negative) {")
    L.append('        ctx->log_error(ctx->instance, "the mechanism passed through a singular '
             'configuration between t = %.17g and t = %.17g (the constraint Jacobian turned '
             'over; most involved: %s): the KKT matrix is singular there and the motion past '
             f'it is not determined by the model", old[{m * n}], t, '
             'constraint_row_labels[row[worst]]);')
    L.append("        return MODEL_ERROR;")
    L.append("    }")
    L.append(f"    for (int k = 0; k < {m * n}; k++) ctx->memory[k] = phi_q[k];")
    L.append(f"    ctx->memory[{m * n}] = t;")
    L.append("    return MODEL_OK;")
    L.append("}")
    L.append("")


def _row_sums(entries, vector):
    """{row: "a*vector[c] + b*vector[c'] ..."} of [(row, column, C name)]."""
    out = {}
    for r, c, name in entries:
        out.setdefault(r, []).append(f"{name}*{vector}[{c}]")
    return {r: " + ".join(terms) for r, terms in out.items()}


def _sum_rows(size, *row_sums, empty="0.0"):
    """Rows 0 .. size-1 of the sum of several _row_sums (`empty` where all are)."""
    return {r: " + ".join(rs[r] for rs in row_sums if r in rs) or empty for r in range(size)}


def _negated(terms):
    return f"-({terms})" if terms else "0.0"


# a loop over the design variables with a short body is written out column by
# column: with constant offsets the compiler schedules across columns (rolled,
# the Lagrangian double slider's evaluation took 706 instead of 633 instructions)
UNROLL_STATEMENTS = 256


def _column_loop(ns, pointers, body, indent="    "):
    """For each design variable j, the pointers [(name, array, stride, block
    offset)], name = array + stride * (j + offset) ('o' is written, the others
    read), then `body`, statements on them."""
    if not ns or not body:
        return []
    text = "\n".join(body)
    used = [p for p in pointers if f"{p[0]}[" in text]

    def declarations(j):
        return [f"{'' if name == 'o' else 'const '}double *{name} = {array} + "
                f"{stride * (j + offset) if isinstance(j, int) else f'(size_t){stride} * ({j} + {offset})'};"
                for name, array, stride, offset in used]

    inner = indent + "    "
    if ns * len(body) <= UNROLL_STATEMENTS:
        out = []
        for j in range(ns):
            out += [indent + "{"] + [inner + d for d in declarations(j)] + [inner + b for b in body]
            out.append(indent + "}")
        return out
    return ([f"{indent}for (int j = 0; j < {ns}; j++) {{"] + [inner + d for d in declarations("j")]
            + [inner + b for b in body] + [indent + "}"])


class _BlockCode:
    """The C of the Jacobian blocks (sensitivity.JacobianBlocks): each
    structural nonzero becomes one named local (`rx_12`: entry 12 of d r / d x),
    and the sensitivity systems apply them to every column S_j in a loop, so
    the code grows with the blocks' nonzeros, not with them times the design
    variables."""

    SENSITIVITY_KEYS = ("rx", "rp", "gx", "gz", "gp")

    def __init__(self, sens: SensitivitySystem, smap):
        self.sens, self.smap = sens, smap
        b = sens.blocks
        self.nb, self.nz, self.nd = b.nb, b.nz, b.nd
        self.ns = len(sens.design_variables)
        self.entries = {part + block: b.entries(block, part)
                        for block in ("x", "z", "p") for part in ("r", "g", "h")}

    def names(self, key):
        """[(row, column, C name)] of block `key` ('rx', 'gz', 'Krx', ...)."""
        return [(r, c, f"{key}_{n}") for n, (r, c, _) in enumerate(self.entries[key])]

    def targets(self, *keys):
        """The blocks' entries as declarations for _emit_staged."""
        return [(f"const double {key}_{n}", self.smap(e))
                for key in keys for n, (_, _, e) in enumerate(self.entries[key])]

    def add_tangents(self, v0, tz):
        """Blocks 'K<key>': each entry's derivative along v0 (on the model
        states) and tz (on the solved unknowns)."""
        x = self.sens.base.state_symbols
        z = list(self.sens.base.unknowns)
        diff = Differentiator()
        for key in [k for k in self.entries if not k.startswith("K")]:
            tangents = []
            for r, c, e in self.entries[key]:
                d = _directional(e, x, v0, diff) + _directional(e, z, tz, diff)
                if d != 0:
                    tangents.append((r, c, d))
            self.entries["K" + key] = tangents

    def sensitivity_lines(self, x, dz, solver):
        """A dz_j = -(r_x S_j + r_p e_j), solved; S_j at x + nb (j + 1)."""
        if not self.ns:
            return []
        nb, nz = self.nb, self.nz
        rows = _row_sums(self.names("rx"), "S")
        L = _column_loop(self.ns, [("S", x, nb, 1), ("o", dz, nz, 0)],
                         [f"o[{r}] = {_negated(rows.get(r))};" for r in range(nz)])
        L += [f"    {dz}[{c * nz + r}] -= {name};" for r, c, name in self.names("rp")]
        return L + [solver.solve(dz, self.ns)]

    def derivative_lines(self, x, dz, dx):
        """dS_j/dt = g_x S_j + g_z dz_j + g_p e_j."""
        if not self.ns:
            return []
        nb, nz = self.nb, self.nz
        rows = _sum_rows(nb, _row_sums(self.names("gx"), "S"), _row_sums(self.names("gz"), "d"))
        L = _column_loop(self.ns, [("S", x, nb, 1), ("d", dz, nz, 0), ("o", dx, nb, 1)],
                         [f"o[{r}] = {t};" for r, t in rows.items()])
        return L + [f"    {dx}[{(c + 1) * nb + r}] += {name};" for r, c, name in self.names("gp")]

    def _sensitivity_output_lines(self, target, rows, add_key, pointers):
        """target[n_outputs + j nd + i], i < nd: the sensitivities of the
        differentiated outputs, from `rows` in the column loop, plus `add_key`."""
        n0 = len(self.sens.base.outputs)
        L = _column_loop(self.ns, pointers + [("o", f"{target} + {n0}", self.nd, 0)], [f"o[{r}] = {t};" for r, t in rows.items()],
                         indent="        ")
        return L + [f"        {target}[{n0 + c * self.nd + r}] += {name};"
                    for r, c, name in self.names(add_key)]

    def _emit_declared(self, L, keys, exprs, prefix):
        """One CSE pass over `exprs` and the entries of `keys`: returns the
        reduced exprs after emitting the temporaries and the entries."""
        extra = self.targets(*keys)
        rep, red = _cse(exprs + [e for _, e in extra], prefix)
        _emit_assignments(L, rep, indent="        ")
        for (decl, _), e in zip(extra, red[len(exprs):]):
            L.append(f"        {decl} = {ccode(e)};")
        return red[:len(exprs)]

    def emit_outputs(self, L, target):
        """y: the outputs and their sensitivities, with their own CSE pass:
        outputs are read far less often than derivatives are evaluated."""
        outputs = self.sens.base.outputs
        if not outputs:
            L.append(f"    (void){target};")
            return
        sensitivities = bool(self.ns and self.nd)
        L.append(f"    if ({target} != NULL) {{")
        # the drawing's points (generator/visual.py) in a CSE pass of their own: the
        # other outputs' code is the same with and without them, to the bit
        drawn = [(i, o) for i, o in enumerate(outputs) if is_visual_output(o.name)]
        kept = [(i, o) for i, o in enumerate(outputs) if not is_visual_output(o.name)]
        red = self._emit_declared(L, ["hx", "hz", "hp"] if sensitivities else [],
                                  [self.smap(o.expr) for _, o in kept], "v")
        for (i, _), e in zip(kept, red):
            L.append(f"        {target}[{i}] = {ccode(e)};")
        if drawn:
            rep, red = _cse([self.smap(o.expr) for _, o in drawn], "vis")
            _emit_assignments(L, rep, indent="        ")
            for (i, _), e in zip(drawn, red):
                L.append(f"        {target}[{i}] = {ccode(e)};")
        if sensitivities:
            rows = _sum_rows(self.nd, _row_sums(self.names("hx"), "S"),
                             _row_sums(self.names("hz"), "d"))
            L += self._sensitivity_output_lines(target, rows, "hp",
                                                [("S", "x", self.nb, 1), ("d", "dz", self.nz, 0)])
        L.append("    }")

    def _emit_visual_tangents(self, L, target, outputs):
        """dy of the drawing's outputs (generator/visual.py): positions of the model
        states alone, so their own gradient along v, in a CSE pass of their own;
        they have no sensitivity outputs, hence no rows in the blocks."""
        states = [s.symbol for s in self.sens.base.states]
        drawn = [(k, o) for k, o in enumerate(outputs) if is_visual_output(o.name)]
        gradients = [[(i, g) for i, g in ((i, sp.diff(o.expr, x)) for i, x in enumerate(states))
                      if g != 0] for _, o in drawn]
        rep, red = _cse([self.smap(g) for row in gradients for _, g in row], "visd")
        _emit_assignments(L, rep, indent="        ")
        entries = iter(red)
        for (k, _), row in zip(drawn, gradients):
            terms = " + ".join(f"({ccode(next(entries))})*v[{i}]" for i, _ in row)
            L.append(f"        {target}[{k}] = {terms or '0.0'};")

    def emit_output_tangents(self, L, target):
        """dy: the outputs' directional derivative (NAN where an output is not
        differentiable: a norm where it vanishes, which the FMI layer reports)."""
        outputs = self.sens.base.outputs
        if not outputs:
            L.append(f"    (void){target};")
            return
        L.append(f"    if ({target} != NULL) {{")
        if self.nd:
            self._emit_declared(L, ["hx", "hz"] + (["Khx", "Khz", "Khp"] if self.ns else []), [], "u")
        base_rows = _sum_rows(self.nd, _row_sums(self.names("hx"), "v"),
                              _row_sums(self.names("hz"), "tz"))
        row = iter(range(self.nd))
        for k, o in enumerate(outputs):
            if not is_visual_output(o.name):
                L.append(f"        {target}[{k}] = {base_rows[next(row)] if o.differentiate else 'NAN'};")
        self._emit_visual_tangents(L, target, outputs)
        if self.ns and self.nd:
            rows = _sum_rows(self.nd, _row_sums(self.names("Khx"), "S"),
                             _row_sums(self.names("Khz"), "d"), _row_sums(self.names("hx"), "vj"),
                             _row_sums(self.names("hz"), "td"))
            L += self._sensitivity_output_lines(
                target, rows, "Khp", [("S", "x", self.nb, 1), ("d", "dz", self.nz, 0),
                                      ("vj", "v", self.nb, 1), ("td", "tdz", self.nz, 0)])
        L.append("    }")


def _emit_constraint_functions(L, sens: SensitivitySystem, smap):
    """Phi, Phi_q, the velocity constraints and their sensitivities, for
    assemble_initial_state (runtime/assembly.c).  Returns the scratch sizes,
    Phi_q's structural nonzeros {(row, column): entry} and whether the sparse
    LU of its dependent columns was written (_emit_dependent_lu)."""
    base = sens.base
    cons = base.constraints
    t = base.time
    q = sp.Matrix(cons.coordinates)
    dq = sp.Matrix(cons.velocities)
    n, m, ns, nb = len(q), len(cons.phi), len(sens.design_variables), len(base.states)
    phi = list(cons.phi)
    # Phi_q and psi = Phi_q dq + Phi_t, their q- and p-derivatives: structural nonzeros
    diff = Differentiator()
    phi_q = sparse_jacobian(phi, list(q), diff)
    psi = [sp.Add(*[e * dq[k] for (r, k), e in phi_q.items() if r == i]) + sp.diff(phi[i], t)
           for i in range(m)]
    design = [d.symbol for d in sens.design_variables]
    entries = {"pq": phi_q, "vq": sparse_jacobian(psi, list(q), diff),
               "pp": sparse_jacobian(phi, design, diff), "vp": sparse_jacobian(psi, design, diff)}

    def names(key):
        return [(r, c, f"{key}_{k}") for k, (r, c) in enumerate(entries[key])]

    def function(name, signature, targets, before=(), after=()):
        rep, red = _cse([smap(e) for _, e in targets], "w")
        L.append(f"static void {name}({signature}) {{")
        L.append("    (void)p; (void)t; (void)x;")
        L.extend(before)
        _emit_assignments(L, rep)
        for (target, _), e in zip(targets, red):
            L.append(f"    {target} = {ccode(e)};")
        L.extend(after)
        L.append("}")
        L.append("")

    def declared(*keys):
        if not ns:
            return []
        return [(f"const double {key}_{k}", e) for key in keys
                for k, e in enumerate(entries[key].values())]

    sig = "const double *p, double t, const double *x, double *"
    function("constraint_phi", sig + "phi, double *phi_q",
             [(f"phi[{i}]", phi[i]) for i in range(m)]
             + [(f"phi_q[{r * n + c}]", e) for (r, c), e in phi_q.items()],
             before=[f"    for (int i = 0; i < {m * n}; i++) phi_q[i] = 0.0;"])
    function("constraint_velocity", sig + "psi", [(f"psi[{i}]", psi[i]) for i in range(m)])
    # per design variable j: out[j m + i] = Phi_q S_j + Phi_p e_j (positions), and
    # psi_q S_j + Phi_q dS_j + psi_p e_j (velocities), S_j, dS_j from block j of x
    rows = _row_sums(names("pq"), "S")
    function("constraint_position_sensitivity", sig + "out", declared("pq", "pp"), after=(
        _column_loop(ns, [("S", "x", nb, 1), ("o", "out", m, 0)],
                     [f"o[{i}] = {rows.get(i, '0.0')};" for i in range(m)])
        + [f"    out[{c * m + r}] += {name};" for r, c, name in names("pp")]))
    rows = _sum_rows(m, _row_sums(names("vq"), "S"), _row_sums(names("pq"), "Sv"))
    function("constraint_velocity_sensitivity", sig + "out", declared("vq", "pq", "vp"), after=(
        _column_loop(ns, [("S", "x", nb, 1), ("Sv", f"x + {n}", nb, 1), ("o", "out", m, 0)],
                     [f"o[{i}] = {t};" for i, t in rows.items()])
        + [f"    out[{c * m + r}] += {name};" for r, c, name in names("vp")]))
    labels = cons.row_labels or ["(none)"]
    L.append(f"static const char *const constraint_row_labels[{len(labels)}] = {{")
    for lab in labels:
        L.append(f"    {_c_string(lab)},")
    L.append("};")
    if cons.independent is not None:
        ind = cons.independent or [0]
        L.append(f"static const int independent_coordinates[{len(ind)}] = "
                 f"{{{', '.join(str(i) for i in ind)}}};")
    given = any(cons.given_velocities)
    if given:   # initial velocities the model gives (body(initial_velocity=...))
        L.append(f"static const int given_velocity[{n}] = "
                 f"{{{', '.join(str(int(g)) for g in cons.given_velocities)}}};")
        L.append(f"static const char *const coordinate_labels[{n}] = {{")
        for lab in cons.coordinate_labels:
            L.append(f"    {_c_string(lab)},")
        L.append("};")
    sparse = _emit_dependent_lu(L, n, m, cons, sorted(phi_q))
    L.append("static const ConstraintSystem constraint_system = {")
    L.append('    "initial assembly",')
    L.append(f"    {n}, {m}, {nb}, {ns}, constraint_row_labels,")
    L.append(f"    {'independent_coordinates' if cons.independent is not None else 'NULL'},")
    L.append(f"    {cons.tolerance!r}, {cons.max_iterations}, 0,")
    L.append("    constraint_phi, constraint_velocity, constraint_position_sensitivity,")
    L.append("    constraint_velocity_sensitivity, 0.0,")
    L.append(f"    {'given_velocity, coordinate_labels' if given else 'NULL, NULL'},")
    L.append(f"    {DEPENDENT_LU if sparse else 'NULL, NULL'}")
    L.append("};")
    L.append("")
    work = m * (2 + n + m + max(ns, 1)) + n
    iwork = n + 2 * m
    return work, iwork, phi_q, sparse


# the LU of B = Phi_q[:, dependent] on a pivot sequence fixed at generation time:
# its pivots are chosen at the initial guess among those at least this share of
# their column's largest entry (threshold pivoting, MA28's and UMFPACK's default)
DEPENDENT_LU_THRESHOLD = 0.1
# ... and at run time the fixed sequence is used where every pivot is at least
# this share (MA48's default threshold: no multiplier above 100), the dense
# pivoted LU elsewhere (at 0.1, 14 % of the loader's factorizations fell back)
DEPENDENT_LU_RUN_THRESHOLD = 0.01
# ... written out up to this many updates (beyond, the dense LU always)
DEPENDENT_LU_MAX_UPDATES = 20000
DEPENDENT_LU = "dependent_factor, dependent_solve"


def _emit_dependent_lu(L, n, m, cons, pattern):
    """dependent_factor and dependent_solve of ConstraintSystem: the LU of
    B = Phi_q[:, dependent] written out on B's structural nonzeros and their
    fill, for a fixed set of independent coordinates (the minimal form's),
    whose Newton iteration, velocity and sensitivity solves factor B in
    every evaluation.  False (nothing written) without a fixed set or a
    numeric sample of Phi_q to choose the pivots from, or if B is too large
    to write out."""
    if not m or cons.independent is None or cons.jacobian_sample is None:
        return False
    dependent = [j for j in range(n) if j not in set(cons.independent)]
    column = {c: k for k, c in enumerate(dependent)}
    entries = [(r, column[c], r * n + c) for r, c in pattern if c in column]
    sample = [[cons.jacobian_sample[r][c] for c in dependent] for r in range(m)]
    plan = threshold_lu_plan(sample, [(r, k) for r, k, _ in entries], DEPENDENT_LU_THRESHOLD)
    if plan is None or plan.updates > DEPENDENT_LU_MAX_UPDATES:
        return False
    row_pos = {r: k for k, r in enumerate(plan.rows)}
    col_pos = {c: k for k, c in enumerate(plan.cols)}
    at = {(row_pos[r], col_pos[k]): f"F[{row_pos[r] * m + col_pos[k]}]" for r, k, _ in entries}
    factor = set()
    for k, (below, right) in enumerate(plan.steps):
        factor |= {(k, k)} | {(i, k) for i in below} | {(k, j) for j in right}
        factor |= {(i, j) for i in below for j in right}
    limit = 1.0 / DEPENDENT_LU_RUN_THRESHOLD
    L.append(f"/* B = Phi_q[:, dependent] ({m} x {m}) factored in F (row-major, pivot")
    L.append(" * positions) on its pattern and fill, in the pivot sequence chosen at the")
    L.append(" * initial guess: 1 if every pivot is still one threshold pivoting accepts")
    L.append(f" * (no multiplier above {limit:g}) and above 1e-12 of B's largest entry; 0")
    L.append(" * hands the factorization to the dense pivoted LU (assembly.c) */")
    L.append("static int dependent_factor(const double *phi_q, double *F) {")
    L.append("    double amax = 0.0, a, l;")
    for r, k, src in entries:
        L.append(f"    {at[(row_pos[r], col_pos[k])]} = phi_q[{src}];")
    for i, j in sorted(factor - set(at)):
        L.append(f"    F[{i * m + j}] = 0.0;")
    for name in at.values():
        L.append(f"    a = fabs({name}); if (a > amax) amax = a; else if (a != a) return 0;")
    for k, (below, right) in enumerate(plan.steps):
        L.append(f"    if (!(fabs(F[{k * m + k}]) > 1e-12 * amax)) return 0;")
        for i in below:
            L.append(f"    l = F[{i * m + k}] / F[{k * m + k}];")
            L.append(f"    if (!(fabs(l) <= {limit!r})) return 0;")
            L.append(f"    F[{i * m + k}] = l;")
            L += [f"    F[{i * m + j}] -= l * F[{k * m + j}];" for j in right]
    L.append("    return 1;")
    L.append("}")
    L.append("")
    L.append("/* count right-hand sides b (constraint rows, m apart) to B^-1 b (dependent")
    L.append(" * coordinates), in place, with dependent_factor's F */")
    L.append("static void dependent_solve(const double *F, double *b, int count) {")
    L.append(f"    double y[{m}];")
    L.append(f"    for (int c = 0; c < count; c++, b += {m}) {{")
    L += [f"        y[{k}] = b[{r}];" for k, r in enumerate(plan.rows)]
    for k, (below, _) in enumerate(plan.steps):
        L += [f"        y[{i}] -= F[{i * m + k}] * y[{k}];" for i in below]
    for k in reversed(range(m)):
        _, right = plan.steps[k]
        terms = "".join(f" - F[{k * m + j}] * y[{j}]" for j in right)
        L.append(f"        y[{k}] = (y[{k}]{terms}) / F[{k * m + k}];")
    L += [f"        b[{c}] = y[{k}];" for k, c in enumerate(plan.cols)]
    L.append("    }")
    L.append("}")
    L.append("")
    return True


# Newton iterations from the anchor (the pose of the last accepted point) before
# the minimal form falls back to the last evaluation's pose: 2-3 suffice within
# an integrator step; more mean the anchor is far behind (an importer that
# reports few completed steps)
ANCHOR_ITERATIONS = 6
# ... and only if the anchor's prediction is this close to the constraints
# (max |Phi_i|, a millimetre or milliradian in SI units): from farther, Newton
# may converge to another assembly of the mechanism
ANCHOR_MAX_RESIDUAL = 1e-3


def _emit_minimal_form(L, sens: SensitivitySystem, offset, sparse_lu):
    """Wrappers of the minimal-coordinate form around the full (maximal) code.

    The FMU states are the independent coordinates, their velocities, the
    controller and cost states and their sensitivities.  Every evaluation
    rebuilds the full state: dependent coordinates by Newton on Phi = 0,
    dependent velocities and all dependent sensitivities from the
    differentiated constraints, exactly the steps of the consistent
    initialisation (assemble_initial_state); then the full right-hand side.

    Newton starts from the anchor, the coordinates at the last accepted point
    (`accept`: fmi2CompletedIntegratorStep, or an accepted internal step of the
    embedded solver), which only `accept` moves: so the derivatives are a
    function of (t, x, p) and the anchor, not of the evaluations in between,
    and the anchor is model memory (ctx->memory), part of the FMU state, so a
    restored state repeats a step bit for bit.  If Newton from the anchor does
    not converge in ANCHOR_ITERATIONS, it starts again from the last
    evaluation's pose (also memory).  Returns (scratch size, memory size)."""
    base = sens.base
    cons = base.constraints
    n, m, ns, nb = len(cons.coordinates), len(cons.phi), len(sens.design_variables), len(base.states)
    kept = sens.kept
    nfull = len(sens.states)
    nx = len(kept)
    off_full, off_dfull = offset, offset + nfull
    # memory: the anchor and the last evaluation's pose, each coordinates q,
    # velocities dq and its time
    A, W = 0, 2 * n + 1
    n_memory = 4 * n + 2
    L.append(f"/* minimal-coordinate form: FMU state i is full state kept_index[i] */")
    L.append(f"static const int kept_index[{len(kept)}] = {{{', '.join(map(str, kept))}}};")
    for name, iterations, start in (
            ("partition_system", cons.max_iterations, 0.0),
            ("anchored_system", min(ANCHOR_ITERATIONS, cons.max_iterations),
             ANCHOR_MAX_RESIDUAL)):
        L.append(f"static const ConstraintSystem {name} = {{")
        L.append('    "coordinate partitioning",')
        L.append(f"    {n}, {m}, {nb}, {ns}, constraint_row_labels, independent_coordinates,")
        L.append(f"    {cons.tolerance!r}, {iterations}, 1,")
        L.append("    constraint_phi, constraint_velocity, constraint_position_sensitivity,")
        L.append(f"    constraint_velocity_sensitivity, {start!r}, NULL, NULL,")
        L.append(f"    {DEPENDENT_LU if sparse_lu else 'NULL, NULL'}")
        L.append("};")
    L.append("")
    L.append("static void quiet_log(void *instance, const char *fmt, ...) {")
    L.append("    (void)instance; (void)fmt;")
    L.append("}")
    L.append("")
    L.append("/* memory: the anchor at mem, the last evaluation's pose at mem + "
             f"{W}: {n} coordinates, {n} velocities, the time */")
    L.append("static void remember(double *pose, const double *full, double t) {")
    L.append(f"    for (int k = 0; k < {2 * n}; k++) pose[k] = full[k];")
    L.append(f"    pose[{2 * n}] = t;")
    L.append("}")
    L.append("")
    L.append("static int initial_state(const ModelContext *ctx, double t0, double *x) {")
    L.append(f"    double *full = ctx->work + {off_full};")
    L.append("    int status = initial_state_full(ctx, t0, full);")
    L.append("    if (status != MODEL_OK) return status;")
    L.append(f"    for (int i = 0; i < {nx}; i++) x[i] = full[kept_index[i]];")
    L.append(f"    remember(ctx->memory + {A}, full, t0);")
    L.append(f"    remember(ctx->memory + {W}, full, t0);")
    L.append("    return MODEL_OK;")
    L.append("}")
    L.append("")
    L.append("static int evaluate(const ModelContext *ctx, double t, const double *x,")
    L.append("                    double *dx, double *y) {")
    L.append(f"    double *full = ctx->work + {off_full};")
    L.append(f"    double *dfull = ctx->work + {off_dfull};")
    L.append(f"    const double *anchor = ctx->memory + {A}, *last = ctx->memory + {W};")
    L.append(f"    const double dt = t - anchor[{2 * n}];")
    L.append("    ModelContext quiet = *ctx;   /* not converging from the anchor is no error */")
    L.append("    int status;")
    L.append("    quiet.log_error = quiet_log;")
    L.append("    /* Newton from the anchor, moved on to t with its velocities */")
    L.append(f"    for (int i = 0; i < {nfull}; i++) full[i] = 0.0;")
    L.append(f"    for (int k = 0; k < {n}; k++) full[k] = anchor[k] + anchor[{n} + k] * dt;")
    L.append(f"    for (int i = 0; i < {nx}; i++) full[kept_index[i]] = x[i];")
    L.append("    status = assemble_initial_state(&quiet, &anchored_system, t, full);")
    L.append("    if (status != MODEL_OK) {   /* the anchor is far behind: from the last pose */")
    L.append(f"        for (int i = 0; i < {nfull}; i++) full[i] = 0.0;")
    L.append(f"        for (int k = 0; k < {n}; k++) full[k] = last[k];")
    L.append(f"        for (int i = 0; i < {nx}; i++) full[kept_index[i]] = x[i];")
    L.append("        status = assemble_initial_state(ctx, &partition_system, t, full);")
    L.append("        if (status != MODEL_OK) return status;")
    L.append("    }")
    L.append(f"    remember(ctx->memory + {W}, full, t);")
    L.append("    status = evaluate_full(ctx, t, full, dfull, y);")
    L.append("    if (status != MODEL_OK) return status;")
    L.append(f"    for (int i = 0; i < {nx}; i++) dx[i] = dfull[kept_index[i]];")
    L.append("    return MODEL_OK;")
    L.append("}")
    L.append("")
    L.append("/* an accepted point: the last evaluation's pose (at this very point for")
    L.append(" * the embedded solver's FSAL stage, near it for an importer's) becomes the")
    L.append(" * anchor; a function of the FMU state alone, so no evaluation is needed */")
    L.append("static int accept(const ModelContext *ctx, double t, const double *x) {")
    L.append("    (void)t; (void)x;")
    L.append(f"    remember(ctx->memory + {A}, ctx->memory + {W}, ctx->memory[{W + 2 * n}]);")
    L.append("    return MODEL_OK;")
    L.append("}")
    L.append("")
    return off_dfull + nfull, n_memory
