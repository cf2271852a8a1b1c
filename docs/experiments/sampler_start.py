"""How a 2-worker Sampler starts, and what happens when its workers die at their start.

    python docs/experiments/sampler_start.py [REPEATS]

Prints the seconds from ``Sampler(Design(), n_workers=2)`` to both workers answering, REPEATS
times, then runs a three-line script without a main guard (its spawned workers re-run it and
die at their start, as Python's multiprocessing says they must) under a 60 s limit, and prints
its exit code and time. Run it once more with ``PYTHONPATH`` set to an older checkout to
compare (before commit 9531468 the model went to the workers as a start argument, and that
script hung until the limit: exit code 124).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from roach_design.core.design import Design
from roach_design.sim.sampling import Sampler

NO_GUARD = ("from roach_design.core.design import Design\n"
            "from roach_design.sim.sampling import Sampler\n"
            "Sampler(Design(), n_workers=2).close()\n")


def main(repeats: int) -> None:
    for _ in range(repeats):
        t = time.perf_counter()
        with Sampler(Design(), n_workers=2) as s:
            s._call([("raw", []), ("raw", [])])  # both workers up and answering
            print(f"ready after {time.perf_counter() - t:.2f} s")
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "no_guard.py"
        script.write_text(NO_GUARD)
        t = time.perf_counter()
        try:
            res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60, cwd=tmp)
            code, last = res.returncode, (res.stderr.strip().splitlines() or [""])[-1]
        except subprocess.TimeoutExpired:
            code, last = 124, "still running after 60 s (killed)"
        print(f"script without a main guard: exit code {code} after {time.perf_counter() - t:.1f} s: {last[:160]}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
