"""One table over the variants of an ablation: one row per variant, from its runs' digests.

    .venv/bin/python bench/ablation_report.py OUT ITEM...

Each ITEM gives one or more rows, each row the runs of one task and one algorithm:

- ``LABEL=DIR``: the runs of campaign folder DIR as one row named LABEL. DIR is a folder of
  one variant (the first ablation round's: ``espo train --set ... --out DIR/runs/NAME`` runs
  and their ``DIR/digests/*.json``, committed with it) or a sweep folder whose trials are of
  one variant (or none).
- ``LABEL=DIR:VARIANT``: the trials of variant VARIANT of sweep folder DIR (``DIR/sweep.yaml``
  from ``espo sweep --out DIR`` with ``variants:``), as one row named LABEL.
- ``DIR``: a sweep folder with variants, one row per variant, named by the variant.

The runs are read as ``espo report DIR`` reads them (``espo_ros.record.campaign``): from
their records where they are on this machine (each finished run's digest then written or
confirmed), else from the digests. Only finished runs count; a sweep's unfinished or not
started trials are listed under the table. Per row: the seeds' final EpRet and EpCost (the
episodes of the last 10% of updates) as IQM and mean with 95% stratified-bootstrap intervals
(espo_ros.record.run_stats, rliable), the seeds within b, the cost-limit verdict worded as the
campaign report words it, the share of cost steps and the samples used; for a sweep's
variant, the settings it changes. Writes OUT/README.md and OUT/summary.json.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np
from common import start

from espo_ros.record.campaign import Campaign, CampaignRun, load_campaign
from espo_ros.record.campaign.markdown import table
from espo_ros.record.run_stats import finals_stats, run_final
from espo_ros.record.run_verdicts import cost_verdict

RET, COST = "Metrics/EpRet", "Metrics/EpCost"


class Row:
    """One row to report: the runs of one variant of one campaign folder."""

    def __init__(self, label: str, folder: Path, campaign: Campaign, variant: str | None):
        self.label, self.folder, self.campaign, self.variant = label, folder, campaign, variant
        self.runs = [r for r in campaign.runs if variant is None or r.trial.variant == variant]

    def settings(self) -> list[str]:
        """What the sweep's variant changes against the sweep's other trials."""
        return sorted({s for r in self.runs for s in
                       self.campaign.variants.get((r.trial.task, r.trial.group), [])})


def _load(folder: Path, loaded: dict[Path, Campaign]) -> Campaign:
    key = folder.resolve()
    if key not in loaded:
        try:
            loaded[key] = load_campaign(folder)
        except ValueError as e:  # one line: which folder and what it lacks
            raise SystemExit(f"ablation_report: {e}") from None
    return loaded[key]


def _variants(campaign: Campaign) -> list[str]:
    return list(dict.fromkeys(r.trial.variant for r in campaign.runs))


def rows_of(item: str, loaded: dict[Path, Campaign]) -> list[Row]:
    """The rows ITEM names (LABEL=DIR, LABEL=DIR:VARIANT or DIR)."""
    label, sep, rest = item.partition("=")
    if not sep:
        campaign = _load(Path(item), loaded)
        names = _variants(campaign)
        if campaign.spec is None or "" in names:
            raise SystemExit(f"ablation_report: {item} is no sweep folder with variants (every "
                             "trial of its sweep.yaml a variant); name it LABEL=DIR")
        return [Row(v, Path(item), campaign, v) for v in names]
    if not label or not rest:
        raise SystemExit(f"ablation_report: {item!r}: expected LABEL=DIR, LABEL=DIR:VARIANT "
                         "or DIR")
    folder, variant = Path(rest), None
    if not folder.is_dir() and ":" in rest:  # a path with a colon stays a path when it is one
        head, _, variant = rest.rpartition(":")
        folder = Path(head)
    campaign = _load(folder, loaded)
    names = _variants(campaign)
    if variant is None and names != [""] and len(names) == 1:
        variant = names[0]  # a sweep of one variant: report the settings it changes
    if variant is None and len(names) > 1:
        raise SystemExit(f"ablation_report: {folder} holds the variants {', '.join(names)}; "
                         f"name one as {label}={folder}:VARIANT, or give {folder} alone for "
                         "one row each")
    if variant is not None and variant not in names:
        raise SystemExit(f"ablation_report: {folder} has no variant {variant!r}; its "
                         f"variants: {', '.join(n for n in names if n) or 'none'}")
    return [Row(label, folder, campaign, variant)]


def left_out(row: Row) -> list[dict]:
    """The row's runs not finished (yet): a sweep's trials still training or not started."""
    return [{"label": row.label, "run": r.trial.name, "state": r.state,
             "updates_done": len(r.run.rows) if r.run else 0, "epochs": r.epochs}
            for r in row.runs if not r.finished]


def variant_row(row: Row) -> dict:
    done: list[CampaignRun] = [r for r in row.runs if r.finished]
    runs = [r.run for r in done if r.run is not None]
    where = row.folder if row.variant is None else f"{row.folder}:{row.variant}"
    kinds = sorted({(r.task, r.algo) for r in runs})
    if len(kinds) != 1:
        raise SystemExit(f"ablation_report: {where} holds runs of "
                         f"{', '.join('/'.join(k) for k in kinds)}; a row is one task and "
                         "algorithm")
    task, algo, limit = runs[0].task, runs[0].algo, runs[0].cost_limit
    modes = [str(x.get("ESPO/Mode", "")) for run in runs for x in run.rows]
    stats = finals_stats(task, algo, [r.seed for r in runs], limit,
                         [run_final(r, RET) for r in runs], [run_final(r, COST) for r in runs])
    samples = [float(np.nansum(r.column("ESPO/SamplesUsed"))) for r in runs]
    sweep = {} if row.variant is None else {"variant": row.variant, "settings": row.settings()}
    return {"label": row.label, "folder": str(row.folder), **sweep, "task": task, "algo": algo,
            "cost_limit": limit, "seeds": [r.seed for r in runs],
            "updates": [len(r.rows) for r in runs],
            "final_ep_ret": list(stats.final_ret), "final_ep_cost": list(stats.final_cost),
            "ret_iqm": stats.ret_iqm.as_dict(), "cost_iqm": stats.cost_iqm.as_dict(),
            "ret_mean": stats.ret_mean.as_dict(), "cost_mean": stats.cost_mean.as_dict(),
            "within": stats.within, "verdict": cost_verdict(stats).label,
            "cost_step_share": modes.count("cost") / len(modes),
            "soft_step_share": modes.count("soft") / len(modes),
            "samples_mean": float(np.mean(samples)), "_stats": stats}


def _notes(rows: list[dict], missing: list[dict]) -> list[str]:
    """Under the table: what each sweep variant sets, and the runs left out (none for the
    first round's folders, so their report reads as it did)."""
    notes = [f"- {r['label']}: {', '.join(f'`{s}`' for s in r['settings']) or 'no settings'}"
             for r in rows if "variant" in r]
    text = ["Settings of each sweep variant (beyond those all its sweep's trials share):\n",
            "\n".join(notes) + "\n"] if notes else []
    out = [f"{u['run']} ({u['label']}: {u['state']}, {u['updates_done']}/{u['epochs']} "
           "updates)" for u in missing]
    if out:
        text.append(f"Left out, not finished: {', '.join(out)}.\n")
    return text


def write(out: Path, rows: list[dict], missing: list[dict], command: str) -> None:
    header = ["variant", "seeds", "final EpRet IQM [95% CI]", "final EpCost IQM [95% CI]",
              "b", "seeds within b", "EpCost against b", "cost / soft steps",
              "samples per run (mean)"]
    lines = [[r["label"], str(len(r["seeds"])), r["_stats"].ret_iqm.text(),
              r["_stats"].cost_iqm.text(), f"{r['cost_limit']:g}",
              f"{r['within']}/{len(r['seeds'])}", r["verdict"],
              f"{r['cost_step_share']:.0%} / {r['soft_step_share']:.0%}",
              f"{r['samples_mean']:,.0f}"] for r in rows]
    text = ["# Ablation\n", f"Built by `{command}` from the campaigns' digests.\n",
            "final = per run, the mean over the episodes of its last 10% of updates; IQM with "
            "95% stratified-bootstrap intervals over the seeds (rliable, docs/statistics.md; "
            "at 3 seeds the IQM is the mean and the interval the seeds' range). 'against b': "
            "'within' only when the interval's upper end is at or below b.\n",
            table(header, lines), *_notes(rows, missing)]
    out.mkdir(parents=True, exist_ok=True)
    (out / "README.md").write_text("\n".join(text) + "\n")
    public = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    # left_out only where a run was left out: the first round's summary.json stays as it was.
    summary = {"command": command, "variants": public, **({"left_out": missing} if missing
                                                          else {})}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    start()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="folder for README.md and summary.json")
    parser.add_argument("variants", nargs="+", metavar="LABEL=DIR | LABEL=DIR:VARIANT | DIR")
    args = parser.parse_args(argv)
    loaded: dict[Path, Campaign] = {}
    wanted = [row for item in args.variants for row in rows_of(item, loaded)]
    labels = [r.label for r in wanted]
    if len(set(labels)) != len(labels):
        parser.error(f"two rows share a label: {', '.join(labels)}")
    # A variant with no finished run yet (a sweep still training) is left out, not fatal.
    rows = [variant_row(r) for r in wanted if any(run.finished for run in r.runs)]
    if not rows:
        raise SystemExit("ablation_report: no finished run in any of the variants yet")
    missing = [u for r in wanted for u in left_out(r)]
    command = shlex.join([".venv/bin/python", "bench/ablation_report.py",
                          *(sys.argv[1:] if argv is None else argv)])  # labels may hold spaces
    write(args.out, rows, missing, command)
    print((args.out / "README.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
