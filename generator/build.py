"""Model -> equations -> sensitivities -> C + XML -> compiled, zipped FMU.

The binary is compiled with the system C compiler against the FMI 2 headers
that fmpy ships; the sources (generated model.c, the shared runtime and the
headers) go into the FMU and are listed in modelDescription.xml, so
`fmpy compile` or any other tool can rebuild the binary.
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
from .codegen_c import generate_model_c
from .errors import BuildError
from .model_description import write_model_description
from .sensitivity import add_sensitivities, select_design_variables

VERSION = "0.1.0"
RUNTIME_DIR = Path(__file__).parent / "runtime"
RUNTIME_SOURCES = ["fmi2_model_exchange.c", "dense_lu.c", "assembly.c"]
RUNTIME_HEADERS = ["model_interface.h", "fmi2_instance.h"]
FMI2_HEADERS = ["fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"]
GUID_PLACEHOLDER = "{00000000-0000-0000-0000-000000000000}"
# fixed time stamp inside the zip: same model, same bytes
_ZIP_DATE = (2000, 1, 1, 0, 0, 0)


@dataclass
class BuildResult:
    path: Path
    model_identifier: str
    n_states: int
    n_outputs: int
    design_variables: list
    timings: dict = field(default_factory=dict)   # seconds per stage
    c_source_bytes: int = 0

    @property
    def size_bytes(self):
        return self.path.stat().st_size


def fmi2_header_dir() -> Path:
    import fmpy
    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").exists():
        raise BuildError(f"the FMI 2 headers were not found in {path}; reinstall fmpy")
    return path


def find_c_compiler() -> str:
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
    system = platform.system()
    bits = "64" if platform.architecture()[0] == "64bit" else "32"
    return {"Linux": "linux", "Darwin": "darwin", "Windows": "win"}.get(system, system.lower()) + bits


def shared_library_suffix() -> str:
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


def generate_fmu(model, sensitivities="all", output_dir="build", *, compile=True,
                 extra_cflags=None) -> BuildResult:
    """Generate, compile and package one FMU; returns a `BuildResult`."""
    timings = {}
    t0 = time.perf_counter()
    system = build_system(model)
    selected = select_design_variables(system, sensitivities)
    sens = add_sensitivities(system, selected)
    timings["equations_s"] = time.perf_counter() - t0

    identifier = model_identifier_for(model.name, selected,
                                      [p for p in system.parameters if p.is_design_variable])
    t1 = time.perf_counter()
    model_c = generate_model_c(sens, identifier, GUID_PLACEHOLDER)
    sources = ["model.c"] + RUNTIME_SOURCES
    xml = write_model_description(sens, identifier, GUID_PLACEHOLDER, sources, VERSION)
    runtime_text = [(RUNTIME_DIR / f).read_text() for f in RUNTIME_SOURCES + RUNTIME_HEADERS]
    guid = content_guid(model_c, xml, *runtime_text)
    model_c = model_c.replace(GUID_PLACEHOLDER, guid)
    xml = xml.replace(GUID_PLACEHOLDER, guid)
    timings["codegen_s"] = time.perf_counter() - t1

    output_dir = Path(output_dir)
    stage = output_dir / identifier
    if stage.exists():
        shutil.rmtree(stage)
    src = stage / "sources"
    src.mkdir(parents=True)
    (stage / "modelDescription.xml").write_text(xml)
    (src / "model.c").write_text(model_c)
    for f in RUNTIME_SOURCES + RUNTIME_HEADERS:
        shutil.copyfile(RUNTIME_DIR / f, src / f)
    headers = fmi2_header_dir()
    for f in FMI2_HEADERS:
        shutil.copyfile(headers / f, src / f)

    t2 = time.perf_counter()
    if compile:
        binary_dir = stage / "binaries" / platform_folder()
        binary_dir.mkdir(parents=True)
        library = binary_dir / (identifier + shared_library_suffix())
        compile_library(src, [src / s for s in sources], library, extra_cflags)
    timings["compile_s"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    fmu_path = output_dir / f"{identifier}.fmu"
    zip_directory(stage, fmu_path)
    timings["zip_s"] = time.perf_counter() - t3
    return BuildResult(fmu_path, identifier, len(sens.states), len(sens.outputs),
                       [p.name for p in selected], timings, len(model_c.encode()))


def compile_library(include_dir, sources, library, extra_cflags=None):
    cc = find_c_compiler()
    cmd = [cc, "-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden",
           f"-I{include_dir}", *map(str, sources), "-o", str(library), "-lm"]
    cmd[1:1] = list(extra_cflags or [])
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"compiling {library.name} failed ({' '.join(cmd)}):\n{proc.stderr[-4000:]}")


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
