"""generate-fmu: build one FMI 2.0 FMU (Model Exchange + Co-Simulation) from a model file.

``python -m codesign.generator`` runs the same command.

Examples
--------
>>> main(["double_slider", "--list-variants"])
lagrange-pd ...
0
"""
from __future__ import annotations

import argparse
import sys
import textwrap

from .errors import GeneratorError

__all__ = ["version", "build_parser", "main"]

DEFAULT_OUTPUT_DIR = "fmu-build"   # not build/: pip and setuptools put build/lib there

EPILOG = textwrap.dedent(f"""\
    examples:
      generate-fmu fmus/double_slider.py --list-variants
      generate-fmu fmus/double_slider.py --variant lagrange-pd
      generate-fmu fmus/double_slider.py --variant lagrange-pd --sensitivities L,k
      generate-fmu fmus/double_slider.py --variant lagrange-generic --sensitivities none

    The FMU has one state per coordinate, velocity, controller state and cost
    integral, plus one sensitivity state d(x)/d(p) per state and selected
    design variable p; outputs get their sensitivities d(y)/d(p) too.  The
    path of the written .fmu is printed on stdout.  Simulate it with fmpy:
      python -c "import fmpy; print(fmpy.simulate_fmu('{DEFAULT_OUTPUT_DIR}/double_slider_lagrange_pd.fmu'))"
    """)


def version():
    """The installed package's version (the generator's own when not installed).

    Returns
    -------
    str
        The version of ``codesign-fmi``, else `codesign.generator.build.VERSION`.
    """
    from importlib.metadata import PackageNotFoundError, version as installed
    try:
        return installed("codesign-fmi")
    except PackageNotFoundError:
        from .build import VERSION
        return VERSION


def build_parser():
    """The command line's parser.

    Returns
    -------
    argparse.ArgumentParser
        The parser of ``generate-fmu``'s arguments.
    """
    parser = argparse.ArgumentParser(
        prog="generate-fmu",
        description="Generate an FMI 2.0 FMU (Model Exchange and Co-Simulation) with forward sensitivity "
                    "states from a SymPy model file.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="model file (a .py defining VARIANTS), or the name "
                                      "of a shipped model such as double_slider")
    parser.add_argument("--variant", help="which variant to build (default: the first in the "
                                          "model file; see --list-variants)")
    parser.add_argument("--sensitivities", default="all", metavar="all|none|P1,P2,...",
                        help="design variables to differentiate with respect to "
                             "(default: %(default)s)")
    parser.add_argument("--output-dir", default=DEFAULT_OUTPUT_DIR, metavar="DIR",
                        help="where to write the FMU; created if missing (default: %(default)s)")
    parser.add_argument("--nominals", choices=["declared", "probe"], default=None,
                        help="state nominals (importers scale absolute tolerances by them): "
                             "'declared' by the model, a sensitivity's = nominal(v)/nominal(p); "
                             "'probe' = max |x(t)| of one simulation at the nominal design, "
                             "at least 1e-2 of the declared one "
                             "(default: the model's choice, else declared)")
    parser.add_argument("--no-visual", action="store_true",
                        help="leave out the visual description (resources/visual.json and the "
                             "outputs visual.<point>.x/y it draws from)")
    parser.add_argument("--list-variants", action="store_true",
                        help="list the model file's variants, each with its description, in "
                             "the file's order, and exit")
    parser.add_argument("--version", action="version", version=f"generate-fmu {version()}")
    return parser


def main(argv=None):
    """The ``generate-fmu`` command: build the FMU of a model file's variant, or list the variants.

    The path of the .fmu written is printed on stdout; an error of the model
    or of the build is printed as one line ``generate-fmu: error: ...`` on
    stderr.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: 0 on success, 2 for an error.
    """
    args = build_parser().parse_args(argv)

    from .loading import describe_variant, load_model, load_variants
    from .build import generate_fmu
    try:
        if args.list_variants:
            for name, entry in load_variants(args.model).items():
                print(f"{name:24s} {describe_variant(entry)}".rstrip())
            return 0
        model = load_model(args.model, args.variant)
        result = generate_fmu(model, sensitivities=args.sensitivities,
                              output_dir=args.output_dir, nominals=args.nominals,
                              visual=not args.no_visual)
    except GeneratorError as exc:
        print(f"generate-fmu: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:   # writing the FMU (a full disk, a read-only folder)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"generate-fmu: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    print(result.path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
