"""Model -> equations -> sensitivities -> C + XML -> compiled, zipped FMU.

The binary is compiled with the system C compiler against the FMI 2 headers
that fmpy ships; the sources (generated model.c, the shared runtime and the
headers) go into the FMU and are listed in modelDescription.xml, so
`fmpy compile` or any other tool can rebuild the binary.

`generate_fmu` is the entry point; the other public functions say where the
build finds its tools and what it names the binary.

Examples
--------
>>> from generator.loading import load_model
>>> result = generate_fmu(load_model("double_slider", "lagrange-pd"),
...                       output_dir="fmu-build")        # doctest: +SKIP
>>> result.path.name                                     # doctest: +SKIP
'double_slider_lagrange_pd.fmu'
"""
from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import time
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from .closed_loop import build_system
from .codegen_c import generate_model_meta_c, generate_model_sources
from .errors import BuildError, ProbeError
from .model_description import write_model_description
from .sensitivity import add_sensitivities, select_design_variables

__all__ = ["BuildResult", "generate_fmu", "find_c_compiler", "fmi2_header_dir",
           "platform_folder", "shared_library_suffix"]

VERSION = "0.1.0"
RUNTIME_DIR = Path(__file__).parent / "runtime"
# the FMI layer: fmi2_common.c (what Model Exchange and Co-Simulation share),
# fmi2_fmu_state.c, fmi2_model_exchange.c and fmi2_co_simulation.c (one
# interface each); runtime/fmi2_no_co_simulation.c, which replaces the latter
# in a Model Exchange only FMU, is not shipped
RUNTIME_SOURCES = ["fmi2_common.c", "fmi2_fmu_state.c", "fmi2_model_exchange.c",
                   "fmi2_co_simulation.c", "solvers.c", "dense_lu.c", "assembly.c", "kkt.c"]
RUNTIME_HEADERS = ["model_interface.h", "fmi2_instance.h", "fmi2_prefix.h", "solvers.h"]
# generated per FMU, next to the sources: FMI 2.0 source FMUs carry no
# compiler flags, so the build configuration is a header (fmi2_instance.h)
CONFIG_HEADER = "fmi2_runtime_config.h"
FMI2_HEADERS = ["fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"]
GUID_PLACEHOLDER = "{00000000-0000-0000-0000-000000000000}"
# fixed time stamp inside the zip: same model, same bytes
_ZIP_DATE = (2000, 1, 1, 0, 0, 0)


@dataclass
class BuildResult:
    """What `generate_fmu` built: the .fmu's path and what it holds.

    Parameters
    ----------
    path : pathlib.Path
        The .fmu written.
    model_identifier : str
        Its model identifier: the model's name, with ``_nosens`` or
        ``_sens_<p1>_<p2>...`` for a selection of sensitivities other than all.
    n_states : int
        The FMU's states, sensitivities included.
    n_outputs : int
        Its outputs, sensitivities included.
    design_variables : list of str
        The design variables it has sensitivities for.
    timings : dict
        Seconds per stage: ``equations_s``, ``codegen_s``, ``compile_s``
        (and ``probe_s``).
    c_source_bytes : int
        The size of the generated C.
    """
    path: Path
    model_identifier: str
    n_states: int
    n_outputs: int
    design_variables: list
    timings: dict = field(default_factory=dict)   # seconds per stage
    c_source_bytes: int = 0

    @property
    def size_bytes(self):
        """The size of the .fmu, in bytes."""
        return self.path.stat().st_size


def fmi2_header_dir() -> Path:
    """The folder of the FMI 2 headers the binary is compiled against (fmpy's copy).

    Returns
    -------
    pathlib.Path
        The folder holding ``fmi2Functions.h``.

    Raises
    ------
    BuildError
        If fmpy's folder has no FMI 2 headers.
    """
    import fmpy
    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").exists():
        raise BuildError(f"the FMI 2 headers were not found in {path}; reinstall fmpy")
    return path


def find_c_compiler() -> str:
    """The C compiler to build with: $CC, else cc, gcc or clang on the PATH.

    Returns
    -------
    str
        The compiler's full path.

    Raises
    ------
    BuildError
        If none is found (the message says how to install one).
    """
    candidates = [os.environ.get("CC")] if os.environ.get("CC") else []
    candidates += ["cc", "gcc", "clang"]
    for c in candidates:
        found = shutil.which(c)
        if found:
            return found
    raise BuildError(
        "no C compiler found (tried $CC, cc, gcc, clang): install one, e.g. "
        "'apt-get install gcc', or set CC to its path")


