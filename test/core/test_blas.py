"""One BLAS thread per hacoll process, unless the user chose the threads themselves."""

import os
import subprocess
import sys

import pytest

_CHECK = (
    'import sys\n'
    'from hacoll_ros.core.blas import single_threaded_blas\n'
    'first = single_threaded_blas()\n'
    'again = single_threaded_blas()\n'
    'loaded = "scipy.linalg" in sys.modules\n'
    'import numpy, scipy.linalg\n'     # scipy's own OpenBLAS loads after the call
    'from threadpoolctl import threadpool_info\n'
    'blas = [i for i in threadpool_info() if i["user_api"] == "blas"]\n'
    'print(first, again, loaded, len(blas), max(i["num_threads"] for i in blas))\n')

_VARS = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'HACOLL_BLAS')


def _run(env_extra):
    env = {k: v for k, v in os.environ.items() if k not in _VARS}
    env.update(env_extra)
    out = subprocess.run([sys.executable, '-c', _CHECK], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_numpy_and_a_later_loaded_scipy_blas_run_one_thread():
    first, again, loaded, libraries, threads = _run({})
    assert (first, again) == ('True', 'True')
    assert loaded == 'False'            # the call itself does not import scipy (0.2 s)
    assert int(libraries) >= 2          # numpy's and scipy's own OpenBLAS
    assert threads == '1'


@pytest.mark.parametrize('name', ['OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS'])
def test_a_users_thread_choice_is_left_alone(name):
    first, again, _, _, threads = _run({name: '2'})
    assert (first, again) == ('False', 'False')
    assert threads == '2'


def test_a_process_started_by_one_that_limited_its_blas_limits_it_too():
    # the environment a node gives the processes it starts (bringup, the demo)
    first, _, _, _, threads = _run({'OPENBLAS_NUM_THREADS': '1', 'HACOLL_BLAS': 'single'})
    assert first == 'True' and threads == '1'


def test_the_test_process_runs_one_blas_thread():
    # test/conftest.py calls it, as the node executables and hacoll do
    from threadpoolctl import threadpool_info
    if any(os.environ.get(n) for n in _VARS[:3]) and os.environ.get('HACOLL_BLAS') != 'single':
        pytest.skip('the caller chose the BLAS threads')
    assert {i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'} == {1}
