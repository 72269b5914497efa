"""Rule compiler: cold compile and cached load of the full 8^8 table, each in a fresh process.

    python benchmarks/compile.py

"cold" compiles with an empty table cache (numba's own machine-code cache is warmed first,
as it is after the first use on a machine); "cached" loads the table the cold run saved.
Targets on 2 cores: cold <= 2 s, cached <= 0.2 s.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

CHILD = """
import json, time, sys
t0 = time.perf_counter()
from grainfall import materials, rules
t1 = time.perf_counter()
r = rules.compile(materials.default(), full=sys.argv[1] == "full")
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "compile_s": t2 - t1, "entries": int(r.table.size)}))
"""


def run_child(cache: str, which: str) -> dict:
    env = {**os.environ, "GRAINFALL_CACHE_DIR": cache}
    out = subprocess.run(
        [sys.executable, "-c", CHILD, which], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def main() -> None:
    with tempfile.TemporaryDirectory() as warm:
        run_child(warm, "full")  # numba compiles and caches the compiler's machine code
    for which in ("full", "compact"):
        with tempfile.TemporaryDirectory() as cache:
            cold = run_child(cache, which)
            cached = run_child(cache, which)
        print(
            f"{which:>8} table ({cold['entries']:>10,} entries): cold compile "
            f"{cold['compile_s']:.3f} s, cached load {cached['compile_s']:.3f} s "
            f"(import {cached['import_s']:.2f} s)"
        )


if __name__ == "__main__":
    main()