def platform_folder() -> str:
    """The FMU's binaries folder for this platform: ``linux64``, ``darwin64``, ``win64``, ...

    Returns
    -------
    str
        The folder's name under ``binaries/``.
    """
    system = platform.system()
    bits = "64" if platform.architecture()[0] == "64bit" else "32"
    return {"Linux": "linux", "Darwin": "darwin", "Windows": "win"}.get(system, system.lower()) + bits


def shared_library_suffix() -> str:
    """The file suffix of a shared library on this platform: ``.so``, ``.dylib`` or ``.dll``.

    Returns
    -------
    str
        The suffix, with its dot.
    """
    return {"Darwin": ".dylib", "Windows": ".dll"}.get(platform.system(), ".so")


def model_identifier_for(model_name, design_variables, all_design_variables) -> str:
    """Distinct identifiers for distinct sensitivity selections of one model."""
    names = [p.name for p in design_variables]
    if names == [p.name for p in all_design_variables]:
        return model_name
    if not names:
        return f"{model_name}_nosens"
    return f"{model_name}_sens_" + "_".join(names)


def content_guid(*texts) -> str:
    digest = hashlib.sha256("\0".join(texts).encode()).digest()
    return "{" + str(uuid.UUID(bytes=digest[:16], version=5)) + "}"


def runtime_config(tolerance) -> str:
    """fmi2_runtime_config.h: the DefaultExperiment tolerance (which interfaces
    an FMU has is decided by the sources compiled, RUNTIME_SOURCES: both)."""
    return ("/* Generated by codesign-fmi: the build configuration of this FMU\n"
            " * (see fmi2_instance.h). */\n"
            "#ifndef FMI2_RUNTIME_CONFIG_H\n#define FMI2_RUNTIME_CONFIG_H\n"
            f"#define FMI2_CS_DEFAULT_TOLERANCE {float(tolerance)!r}\n"
            "#endif\n")


NOMINAL_MODES = ("declared", "probe")
# a probed nominal never falls below this fraction of the rule (declared, or
# nominal(v) / nominal(p) for a sensitivity), so that a state that stays near
# zero keeps a usable absolute tolerance (docs/design-notes.md, state nominals)
PROBE_FLOOR = 1e-2


def generate_fmu(model, sensitivities="all", output_dir="fmu-build", *, compile=True,
                 extra_cflags=None, nominals=None) -> BuildResult:
    """Generate, compile and package one FMU.

    The model's equations, their sensitivities, the C code and the
    modelDescription.xml are generated; the C is compiled and everything is
    zipped into ``<output_dir>/<model identifier>.fmu``.  The same model gives
    the same bytes.  A failed build leaves nothing behind in the folders it
    created.

    Parameters
    ----------
    model : LagrangianModel or MultibodyModel
        The model.
    sensitivities : str or list of str
        The design variables to differentiate by: ``"all"``, ``"none"``, or
        their names (a list or a comma-separated string).
    output_dir : str or pathlib.Path
        Where to write the FMU; created if missing.
    compile : bool
        False: package the sources without a binary (a source FMU).
    extra_cflags : list of str, optional
        More flags for the C compiler.
    nominals : {"declared", "probe"}, optional
        The state nominals: ``declared`` (the model's; a sensitivity's is
        nominal(v) / nominal(p)) or ``probe`` (one simulation at the nominal
        design measures every state, and its nominal becomes max |x(t)|, at
        least PROBE_FLOOR (1e-2) of the declared one).  Default: the model's
        ``nominals`` attribute, else ``declared``.

    Returns
    -------
    BuildResult
        The .fmu's path, its model identifier, its sizes and the time per stage.

    Raises
    ------
    ModelDefinitionError
        If the model is inconsistent.
    SelectionError
        If `sensitivities` names something that is not a design variable.
    BuildError
        If `nominals` is unknown, no compiler is found, compiling fails or the
        output folder cannot be written.
    ProbeError
        If the probe simulation fails (never a silent fallback to other nominals).
    """
    nominals = nominals or model.nominals
    if nominals not in NOMINAL_MODES:
        raise BuildError(f"nominals {nominals!r} is unknown; allowed: {', '.join(NOMINAL_MODES)}")
    timings = {}
    t0 = time.perf_counter()
    system = build_system(model)
    selected = select_design_variables(system, sensitivities)
    sens = add_sensitivities(system, selected)
    timings["equations_s"] = time.perf_counter() - t0

    identifier = model_identifier_for(model.name, selected,
                                      [p for p in system.parameters if p.is_design_variable])
    t1 = time.perf_counter()
    generated = generate_model_sources(sens, identifier, GUID_PLACEHOLDER)
    model_c = "".join(generated.values())
    sources = list(generated) + ["model_meta.c"] + RUNTIME_SOURCES
    config = runtime_config(system.tolerance)
    runtime_text = [(RUNTIME_DIR / f).read_text() for f in RUNTIME_SOURCES + RUNTIME_HEADERS]
    timings["codegen_s"] = time.perf_counter() - t1

    output_dir = Path(output_dir)
    created = _make_output_dir(output_dir)
    try:
        return _write_fmu(sens, selected, identifier, generated, model_c, sources, config, runtime_text,
                          output_dir, compile, extra_cflags, nominals, timings)
    except BaseException:
        # a failed build leaves nothing behind in folders it created
        for folder in created:
            shutil.rmtree(folder, ignore_errors=True)
        raise


