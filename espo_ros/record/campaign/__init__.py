"""Campaign reports: the statistics over the runs of a sweep or campaign folder, and its files.

``espo report OUT`` for a campaign folder OUT (``runs/NAME/`` run folders, ``digests/NAME.json``,
``sweep.yaml``): :func:`load_campaign` reads the runs, whatever trained them, and
:func:`write_report` writes README.md, results.json and one PNG per task. Modules by purpose:
digests (a finished run's rows, kept in git), grid (trials, run names, sweep.yaml), folder
(loading OUT), targets (samples to a target, time per sample), paired (same-seed
differences), analysis (the numbers and statistics), paper (the paper's figures), markdown,
tables and report (the files), plots. ROS-free and torch-free, like the whole record layer.
"""

from __future__ import annotations

from espo_ros.record.campaign.folder import (
           Campaign,
           CampaignRun,
           is_campaign_folder,
           load_campaign,
)
from espo_ros.record.campaign.report import write_report
from espo_ros.record.campaign.summary import report_folder, summary_text

__all__ = ["Campaign", "CampaignRun", "is_campaign_folder", "load_campaign", "report_folder",
           "summary_text", "write_report"]
