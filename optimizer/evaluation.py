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

__all__ = ["Evaluator", "Trajectory"]


@dataclass
class Trajectory:
    """The outputs of one simulation, as float arrays by name, with the time.

    Parameters
    ----------
    parameters : dict
        The parameter values it was simulated with.
    data : dict
        {name: numpy.ndarray}, one value per output time, including "time".

    Examples
    --------
    >>> import numpy as np
    >>> traj = Trajectory({"L": 1.2}, {"time": np.array([0.0, 1.0]), "J": np.array([0.0, 0.5])})
    >>> float(traj["J"][-1]), "J" in traj, traj.time
    (0.5, True, array([0., 1.]))
    """
    parameters: dict
    data: dict = field(repr=False)

    @property
    def time(self):
        """The output times, in s."""
        return self.data["time"]

    def __getitem__(self, name):
        return self.data[name]

    def __contains__(self, name):
        return name in self.data

    @classmethod
    def from_result(cls, parameters, result):
        """A trajectory from fmpy's structured result array.

        Parameters
        ----------
        parameters : dict
            The parameter values of the run.
        result : numpy.ndarray
            A structured array with the field "time" and one field per output (as
            `codesign.optimizer.runner.FMURunner.simulate` and ``fmpy.simulate_fmu`` return).

        Returns
        -------
        Trajectory
            Every field as a float array.
        """
        return cls(dict(parameters), {n: np.asarray(result[n], dtype=float)
                                      for n in result.dtype.names})


class Evaluator:
    """Cached, counted simulations of one FMU with a fixed output set and settings.

    An optimiser asks for several things at one design; they are all read
    off one trajectory, cached by the exact parameter values (failures too,
    so a bad point is simulated once).

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner or str or pathlib.Path
        The runner to simulate with, or the path of an .fmu (the evaluator
        then creates a runner on the optimiser's path and closes it in `close`).
    outputs : list of str
        The variables every simulation records.
    fixed : dict, optional
        Parameter values set in every run, besides the ones asked for.
    relative_tolerance : float, optional
        The relative tolerance of every run (default 1e-10).
    stop_time : float, optional
        The stop time in s (default: the FMU's, or its stop-time parameter's value).
    output_interval : float, optional
        The output interval in s (default: the runner's).
    cache_size : int, optional
        How many trajectories to keep; the least recently used go first (default 256).
    mapper : optional
        A map of `codesign.optimizer.parallel` whose workers simulate the batches of
        `trajectories` (None: one after the other, here).
    on_simulation : callable, optional
        Called with the evaluator after every simulation (progress reports).

    Attributes
    ----------
    simulations : int
        The simulations actually run (cache misses).
    failures : int
        How many of them failed.
    requests : int
        The trajectories asked for.

    Raises
    ------
    KeyError
        If the FMU has no variable of one of the `outputs`.

    Examples
    --------
    >>> ev = Evaluator(fmu_path, ["J"])
    >>> first = ev.trajectory({"L": 1.2})
    >>> again = ev.trajectory({"L": 1.2})          # the same design: from the cache
    >>> again is first, ev.simulations, ev.requests
    (True, 1, 2)
    >>> ev.close()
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
        """The trajectory at these parameter values, simulated once and cached.

        Parameters
        ----------
        parameters : dict
            {FMU parameter: value}; the `fixed` values are added.

        Returns
        -------
        Trajectory

        Raises
        ------
        codesign.optimizer.runner.SimulationError
            If the design does not simulate (also when that failure is cached).
        """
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
        """Trajectories for many parameter sets, the missing ones simulated as one batch.

        With a mapper and more than one design to simulate, the batch runs on its
        workers; the results are cached as if simulated here.

        Parameters
        ----------
        parameter_sets : list of dict
            {FMU parameter: value} per design.

        Returns
        -------
        list
            A `Trajectory` per set, in order, or the `codesign.optimizer.runner.SimulationError`
            of a design that does not simulate (returned, not raised).
        """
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
        """Close the runner if the evaluator created it (else the owner closes it)."""
        if self._owns:
            self.runner.close()
