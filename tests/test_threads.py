"""The toolbox's processes run numpy's BLAS on one thread unless the user says otherwise."""

import os
import subprocess
import sys
import textwrap

from piezodesign.threads import BLAS_THREAD_VARIABLES


def _run(code, **env_over):
    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    env.update(env_over)
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True,
                         text=True, check=True)
    return out.stdout.split()


def test_the_command_line_pins_one_thread_before_numpy_loads():
    code = """
        import os, sys
        import piezodesign.cli
        print("numpy" in sys.modules, *(os.environ[v] for v in %r))
    """ % (BLAS_THREAD_VARIABLES,)
    assert _run(code) == ["True", "1", "1", "1"]      # numpy loaded by the CLI, after the pin


def test_a_users_own_setting_is_kept():
    code = """
        import os
        from piezodesign.threads import pin_blas_threads
        print(pin_blas_threads(), os.environ["OPENBLAS_NUM_THREADS"])
    """
    assert _run(code, OPENBLAS_NUM_THREADS="2") == ["True", "2"]


def test_too_late_after_numpy_is_said():
    code = """
        import numpy
        from piezodesign.threads import pin_blas_threads
        print(pin_blas_threads())
    """
    assert _run(code) == ["False"]
