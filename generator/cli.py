"""generate-fmu: build one FMI 2.0 FMU (Model Exchange + Co-Simulation) from a model file."""
from __future__ import annotations

import argparse
import sys
import textwrap

from .errors import GeneratorError

EPILOG = textwrap.dedent("""\
    examples:
      generate-fmu fmus/double_slider.py --list-variants
      generate-fmu fmus/double_slider.py --variant lagrange-pd
      generate-fmu fmus/double_slider.py --variant lagrange-pd --sensitivities L,k
      generate-fmu fmus/double_slider.py --variant lagrange-generic --sensitivities none

    The FMU has one state per coordinate, velocity, controller state and cost
    integral, plus one sensitivity state d(x)/d(p) per state and selected
    design variable p; outputs get their sensitivities d(y)/d(p) too.  The
    path of the written .fmu is printed on stdout.  Simulate it with fmpy:
      python -c "import fmpy; print(fmpy.simulate_fmu('build/X.fmu'))"
    """)


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="generate-fmu",
        description="Generate an FMI 2.0 FMU (Model Exchange and Co-Simulation) with forward sensitivity "
                    "states from a SymPy model file.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="model file (a .py defining VARIANTS), or the name "
                                      "of a shipped model such as double_slider")
    parser.add_argument("--variant", help="which variant to build (default: the first; "
                                          "see --list-variants)")
    parser.add_argument("--sensitivities", default="all", metavar="all|none|P1,P2,...",
                        help="design variables to differentiate with respect to "
                             "(default: all)")
    parser.add_argument("--output-dir", default="build", metavar="DIR",
                        help="where to write the FMU (default: build)")
    parser.add_argument("--nominals", choices=["declared", "probe"], default=None,
                        help="state nominals (importers scale absolute tolerances by them): "
                             "'declared' by the model, a sensitivity's = nominal(v)/nominal(p); "
                             "'probe' = max |x(t)| of one simulation at the nominal design, "
                             "at least 1e-2 of the declared one "
                             "(default: the model's choice, else declared)")
    parser.add_argument("--list-variants", action="store_true",
                        help="list the variants of the model file and exit")
    args = parser.parse_args(argv)

    from .loading import load_model, load_variants
    from .build import generate_fmu
    try:
        if args.list_variants:
            for name, fn in load_variants(args.model).items():
                doc = (fn.__doc__ or "").strip().splitlines()
                print(f"{name:24s} {doc[0] if doc else ''}")
            return 0
        model = load_model(args.model, args.variant)
        result = generate_fmu(model, sensitivities=args.sensitivities,
                              output_dir=args.output_dir, nominals=args.nominals)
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
