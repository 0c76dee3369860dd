"""One simulation per design point: a cached, counted evaluation layer over
`FMURunner`.

An optimiser asks for the objective, the constraints and their gradients at
the same design separately; all of them are read off one trajectory, so the
trajectory is cached by the exact parameter values.  Failures are cached
too, so a bad point is simulated once, not once per question.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from .runner import FMURunner, SimulationError, OPTIMISER_PATH


@dataclass
class Trajectory:
    """The outputs of one simulation, as float arrays by name (plus `time`)."""
    parameters: dict
    data: dict = field(repr=False)

    @property
    def time(self):
        return self.data["time"]

    def __getitem__(self, name):
        return self.data[name]

    def __contains__(self, name):
        return name in self.data

    @classmethod
    def from_result(cls, parameters, result):
        return cls(dict(parameters), {n: np.asarray(result[n], dtype=float)
                                      for n in result.dtype.names})


class Evaluator:
    """Cached simulations of one FMU with a fixed output set and settings.

    Parameters:
        runner: an `FMURunner`, or the path of an .fmu (then the evaluator owns it)
        outputs: the variables every simulation records
        fixed: parameter values set in every run (besides the varying ones)
        relative_tolerance, stop_time, output_interval: passed to every run
        cache_size: how many trajectories to keep (least recently used go first)
    """

    def __init__(self, runner, outputs, *, fixed=None, relative_tolerance=1e-10,
                 stop_time=None, output_interval=None, cache_size=256):
        self._owns = not isinstance(runner, FMURunner)
        self.runner = FMURunner(runner, path=OPTIMISER_PATH) if self._owns else runner
        self.outputs = list(dict.fromkeys(outputs))
        self.runner.check_variables(self.outputs)
        self.fixed = dict(fixed or {})
        self.relative_tolerance = relative_tolerance
        self.stop_time = stop_time
        self.output_interval = output_interval
        self.cache_size = cache_size
        self._cache = OrderedDict()
        self.simulations = 0        # simulations actually run (cache misses)
        self.failures = 0           # of which failed
        self.requests = 0           # trajectories asked for

    def _key(self, parameters):
        return tuple(sorted((k, float(v)) for k, v in parameters.items()))

    def trajectory(self, parameters):
        """The trajectory at these parameter values; raises `SimulationError`."""
        params = {**self.fixed, **{k: float(v) for k, v in parameters.items()}}
        key = self._key(params)
        self.requests += 1
        if key in self._cache:
            self._cache.move_to_end(key)
            hit = self._cache[key]
        else:
            self.simulations += 1
            try:
                res = self.runner.simulate(params, self.outputs,
                                           relative_tolerance=self.relative_tolerance,
                                           stop_time=self.stop_time,
                                           output_interval=self.output_interval)
                hit = Trajectory.from_result(params, res)
            except SimulationError as exc:
                self.failures += 1
                hit = exc
            self._cache[key] = hit
            if len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        if isinstance(hit, SimulationError):
            raise hit
        return hit

    def close(self):
        if self._owns:
            self.runner.close()
