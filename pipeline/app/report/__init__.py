"""Take and batch reports: self-contained HTML pages with plots and CPU preview renders.

`write_report(take_dir)` writes `take_dir/report.html`; `write_batch_report(batch_dir)` writes
`batch_dir/batch.html` linking every take's report. Both pages open without network access:
charts are inline SVG, renders inline PNG/GIF data URIs, CSS and JS inline.
"""

from .batch import BATCH_REPORT_NAME, write_batch_report
from .data import TakeData, load_take_data
from .take_report import REPORT_NAME, SECTION_IDS, ReportOptions, build_take_report, write_report

__all__ = [
    "write_report",
    "write_batch_report",
    "build_take_report",
    "load_take_data",
    "ReportOptions",
    "TakeData",
    "REPORT_NAME",
    "BATCH_REPORT_NAME",
    "SECTION_IDS",
]
