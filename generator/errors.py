"""Typed errors of the generator.

Every message names the offending item, its value and what is allowed, so a
user can fix the model without reading a traceback.
"""


class GeneratorError(Exception):
    """Base class of all errors raised while generating an FMU."""


class ModelDefinitionError(GeneratorError):
    """The model description is inconsistent (unknown symbol, bad bounds, ...).

    ``problems`` lists every problem found, not only the first.
    """

    def __init__(self, problems):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        if len(self.problems) == 1:
            message = self.problems[0]
        else:
            message = f"{len(self.problems)} problems in the model:\n" + "\n".join(
                f"  - {p}" for p in self.problems)
        super().__init__(message)


class SelectionError(GeneratorError):
    """A requested sensitivity or variant does not exist."""


class BuildError(GeneratorError):
    """Compiling or packaging the FMU failed (no compiler, compiler error)."""


class ProbeError(BuildError):
    """The probe simulation that measures the state nominals (--nominals probe)
    failed; the FMU is not written with other nominals instead."""