def _make_output_dir(output_dir) -> list:
    """Create the output folder and its missing parents; returns the folders it
    created, outermost first.  A path that is a file, or one that cannot be
    created, is a BuildError naming it."""
    missing = [p for p in [output_dir, *output_dir.parents] if not p.exists()][::-1]
    if output_dir.exists() and not output_dir.is_dir():
        raise BuildError(f"output folder {output_dir} is an existing file, not a folder")
    try:
        output_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        for folder in missing:
            shutil.rmtree(folder, ignore_errors=True)
        raise BuildError(f"cannot create the output folder {output_dir}: "
                         f"{exc.strerror or exc}") from None
    return missing[:1]


def _write_fmu(sens, selected, identifier, generated, model_c, sources, config, runtime_text, output_dir,
               compile, extra_cflags, nominals, timings):
    stage = output_dir / identifier
    if stage.exists():
        shutil.rmtree(stage)
    src = stage / "sources"
    try:
        src.mkdir(parents=True)
    except OSError as exc:
        raise BuildError(f"cannot write into the output folder {output_dir}: "
                         f"{exc.strerror or exc}") from None
    for name, text in generated.items():
        (src / name).write_text(text)
    (src / CONFIG_HEADER).write_text(config)
    for f in RUNTIME_SOURCES + RUNTIME_HEADERS:
        shutil.copyfile(RUNTIME_DIR / f, src / f)
    headers = fmi2_header_dir()
    for f in FMI2_HEADERS:
        shutil.copyfile(headers / f, src / f)
    objects = stage.parent / f".{identifier}.objects"

    def package():
        """XML and model_meta.c from the current nominals, link, zip."""
        xml = write_model_description(sens, identifier, GUID_PLACEHOLDER, sources, VERSION,
                                      directional_derivatives=not sens.is_reduced)
        states = [s.nominal for s in sens.fmu_states]
        guid = content_guid(model_c, xml, repr(states), config, *runtime_text)
        (stage / "modelDescription.xml").write_text(xml.replace(GUID_PLACEHOLDER, guid))
        (src / "model_meta.c").write_text(generate_model_meta_c(guid, states))
        if compile:
            binary_dir = stage / "binaries" / platform_folder()
            binary_dir.mkdir(parents=True, exist_ok=True)
            library = binary_dir / (identifier + shared_library_suffix())
            compile_library(src, [src / f for f in sources], library, extra_cflags, objects)
        fmu_path = output_dir / f"{identifier}.fmu"
        zip_directory(stage, fmu_path)
        return fmu_path

    t2 = time.perf_counter()
    fmu_path = package()
    timings["compile_s"] = time.perf_counter() - t2
    if nominals == "probe" and compile:
        t3 = time.perf_counter()
        try:
            _probe_nominals(stage, sens, fmu_path)
        except ProbeError:
            fmu_path.unlink(missing_ok=True)   # it has the declared nominals
            shutil.rmtree(objects, ignore_errors=True)
            raise
        fmu_path = package()      # recompiles model_meta.c only
        timings["probe_s"] = time.perf_counter() - t3
    shutil.rmtree(objects, ignore_errors=True)
    return BuildResult(fmu_path, identifier, len(sens.fmu_states), len(sens.outputs),
                       [p.name for p in selected], timings, len(model_c.encode()))


