"""Integrate an FMU's right-hand side with scipy's solvers, through FMI calls.

An independent path to fmpy's CVode: scipy's RK45, DOP853, Radau, BDF or
LSODA call fmi2SetTime / fmi2SetContinuousStates / fmi2GetDerivatives on one
Model Exchange instance.  Used for tight references (DOP853 at rtol 1e-13)
and in the work-precision benchmark.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from .runner import SimulationError, extraction_folder

__all__ = ["ScipyFMUIntegrator"]


class ScipyFMUIntegrator:
    """One Model Exchange instance of an FMU whose states scipy's solvers integrate.

    Parameters
    ----------
    fmu_path : str or pathlib.Path
        The .fmu file (with a Model Exchange interface).

    Attributes
    ----------
    state_names : list of str
        The states, in the FMU's order.
    evaluations : int
        The right-hand side evaluations of the last `simulate`.

    Examples
    --------
    >>> import numpy as np
    >>> with ScipyFMUIntegrator(fmu_path) as s:
    ...     X = s.simulate(np.linspace(0.0, 2.0, 5), {"L": 1.2}, rtol=1e-10)
    ...     names = s.state_names
    >>> X.shape == (5, len(names)), names[:3]
    (True, ['theta', 'dtheta', 'J'])
    """

    def __init__(self, fmu_path):
        import fmpy
        from fmpy.fmi2 import FMU2Model
        self._tmp, self._remove_tmp = extraction_folder(self, "scipyfmu_")
        self.unzipdir = fmpy.extract(str(fmu_path), unzipdir=self._tmp)
        self.md = fmpy.read_model_description(self.unzipdir)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.nx = self.md.numberOfContinuousStates
        self.state_names = [d.variable.derivative.name for d in self.md.derivatives]
        self.log = []

        def logger(component, instance, status, category, message):
            self.log.append((status, message.decode("utf-8", "replace")))
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, \
            fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
        from fmpy import calloc, free
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = cb
        self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=self.md.modelExchange.modelIdentifier,
                             instanceName="scipy")
        self.fmu.instantiate(callbacks=cb)
        from ctypes import c_double
        self._x, self._dx = (c_double * self.nx)(), (c_double * self.nx)()
        self._xv, self._dxv = np.ctypeslib.as_array(self._x), np.ctypeslib.as_array(self._dx)
        self._fresh = True
        self.evaluations = 0

    def _initialise(self, parameters, start_time, stop_time):
        if not self._fresh:
            self.fmu.reset()
        self._fresh = False
        self.log.clear()
        try:
            self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time)
            if parameters:
                self.fmu.setReal([self.vr[n] for n in parameters], list(map(float, parameters.values())))
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
            self.fmu.newDiscreteStates()
            self.fmu.enterContinuousTimeMode()
        except Exception as exc:
            raise SimulationError(f"initialisation failed ({exc})", self.log) from None
        self.fmu.fmi2GetContinuousStates(self.fmu.component, self._x, self.nx)
        return self._xv.copy()

    def rhs(self, t, x):
        """The derivatives dx/dt at (t, x), through the FMU's Model Exchange calls.

        fmi2SetTime, fmi2SetContinuousStates, then fmi2GetDerivatives.

        Parameters
        ----------
        t : float
            The time in s.
        x : numpy.ndarray
            The states, in the FMU's order.

        Returns
        -------
        numpy.ndarray

        Raises
        ------
        codesign.optimizer.runner.SimulationError
            If fmi2GetDerivatives fails.
        """
        self.evaluations += 1
        self.fmu.fmi2SetTime(self.fmu.component, t)
        self._xv[:] = x
        self.fmu.fmi2SetContinuousStates(self.fmu.component, self._x, self.nx)
        status = self.fmu.fmi2GetDerivatives(self.fmu.component, self._dx, self.nx)
        if status > 1:
            raise SimulationError(f"fmi2GetDerivatives failed at t = {t}", self.log)
        return self._dxv.copy()

    def nominals(self):
        """The states' nominals, from the model description (1 where none is declared).

        Returns
        -------
        numpy.ndarray
        """
        return np.array([float(v.derivative.nominal or 1.0) for v in
                         (d.variable for d in self.md.derivatives)])

    def simulate(self, t_eval, parameters=None, method="DOP853", rtol=1e-10, atol=None):
        """Integrate the states with scipy's `solve_ivp` and return them at `t_eval`.

        Parameters
        ----------
        t_eval : array_like
            The output times in s, from the start time to the stop time.
        parameters : dict, optional
            {parameter: value} (Real parameters).
        method : str, optional
            scipy's method: "RK45", "DOP853" (default), "Radau", "BDF" or "LSODA".
        rtol : float, optional
            The relative tolerance (default 1e-10).
        atol : float or array_like, optional
            The absolute tolerance (default rtol times each state's nominal).

        Returns
        -------
        numpy.ndarray
            Shape (len(t_eval), number of states), in the FMU's state order.

        Raises
        ------
        codesign.optimizer.runner.SimulationError
            If the initialisation or the integration fails.
        """
        t_eval = np.asarray(t_eval, dtype=float)
        x0 = self._initialise(parameters or {}, t_eval[0], t_eval[-1])
        if atol is None:
            atol = rtol * self.nominals()
        self.evaluations = 0
        sol = solve_ivp(self.rhs, (t_eval[0], t_eval[-1]), x0, method=method, t_eval=t_eval,
                        rtol=rtol, atol=atol)
        if not sol.success:
            raise SimulationError(f"scipy {method} failed: {sol.message}", self.log)
        return sol.y.T

    def outputs_at(self, t, x, names):
        """The values of output variables at a given time and state.

        Parameters
        ----------
        t : float
            The time in s.
        x : numpy.ndarray
            The states.
        names : list of str
            The variables.

        Returns
        -------
        list of float
        """
        self.fmu.fmi2SetTime(self.fmu.component, t)
        self._xv[:] = x
        self.fmu.fmi2SetContinuousStates(self.fmu.component, self._x, self.nx)
        return self.fmu.getReal([self.vr[n] for n in names])

    def close(self):
        """Free the instance and remove the unzipped files."""
        if self.fmu is not None:
            self.fmu.freeInstance()
            self.fmu = None
            self._remove_tmp()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
