"""The full report: every scenario at the paper's length, Table 3 as the median of three runs.

    python benchmarks/full_report.py [--out report]

Equivalent to ``auh-formation report --out report``; takes about 8 minutes on 2 cores.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from orchestrator.cli import main  # noqa: E402

if __name__ == "__main__":
    args = sys.argv[1:] or ["--out", "report"]
    from orchestrator.master.slave import run_then_exit

    run_then_exit(lambda: main(["report", *args]))
