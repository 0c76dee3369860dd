"""Model -> equations -> sensitivities -> C + XML -> compiled, zipped FMU.

The binary is compiled with the system C compiler against the FMI 2 headers
that fmpy ships; the sources (generated model.c, the shared runtime and the
headers) go into the FMU and are listed in modelDescription.xml, so
`fmpy compile` or any other tool can rebuild the binary.

`generate_fmu` is the entry point; the other public functions say where the
build finds its tools and what it names the binary.

Examples
--------
>>> from codesign.generator.loading import load_model
>>> result = generate_fmu(load_model("double_slider", "lagrange-pd"),
...                       output_dir="fmu-build")        # doctest: +SKIP
>>> result.path.name                                     # doctest: +SKIP
'double_slider_lagrange_pd.fmu'
"""
from __future__ import annotations

import hashlib
import heapq
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import time
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from .closed_loop import build_system
from .codegen_c import generate_model_meta_c, generate_model_sources
from .errors import BuildError, ProbeError
from .names import check_name
from .model_description import write_model_description
from .sensitivity import add_sensitivities, select_design_variables
from . import visual as visual_description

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
    visual : bool
        The FMU carries a visual description (``resources/visual.json``).
    """
    path: Path
    model_identifier: str
    n_states: int
    n_outputs: int
    design_variables: list
    timings: dict = field(default_factory=dict)   # seconds per stage
    c_source_bytes: int = 0
    visual: bool = False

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
                 extra_cflags=None, nominals=None, visual=True) -> BuildResult:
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
    visual : bool
        True: a model with geometry (every multibody model, a Lagrangian one
        that declares a drawing) gets its visual description,
        ``resources/visual.json`` and the outputs ``visual.<point>.x/y`` it
        draws from (`codesign.generator.visual`); False: neither.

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
    # the name becomes the FMU's file, folder and binary: checked again, as it may
    # have been set after the model was made
    check_name(model.name, "model", reserved=False)
    timings = {}
    t0 = time.perf_counter()
    # the drawing's outputs are the system's (build_system); its JSON goes into resources/
    system = build_system(model, visual=visual)
    drawing = visual_description.describe(model) if visual else None
    selected = select_design_variables(system, sensitivities)
    identifier = model_identifier_for(model.name, selected,
                                      [p for p in system.parameters if p.is_design_variable])
    config = runtime_config(system.tolerance)
    # the runtime compiles while the sensitivities and the C are generated, and
    # model.c while the derivatives are (_Compiler); in a private folder, so that
    # the output folder is touched only once everything is generated
    with _Workshop(identifier, config, compile, extra_cflags) as workshop:
        sens = add_sensitivities(system, selected)
        timings["equations_s"] = time.perf_counter() - t0

        t1 = time.perf_counter()
        generated = generate_model_sources(sens, identifier, GUID_PLACEHOLDER,
                                           emit=workshop.add_generated)
        model_c = "".join(generated.values())
        sources = list(generated) + ["model_meta.c"] + RUNTIME_SOURCES
        runtime_text = [(RUNTIME_DIR / f).read_text() for f in RUNTIME_SOURCES + RUNTIME_HEADERS]
        timings["codegen_s"] = time.perf_counter() - t1

        output_dir = Path(output_dir)
        created = _make_output_dir(output_dir)
        try:
            return _write_fmu(sens, selected, identifier, generated, model_c, sources, config,
                              runtime_text, output_dir, workshop, nominals, timings,
                              model.non_smooth_times, drawing)
        except BaseException:
            # a failed build leaves nothing behind in folders it created
            for folder in created:
                shutil.rmtree(folder, ignore_errors=True)
            raise


class _Workshop:
    """The private build folder of one FMU (a temporary folder): the runtime and
    the headers, then each generated source as it is complete, compiled in the
    background by a _Compiler (nothing is compiled with compile=False)."""

    def __init__(self, identifier, config, compile, extra_cflags):
        self.compiler = None
        self.library_name = identifier + shared_library_suffix()
        self.folder = Path(tempfile.mkdtemp(prefix=f"codesign-fmi-{identifier}-"))
        try:
            self.src = self.folder / "sources"
            self.src.mkdir()
            if not compile:
                return
            (self.src / CONFIG_HEADER).write_text(config)
            for f in RUNTIME_SOURCES + RUNTIME_HEADERS:
                shutil.copyfile(RUNTIME_DIR / f, self.src / f)
            headers = fmi2_header_dir()
            for f in FMI2_HEADERS:
                shutil.copyfile(headers / f, self.src / f)
            self.compiler = _Compiler(self.src, self.folder / "objects", extra_cflags,
                                      self.library_name)
            for f in RUNTIME_SOURCES:
                self.compiler.add(self.src / f, cache=True)
        except BaseException:
            self.close()
            raise

    def add_generated(self, name, text):
        """A generated source, written and (with compile=True) queued first."""
        if self.compiler is not None:
            (self.src / name).write_text(text)
            self.compiler.add(self.src / name, priority=0)

    def link(self, sources, library):
        """Compile what is left (`sources` by name: the link order) and link."""
        for name in sources:
            if not self.compiler.has(name):
                raise BuildError(f"{name} was never compiled")
        self.compiler.link([Path(n).stem for n in sources], library)

    def close(self):
        if self.compiler is not None:
            self.compiler.close()
        shutil.rmtree(self.folder, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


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
               workshop, nominals, timings, non_smooth_times, drawing):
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
    compile = workshop.compiler is not None
    visual_json = drawing.to_json() if drawing is not None else ""
    if drawing is not None:
        (stage / "resources").mkdir()
        (stage / "resources" / visual_description.FILE).write_text(visual_json, encoding="utf-8")

    def package():
        """XML and model_meta.c from the current nominals, link, zip."""
        xml = write_model_description(sens, identifier, GUID_PLACEHOLDER, sources, VERSION,
                                      directional_derivatives=not sens.is_reduced,
                                      non_smooth_times=non_smooth_times,
                                      visual_file=visual_description.FILE if drawing else None)
        states = [s.nominal for s in sens.fmu_states]
        guid = content_guid(model_c, xml, repr(states), config, visual_json, *runtime_text)
        # the XML declares UTF-8: written so whatever the locale
        (stage / "modelDescription.xml").write_text(xml.replace(GUID_PLACEHOLDER, guid),
                                                    encoding="utf-8")
        meta = generate_model_meta_c(guid, states)
        (src / "model_meta.c").write_text(meta)
        if compile:
            binary_dir = stage / "binaries" / platform_folder()
            binary_dir.mkdir(parents=True, exist_ok=True)
            workshop.add_generated("model_meta.c", meta)
            workshop.link(sources, binary_dir / workshop.library_name)
        fmu_path = output_dir / f"{identifier}.fmu"
        zip_directory(stage, fmu_path)
        return fmu_path

    t2 = time.perf_counter()
    fmu_path = package()
    # from the end of the C generation: what the compiles that ran beside it left
    timings["compile_s"] = time.perf_counter() - t2
    if compile:
        timings["cc_jobs_s"] = workshop.compiler.job_seconds
    if nominals == "probe" and compile:
        t3 = time.perf_counter()
        try:
            _probe_nominals(stage, sens, fmu_path)
        except ProbeError:
            fmu_path.unlink(missing_ok=True)   # it has the declared nominals
            raise
        fmu_path = package()      # recompiles model_meta.c only
        timings["probe_s"] = time.perf_counter() - t3
    return BuildResult(fmu_path, identifier, len(sens.fmu_states), len(sens.outputs),
                       [p.name for p in selected], timings, len(model_c.encode()),
                       drawing is not None)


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


def object_cache_dir():
    """Where compiled runtime objects are kept between builds (they are the same
    for every model: only the compiler, the flags, the runtime's sources and the
    headers, tolerance included, decide them, and all of that is the key):
    $CODESIGN_CACHE/objects, else the user's cache folder; None (no cache) if
    $CODESIGN_NO_OBJECT_CACHE is set."""
    if os.environ.get("CODESIGN_NO_OBJECT_CACHE") is not None:
        return None
    if os.environ.get("CODESIGN_CACHE"):
        return Path(os.environ["CODESIGN_CACHE"]) / "objects"
    home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(home) / "codesign" / "objects"


_COMPILER_IDENTITY = {}


def _compiler_identity(cc):
    """What names the compiler in a cache key: its resolved path, size, time
    stamp and --version."""
    if cc not in _COMPILER_IDENTITY:
        real = os.path.realpath(cc)
        st = os.stat(real)
        proc = subprocess.run([cc, "--version"], capture_output=True, text=True)
        _COMPILER_IDENTITY[cc] = f"{real}\0{st.st_size}\0{st.st_mtime_ns}\0{proc.stdout}"
    return _COMPILER_IDENTITY[cc]


def usable_cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


class _Compiler:
    """Compiles sources to objects in background threads, the lowest priority
    number first and at most `jobs` at a time (default: one CPU less than there
    are, since the generator itself runs on one, until `link`, which uses all);
    then links.  Each source is compiled in its own folder under its bare name,
    so that no build path ends up in an object.  An object whose source is
    unchanged since the last compile into object_dir (a stamp beside it) is not
    compiled again."""

    def __init__(self, include_dir, object_dir, extra_cflags=None, library_name="library",
                 jobs=None):
        self.cc = find_c_compiler()
        self.flags = [*(extra_cflags or []), "-std=c99", "-O2", "-fPIC", "-fvisibility=hidden",
                      f"-I{Path(include_dir).resolve()}"]
        self.object_dir = Path(object_dir)
        self.object_dir.mkdir(parents=True, exist_ok=True)
        self.library_name = library_name
        self.max_jobs = usable_cpus()
        self.jobs = jobs or max(1, self.max_jobs - 1)
        self.job_seconds = 0.0
        self._compiled = set()             # stems with an object (or one on its way)
        self._pending = []                 # heap of (priority, sequence, command, stamp, text)
        self._sequence = 0
        self._running = set()              # Popen objects
        self._failure = None
        self._headers = None
        self._closed = False
        self._cond = threading.Condition()
        self._threads = [threading.Thread(target=self._work, daemon=True)
                         for _ in range(self.max_jobs)]
        for thread in self._threads:
            thread.start()

    def has(self, name):
        return Path(name).stem in self._compiled

    def add(self, source, priority=1, cache=False):
        """Queue `source`; cache=True: take its object from object_cache_dir() if
        it is there, and put it there once compiled (the runtime's sources)."""
        source = Path(source)
        obj = self.object_dir / (source.stem + ".o")
        stamp = self.object_dir / (source.stem + ".src")
        text = source.read_bytes()
        self._compiled.add(source.stem)
        if obj.exists() and stamp.exists() and stamp.read_bytes() == text:
            return
        stamp.unlink(missing_ok=True)
        level = SOURCE_LEVELS.get(source.name, [])
        cached = self._cached_object(source, text, level) if cache else None
        if cached is not None and cached.is_file():
            try:
                shutil.copyfile(cached, obj)
                stamp.write_bytes(text)
                return
            except OSError:
                pass
        cmd = [self.cc, *self.flags, *level, "-c", source.name, "-o", str(obj.resolve())]
        with self._cond:
            heapq.heappush(self._pending, (priority, self._sequence, cmd, source.parent, stamp,
                                           text, cached))
            self._sequence += 1
            self._cond.notify_all()

    def _cached_object(self, source, text, level):
        """The cache file of `source`'s object: a hash of the compiler, the flags
        (not the include folder's path), the source and every header beside it."""
        folder = object_cache_dir()
        if folder is None:
            return None
        if self._headers is None:
            self._headers = b"".join(
                h.name.encode() + b"\0" + h.read_bytes() + b"\0"
                for h in sorted(Path(source.parent).glob("*.h")))
        key = hashlib.sha256()
        for part in (_compiler_identity(self.cc), *self.flags[:-1], *level, source.name):
            key.update(part.encode() + b"\0")
        key.update(text + b"\0" + self._headers)
        return folder / f"{source.stem}-{key.hexdigest()[:32]}.o"

    def _work(self):
        while True:
            with self._cond:
                while not self._closed and (not self._pending or len(self._running) >= self.jobs):
                    self._cond.wait()
                if self._closed:
                    return
                _, _, cmd, cwd, stamp, text, cached = heapq.heappop(self._pending)
                t0 = time.perf_counter()
                try:
                    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE,
                                            stderr=subprocess.PIPE, text=True)
                except OSError as exc:
                    self._failure = self._failure or (cmd, str(exc))
                    self._cond.notify_all()
                    continue
                self._running.add(proc)
            _, err = proc.communicate()
            with self._cond:
                self._running.discard(proc)
                self.job_seconds += time.perf_counter() - t0
                if proc.returncode == 0:
                    stamp.write_bytes(text)
                    if cached is not None:
                        _store(Path(cmd[-1]), cached)
                elif not self._closed:
                    self._failure = self._failure or (cmd, err)
                self._cond.notify_all()

    def wait(self):
        """Every queued source compiled (all CPUs from now on); a failure is a BuildError."""
        with self._cond:
            self.jobs = self.max_jobs
            self._cond.notify_all()
            while self._failure is None and (self._pending or self._running):
                self._cond.wait()
            failure = self._failure
        if failure is not None:
            cmd, err = failure
            raise BuildError(f"compiling {self.library_name} failed ({' '.join(cmd)}):\n"
                             f"{err[-4000:]}")

    def link(self, stems, library):
        self.wait()
        objects = [str(self.object_dir / (stem + ".o")) for stem in stems]
        cmd = [self.cc, *self.flags, "-shared", *objects, "-o", str(library), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"linking {Path(library).name} failed ({' '.join(cmd)}):\n"
                             f"{proc.stderr[-4000:]}")

    def close(self):
        """Stop: queued sources are dropped, running compilers killed."""
        with self._cond:
            self._closed = True
            self._pending.clear()
            for proc in self._running:
                proc.kill()
            self._cond.notify_all()
        for thread in self._threads:
            thread.join()


def _store(obj, cached):
    """Copy an object into the cache: to a temporary name, then renamed, so that
    concurrent builds never read half a file; a cache that cannot be written is
    no error."""
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".o", dir=cached.parent)
        os.close(fd)
        try:
            shutil.copyfile(obj, tmp)
            os.replace(tmp, cached)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass


def compile_library(include_dir, sources, library, extra_cflags=None, object_dir=None):
    """Compile each source to an object (in parallel; kept in object_dir so that a
    second call recompiles only what changed), then link the shared library."""
    sources = [Path(s) for s in sources]
    compiler = _Compiler(include_dir, object_dir or Path(library).parent / ".objects",
                         extra_cflags, Path(library).name, jobs=usable_cpus())
    try:
        for source in sources:
            compiler.add(source)
        compiler.link([s.stem for s in sources], library)
    finally:
        compiler.close()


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
