"""MPPI cycle time on the Diablo surrogate against bare physics.

The same as ``gcmpc bench mppi``; arguments pass through, e.g.
``python benchmarks/bench_mppi.py --json --cycles 1000 --settings SH-5ms``.
"""

from __future__ import annotations

import sys

from gcmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "mppi", *sys.argv[1:]]))
