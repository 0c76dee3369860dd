"""The optimiser's error types.

Every error the optimiser raises on purpose derives from `OptimizerError`,
so a caller (the command line among them) catches one type.  A failed
simulation is a `SimulationError` (runner.py): a *recoverable* failure that
an optimiser treats as a bad point.
"""
from __future__ import annotations


class OptimizerError(Exception):
    """Base of the optimiser's own errors."""


class ProblemError(OptimizerError, ValueError):
    """A design problem is declared wrongly (the message names what and why)."""


class StudyFileError(OptimizerError, ValueError):
    """A study file is malformed: the message names the file, the key and what
    is allowed."""


class StageError(OptimizerError):
    """A stage of a study failed; `stage` names it, the finished stages are on
    disk."""

    def __init__(self, stage, message):
        self.stage = stage
        super().__init__(f"stage {stage!r} failed: {message}")
