"""Run the regionform FMU from your own fmpy script: ``python fmpy_script.py [STOP_TIME]``."""
import sys

from fmpy import simulate_fmu

from regionform.fmi.fmu_build import ensure_fmu

fmu = ensure_fmu(100)  # builds dist/regionform_n100_<hash>.fmu on first use, then reuses it
stop_time = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
result = simulate_fmu(str(fmu), stop_time=stop_time, output=["V", "min_spacing"],
                      start_values={"controller.kp": 12.0, "controller.kij": 30.0})
final = result[-1]
print(f"t = {final['time']:g} s: V = {final['V']:.17g}, min_spacing = {final['min_spacing']:.17g}")
