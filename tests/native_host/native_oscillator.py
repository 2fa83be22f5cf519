"""Test fixture for the native FMI wrapper: a damped oscillator held in numpy arrays.

Built into an FMU with pythonfmu by tests/test_native_host.py. It uses numpy (so the
wrapper must find site-packages and promote libpython to global scope), keeps its state in
an array (so _get_fmu_state must be overridden to copy it) and can be told to fail:
``fail_at`` makes do_step raise, ``discard_at`` makes it return False.
"""

import pickle

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

INTERNAL_STEP = 1e-3


class NativeOscillator(Fmi2Slave):

    author = "regionform tests"
    description = "damped oscillator x'' + 2 zeta omega x' + omega^2 x = 0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.omega = 2.0
        self.zeta = 0.1
        self.fail_at = 1e9
        self.discard_at = 1e9
        self.state = np.array([1.0, 0.0])
        for name in ("omega", "zeta", "fail_at", "discard_at"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        self.register_variable(Real("position", causality=Fmi2Causality.output,
                                    getter=lambda: float(self.state[0])))
        self.register_variable(Real("velocity", causality=Fmi2Causality.output,
                                    getter=lambda: float(self.state[1])))
        self.register_variable(Real("energy", causality=Fmi2Causality.output,
                                    getter=self._energy))

    def _energy(self):
        return float(0.5 * self.state[1] ** 2 + 0.5 * (self.omega * self.state[0]) ** 2)

    def _derivative(self, state):
        matrix = np.array([[0.0, 1.0], [-self.omega ** 2, -2.0 * self.zeta * self.omega]])
        return matrix @ state

    def do_step(self, current_time, step_size):
        if current_time >= self.fail_at:
            raise ZeroDivisionError(f"fixture failure requested at t = {current_time:g}")
        if current_time >= self.discard_at:
            self.log(f"discarding the step at t = {current_time:g} as requested",
                     Fmi2Status.discard)
            return False
        substeps = max(1, int(round(step_size / INTERNAL_STEP)))
        dt = step_size / substeps
        for _ in range(substeps):  # classical RK4
            k1 = self._derivative(self.state)
            k2 = self._derivative(self.state + 0.5 * dt * k1)
            k3 = self._derivative(self.state + 0.5 * dt * k2)
            k4 = self._derivative(self.state + dt * k3)
            self.state = self.state + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return True

    def _get_fmu_state(self):
        return {"state": self.state.copy(), "omega": self.omega, "zeta": self.zeta}

    def _set_fmu_state(self, state):
        self.state = np.array(state["state"], dtype=float)
        self.omega = state["omega"]
        self.zeta = state["zeta"]

    @staticmethod
    def _fmu_state_to_bytes(state):
        return pickle.dumps(state, protocol=4)

    @staticmethod
    def _fmu_state_from_bytes(data):
        return pickle.loads(data)