def _probe_nominals(stage, sens, fmu_path):
    """Simulate the unzipped FMU once at its start values; set each state's nominal
    to max |x(t)| (floored).  A failed probe raises ProbeError: falling back to the
    declared nominals would ship another FMU (other nominals, another GUID)."""
    import fmpy
    import numpy as np
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                           fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE)
    names = [s.name for s in sens.fmu_states]
    # absolute: fmpy passes the resources folder as a file URI, which a relative
    # path cannot be
    stage = str(Path(stage).resolve())
    md = fmpy.read_model_description(stage)
    # own callbacks, not fmpy's global logger proxy: the FMU's messages go into
    # the error, and no other code's logger is called
    messages = []
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(
        lambda env, name, status, category, message:
            messages.append(message.decode("utf-8", "replace").replace("%%", "%")))
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=stage,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="probe")
    try:
        fmu.instantiate(callbacks=callbacks)
        try:
            res = fmpy.simulate_fmu(stage, model_description=md, fmu_instance=fmu,
                                    fmi_type="CoSimulation", relative_tolerance=1e-6,
                                    output=names, validate=False, terminate=True)
        finally:
            fmu.freeInstance()
    except Exception as exc:  # fmpy raises bare Exceptions
        why = "; ".join(messages[-2:]) or str(exc)
        raise ProbeError(
            f"the nominal probe of {Path(fmu_path).name} (one simulation at the nominal "
            f"design, --nominals probe) failed: {why}; fix the model's nominal design, or "
            f"pass --nominals declared (nominals='declared') to keep the declared "
            f"nominals") from None
    bad = [s.name for s in sens.fmu_states if not np.all(np.isfinite(res[s.name]))]
    if bad:
        raise ProbeError(
            f"the nominal probe of {Path(fmu_path).name} gave non-finite values of "
            f"{', '.join(bad[:5])}; pass --nominals declared to keep the declared nominals")
    for s in sens.fmu_states:
        size = float(np.max(np.abs(res[s.name])))
        s.nominal = max(size, PROBE_FLOOR * s.nominal)


# Optimisation levels other than -O2, all bitwise the same results (no
# reassociation, and no FMA contraction in ISO C mode).  The embedded solvers'
# loops over all states (stages, error norm, dense output) vectorize at -O3:
# ~8 % of a small model's run (slider-crank, 137 -> 126 us).  The generated
# exact Jacobian and directional derivative (the Rosenbrock method,
# fmi2GetDirectionalDerivative; not the explicit methods' right-hand side) at
# -O1, compiled beside model.c: the maximal loader's C compiles in 3.3 s
# instead of 4.2-7.5 s (2 shared cores).  model.c stays at -O2: at -O1 one
# evaluation took up to 9 % longer (the minimal loader; the chains 0-5 %).
SOURCE_LEVELS = {"solvers.c": ["-O3"], "model_derivatives.c": ["-O1"]}


def compile_library(include_dir, sources, library, extra_cflags=None, object_dir=None):
    """Compile each source to an object (in parallel; kept in object_dir so that a
    second call recompiles only what changed), then link the shared library."""
    cc = find_c_compiler()
    flags = [*(extra_cflags or []), "-std=c99", "-O2", "-fPIC", "-fvisibility=hidden",
             f"-I{include_dir}"]
    object_dir = Path(object_dir or Path(library).parent / ".objects")
    object_dir.mkdir(parents=True, exist_ok=True)
    jobs, objects = [], []
    for source in map(Path, sources):
        obj = object_dir / (source.stem + ".o")
        objects.append(obj)
        stamp = object_dir / (source.stem + ".src")
        text = source.read_bytes()
        if obj.exists() and stamp.exists() and stamp.read_bytes() == text:
            continue
        level = SOURCE_LEVELS.get(source.name, [])
        cmd = [cc, *flags, *level, "-c", str(source), "-o", str(obj)]
        jobs.append((cmd, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                           text=True), stamp, text))
    for cmd, proc, stamp, text in jobs:
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise BuildError(f"compiling {library.name} failed ({' '.join(cmd)}):\n{err[-4000:]}")
        stamp.write_bytes(text)
    cmd = [cc, *flags, "-shared", *map(str, objects), "-o", str(library), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"linking {library.name} failed ({' '.join(cmd)}):\n{proc.stderr[-4000:]}")


def zip_directory(directory: Path, target: Path):
    """Deterministic zip: sorted entries, fixed time stamps."""
    target.parent.mkdir(parents=True, exist_ok=True)
    files = sorted(p for p in directory.rglob("*") if p.is_file())
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zf:
        for p in files:
            info = zipfile.ZipInfo(p.relative_to(directory).as_posix(), _ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, p.read_bytes())
