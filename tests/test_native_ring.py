"""The real FMU (build_fmu.py, the paper's ring) in a plain C host: issue 4's acceptance test.

tests/test_native_host.py tests the wrapper itself on a small fixture; this drives the FMU
users get: dlopen(RTLD_NOW | RTLD_LOCAL) from a clean environment (PATH only: no
PYTHONPATH, LD_PRELOAD or VIRTUAL_ENV), 5 s of the ring, free, exit.
"""

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from native_host import hostlib

OUTPUTS = ["robot[1].x", "robot[1].y", "robot[50].x", "robot[100].vy", "V", "max_violation", "min_spacing"]
STOP, STEP = 5.0, 0.01


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    return hostlib.build_host(tmp_path_factory.mktemp("ring_host"))


@pytest.fixture(scope="module")
def ring_dir(fmu100, tmp_path_factory):
    return hostlib.extract_fmu(fmu100, tmp_path_factory.mktemp("ring") / "fmu")


def _run(ring_dir, host, options=(), **environment):
    return hostlib.run_host_process(ring_dir, STOP, STEP, OUTPUTS, options=options,
                                    env=hostlib.clean_environment(**environment), host=host)


def test_twenty_runs_of_the_ring_exit_zero_and_equal_fmpy(fmu100, ring_dir, host, tmp_path):
    with ThreadPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(lambda _: _run(ring_dir, host), range(20)))
    codes = [done.returncode for done in runs]
    assert codes == [0] * 20, next(done.stderr for done in runs if done.returncode)
    assert len({done.stdout for done in runs}) == 1
    native = hostlib.parse_rows(runs[0].stdout)[0]
    assert native.shape == (round(STOP / STEP) + 1, 1 + len(OUTPUTS))
    saved = tmp_path / "fmpy.npy"
    code = (
        "import numpy as np, fmpy\n"
        f"r = fmpy.simulate_fmu({str(fmu100)!r}, stop_time={STOP!r}, output_interval={STEP!r}, output={OUTPUTS!r})\n"
        f"np.save({str(saved)!r}, np.column_stack([r['time']] + [r[n] for n in {OUTPUTS!r}]))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    np.testing.assert_allclose(native, np.load(saved), rtol=0, atol=1e-12)
    assert native[-1, OUTPUTS.index("V") + 1] < 0.2 * native[0, OUTPUTS.index("V") + 1]  # the swarm really ran


def test_two_ring_instances_in_one_host_process(ring_dir, host):
    single = hostlib.parse_rows(_run(ring_dir, host).stdout)[0]
    done = _run(ring_dir, host, options=["--instances", "2"])
    assert done.returncode == 0, done.stderr
    both = hostlib.parse_rows(done.stdout)
    np.testing.assert_array_equal(both[0], single)
    np.testing.assert_array_equal(both[1], single)


def test_a_missing_python_is_logged_and_instantiate_fails_cleanly(ring_dir, host):
    done = _run(ring_dir, host, REGIONFORM_LIBPYTHON="/nonexistent/libpython3.11.so")
    assert done.returncode == hostlib.EXIT_INSTANTIATE_FAILED, (done.returncode, done.stderr)
    assert "/nonexistent/libpython3.11.so" in done.stderr and "REGIONFORM_LIBPYTHON" in done.stderr
