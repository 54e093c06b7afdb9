"""DVC stage `report`: reports/REPORT.md from the metrics files alone.

    python stages/report.py --reports-dir reports

Reads reports/metrics/*.json and reports/tables/table1.json (written by
`python -m uam_pinn.reporting.table1 collect`; `{"rows": []}` until the Table 1 experiments have run) and
lists reports/figures/*.png; the same as `python -m uam_pinn.reporting.report --reports-dir reports`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.reporting import report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--reports-dir", required=True, type=Path)
    args = ap.parse_args(argv)
    with tracking.stage_run("report", {"reports_dir": str(args.reports_dir)}) as run:
        path, counts = report.write_report_and_count(args.reports_dir)
        headline.write_headline(args.reports_dir, "report", counts, run)
        run.log_artifact(path)
        run.log_artifact(args.reports_dir / "tables" / "table2.md")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
