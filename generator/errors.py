"""Typed errors of the generator.

Every message names the offending item, its value and what is allowed, so a
user can fix the model without reading a traceback.  Catch `GeneratorError`
for any of them.

Examples
--------
>>> from codesign.generator import LagrangianModel, ModelDefinitionError
>>> try:
...     LagrangianModel("2wheels")
... except ModelDefinitionError as error:
...     print(error.problems[0])
model name '2wheels' is not allowed: use a letter followed by letters, digits or '_'
"""

__all__ = ["GeneratorError", "ModelDefinitionError", "SelectionError", "BuildError",
           "ProbeError"]


class GeneratorError(Exception):
    """Base class of all errors raised while generating an FMU."""


class ModelDefinitionError(GeneratorError):
    """The model description is inconsistent (unknown symbol, bad bounds, ...).

    ``problems`` lists every problem found, not only the first.

    Parameters
    ----------
    problems : str or list of str
        One message, or every problem found; the error's message is the one
        message, or a numbered list of them.

    Attributes
    ----------
    problems : list of str
        The messages, one per problem.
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
    """The probe simulation that measures the state nominals (``--nominals probe``) failed.

    The FMU is not written with other nominals instead: fix the model, or
    declare the nominals (``nominals="declared"``).
    """
