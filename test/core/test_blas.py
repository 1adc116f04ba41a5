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
    'import numpy, scipy.linalg\n'
    'from threadpoolctl import threadpool_info\n'
    'blas = [i for i in threadpool_info() if i["user_api"] == "blas"]\n'
    'print(first, again, len(blas), max(i["num_threads"] for i in blas))\n')


def _run(env_extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')}
    env.update(env_extra)
    out = subprocess.run([sys.executable, '-c', _CHECK], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_numpy_and_scipy_blas_run_one_thread():
    first, again, libraries, threads = _run({})
    assert (first, again) == ('True', 'True')
    assert int(libraries) >= 1          # numpy's (and scipy's, when it has its own)
    assert threads == '1'


@pytest.mark.parametrize('name', ['OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS'])
def test_a_users_thread_choice_is_left_alone(name):
    first, again, _, threads = _run({name: '2'})
    assert (first, again) == ('False', 'False')
    assert threads == '2'


def test_the_test_process_runs_one_blas_thread():
    # test/conftest.py calls it, as the node executables and hacoll do
    from threadpoolctl import threadpool_info
    if any(os.environ.get(n) for n in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS',
                                       'MKL_NUM_THREADS')):
        pytest.skip('the caller chose the BLAS threads')
    assert {i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'} == {1}
