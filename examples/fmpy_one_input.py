"""Drive one FMU input from fmpy without a warning per undriven input: ``python fmpy_one_input.py``.

fmpy prints ``Warning: missing input for variable ...`` for every input the signal table lacks
(here 300 robot inputs and the region reference), so give it every input: undriven ones hold
their start values (``robot[i].active`` true, ``robot[i].x_entry`` NaN: rejoin where it left).
Robot 7 leaves at t = 2 s and rejoins where it left at t = 4 s.
"""
import numpy as np
from fmpy import read_model_description, simulate_fmu

from regionform.fmi.fmu_build import ensure_fmu

fmu = ensure_fmu(100)
inputs = [v for v in read_model_description(str(fmu)).modelVariables if v.causality == "input"]
dtype = [("time", float)] + [(v.name, bool if v.type == "Boolean" else float) for v in inputs]
signals = np.zeros(4, dtype=dtype)
signals["time"] = [0.0, 2.0, 4.0, 6.0]
for v in inputs:
    signals[v.name] = v.start in ("true", "1", True) if v.type == "Boolean" else float(v.start)
signals["robot[7].active"] = [True, False, True, True]  # the one driven input (a step at each time)
result = simulate_fmu(str(fmu), stop_time=6.0, input=signals, output_interval=0.5,
                      output=["robot[7].x", "robot[7].vx", "n_active"])
for row in result:
    print(f"t = {row['time']:4.1f} s: robot 7 at x = {row['robot[7].x']:.4f} m, vx = {row['robot[7].vx']:+.4f} m/s, "
          f"{row['n_active']} active")
