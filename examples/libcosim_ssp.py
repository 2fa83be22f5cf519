"""Run an SSP archive in OSP's libcosim: ``python libcosim_ssp.py ARCHIVE.ssp STOP_TIME [STEP]``.

libcosim reads an unpacked archive (its parameter sets are applied by default); this script
unpacks it, runs the fixed-step (Jacobi) master and prints the swarm's V at the end.
"""
import sys
import tempfile
import zipfile

from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

archive, stop_time = sys.argv[1], float(sys.argv[2])
step = float(sys.argv[3]) if len(sys.argv) > 3 else 0.01
log_output_level(CosimLogLevel.WARNING)
with tempfile.TemporaryDirectory() as folder:
    zipfile.ZipFile(archive).extractall(folder)
    execution = CosimExecution.from_ssp_file(ssp_path=folder, step_size=round(step * 1e9))  # times in ns
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    execution.simulate_until(target_time=round(stop_time * 1e9))
    swarm = next(s.index for s in execution.slave_infos() if s.name == b"swarm")
    V = next(v.reference for v in execution.slave_variables(slave_index=swarm) if v.name == b"V")
    t = execution.status().current_time * 1e-9
    print(f"t = {t:g} s: V = {observer.last_real_values(slave_index=swarm, variable_references=[V])[0]:.17g}")
