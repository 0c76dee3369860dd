"""The optimiser's error types.

Every error the optimiser raises on purpose derives from `OptimizerError`,
so a caller (the command line among them) catches one type.  A failed
simulation is a `SimulationError` (runner.py): a *recoverable* failure that
an optimiser treats as a bad point.
"""
from __future__ import annotations


__all__ = ["OptimizerError", "ProblemError", "StageError", "StudyFileError"]


class OptimizerError(Exception):
    """Base of the errors the optimiser raises on purpose.

    Catch this one type to handle every refusal of the optimiser (a wrongly
    declared problem, a malformed study file, a failed stage).  A failed
    simulation is an `codesign.optimizer.runner.SimulationError` instead: a recoverable
    failure that an optimiser treats as a bad point.
    """


class ProblemError(OptimizerError, ValueError):
    """A design problem is declared wrongly; the message names what and why.

    Raised by `codesign.optimizer.problem.DesignProblem` and the builders of
    `codesign.optimizer.formulations` when a variable, case, objective or constraint
    cannot be used (unknown name, bounds in the wrong order, missing outputs).
    """


class StudyFileError(OptimizerError, ValueError):
    r"""A malformed study file; the message names the file, the key and what is allowed.

    Examples
    --------
    >>> from codesign.optimizer.study import parse_study
    >>> parse_study("[model]\nfmu = 'x.fmu'\n", "my_study.toml")
    Traceback (most recent call last):
    ...
    codesign.optimizer.errors.StudyFileError: my_study.toml: [design]: declare at least one design ...
    """


class StageError(OptimizerError):
    """A stage of a study failed; the stages finished before it are on disk.

    Parameters
    ----------
    stage : str
        The name of the stage that failed (kept as the attribute ``stage``).
    message : str
        Why it failed.

    Examples
    --------
    >>> str(StageError("topt", "no sample simulated"))
    "stage 'topt' failed: no sample simulated"
    """

    def __init__(self, stage, message):
        self.stage = stage
        super().__init__(f"stage {stage!r} failed: {message}")
