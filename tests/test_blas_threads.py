"""One BLAS thread: ``import cadel`` keeps small matrix calls off a busy machine's threads.

Checked through threadpoolctl's view of the BLAS numpy loaded (an independent reading
of what the library actually runs with), in fresh interpreters.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = (
    "import json; {pre}import numpy, scipy.linalg\n"
    "from threadpoolctl import threadpool_info\n"
    "{post}"
    "print(json.dumps([i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']))"
)


def _threads(pre: str = "", post: str = "", env: dict | None = None) -> list[int]:
    e = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    e.update(env or {})
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(pre=pre, post=post)],
        capture_output=True,
        text=True,
        env=e,
        check=True,
        timeout=120,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_numpy_loaded_after_cadel_has_one_blas_thread():
    assert _threads() != [] and max(_threads()) >= 1  # the probe sees the BLAS
    assert set(_threads(pre="import cadel; ")) == {1}


def test_a_users_own_setting_wins():
    assert set(_threads(pre="import cadel; ", env={"OPENBLAS_NUM_THREADS": "2"})) == {2}


def test_numpy_loaded_first_is_limited_by_one_blas_thread():
    assert set(_threads(post="import cadel; cadel.one_blas_thread()\n")) == {1}
