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
        mapper: a `parallel` map whose workers simulate the batches of
            `trajectories` (None: here, one after the other)
        on_simulation: called with the evaluator after every simulation run
            (progress reports)
    """

    def __init__(self, runner, outputs, *, fixed=None, relative_tolerance=1e-10,
                 stop_time=None, output_interval=None, cache_size=256, mapper=None,
                 on_simulation=None):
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
        self.mapper = mapper
        self.on_simulation = on_simulation

    def _key(self, parameters):
        return tuple(sorted((k, float(v)) for k, v in parameters.items()))

    def _params(self, parameters):
        return {**self.fixed, **{k: float(v) for k, v in parameters.items()}}

    def _store(self, key, hit):
        self.simulations += 1
        if isinstance(hit, SimulationError):
            self.failures += 1
        self._cache[key] = hit
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        if self.on_simulation is not None:
            self.on_simulation(self)

    def _simulate(self, params):
        try:
            res = self.runner.simulate(params, self.outputs,
                                       relative_tolerance=self.relative_tolerance,
                                       stop_time=self.stop_time,
                                       output_interval=self.output_interval)
            return Trajectory.from_result(params, res)
        except SimulationError as exc:
            return exc

    def trajectory(self, parameters):
        """The trajectory at these parameter values; raises `SimulationError`."""
        params = self._params(parameters)
        key = self._key(params)
        self.requests += 1
        if key in self._cache:
            self._cache.move_to_end(key)
            hit = self._cache[key]
        else:
            hit = self._simulate(params)
            self._store(key, hit)
        if isinstance(hit, SimulationError):
            raise hit
        return hit

    def trajectories(self, parameter_sets):
        """Trajectories (or the `SimulationError` of a failed one, returned, not
        raised) for many parameter sets; the ones not cached are simulated as
        one batch through the mapper when there is one."""
        sets = [self._params(p) for p in parameter_sets]
        keys = [self._key(p) for p in sets]
        self.requests += len(sets)
        done = {k: self._cache[k] for k in keys if k in self._cache}
        todo = list({k: p for k, p in zip(keys, sets) if k not in done}.items())
        if self.mapper is not None and len(todo) > 1:
            from .parallel import simulate_outputs
            items = [(p, self.outputs, self.relative_tolerance, self.stop_time,
                      self.output_interval, self.runner.path_choice, str(self.runner.path),
                      self.runner.max_wall_time) for _, p in todo]
            for (key, p), out in zip(todo, self.mapper.map(simulate_outputs, items)):
                done[key] = (SimulationError(out["error"]) if "error" in out
                             else Trajectory(dict(p), out["data"]))
                self._store(key, done[key])
        else:
            for key, p in todo:
                done[key] = self._simulate(p)
                self._store(key, done[key])
        return [done[k] for k in keys]

    def close(self):
        if self._owns:
            self.runner.close()
