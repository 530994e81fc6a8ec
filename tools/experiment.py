"""``veg experiment table1|fig3``: the paper's experiments in simulation (common/experiments/table1.py, tools/fig3.py)."""

from __future__ import annotations

import sys

USAGE = ("usage: veg experiment table1|fig3 [flags]   (veg experiment table1 --help)\n\n"
         "  table1  the paper's Table 1: every task variant x method, seeds per row (resumes)\n"
         "  fig3    the paper's Figure 3: VEG's and TCN's cost per step of stacking executions, AUROC of each")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    if argv[0] == "table1":
        from common.experiments.table1 import main as table1

        return table1(argv)
    if argv[0] == "fig3":
        from tools.fig3 import main as fig3

        return fig3(argv[1:])
    print(f"veg experiment: unknown experiment {argv[0]!r}\n{USAGE}", file=sys.stderr)
    return 2
