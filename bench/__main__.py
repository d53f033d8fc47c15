"""`python -m bench [NAME ...]`: list the benchmarks, or run the named ones (e.g. `metrics`).

Each benchmark is a module bench/bench_NAME.py with its own options; run one directly for
those (`python -m bench.bench_metrics --help`).
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path

# Scripts that are not benchmarks but run the same way (pass/fail verdicts with figures).
SCRIPTS = {"reliability_faults": "bench.reliability_faults", "reliability_load": "bench.reliability_load"}


def available() -> list[str]:
    here = Path(__file__).parent
    return sorted([m.name[len("bench_"):] for m in pkgutil.iter_modules([str(here)]) if m.name.startswith("bench_")]
                  + list(SCRIPTS))


def main(argv: list[str]) -> int:
    names = available()
    if not argv:
        print("benchmarks:", " ".join(names))
        print("run: python -m bench NAME [NAME ...]   (or python -m bench.bench_NAME --help)")
        return 0
    unknown = [a for a in argv if a not in names]
    if unknown:
        print(f"unknown benchmark(s): {' '.join(unknown)}; known: {' '.join(names)}", file=sys.stderr)
        return 2
    for name in argv:
        mod = importlib.import_module(SCRIPTS.get(name, f"bench.bench_{name}"))
        sys.argv = [SCRIPTS.get(name, f"bench_{name}")]
        rc = mod.main()
        if rc:
            return int(rc)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
