"""Writing study results: CSV, JSON, Markdown tables, PNG plots, Rerun.

The JSON and CSV hold only what the trials determine (no wall-clock time,
no host name), so the same seed gives byte-identical files; how long a run
took is the CLI's to print. Plots need matplotlib (``pip install
teapluck[study]``); :func:`plots_available` says whether it is there.
"""
from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import Any, Sequence

from teapluck.study.compare import Comparison
from teapluck.study.runner import TABLE5, ConditionResult
from teapluck.study.stats import fmt_rate
from teapluck.study.trial import TRUTH_OUTCOMES, TrialResult

CSV_FIELDS = ["condition"] + [f.name for f in dataclasses.fields(TrialResult)]
COLUMN = {"success": "successful", "clamp_broken": "clips broken", "slipping": "slipping",
          "incomplete": "incomplete", "not_plucked": "not plucked", "no_stem": "no stem",
          "broken_or_slipped": "broken or slipped"}


def write_trials_csv(path: str | Path, results: Sequence[ConditionResult]) -> Path:
    """One row per trial, with its seed (re-run it with ``teapluck-sim trial``)."""
    p = Path(path)
    with open(p, "w", newline="") as fh:
        w = csv.DictWriter(fh, CSV_FIELDS, lineterminator="\n")
        w.writeheader()
        for c in results:
            for t in c.trials:
                w.writerow({"condition": c.label, **t.to_dict()})
    return p


def write_json(path: str | Path, data: dict[str, Any]) -> Path:
    p = Path(path)
    p.write_text(json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return p


def study_dict(cond: ConditionResult, seed: int) -> dict[str, Any]:
    """A study's results: Table 5 (ground truth and machine) with CIs."""
    return {"study": "table5", "seed": seed, "trials": len(cond.trials),
            "trial_seeds": [cond.trials[0].seed, cond.trials[-1].seed] if cond.trials else [],
            **cond.summary()}


def write_comparison_csv(path: str | Path, comp: Comparison) -> Path:
    """The comparison's table: one row per condition, rate and CI per category."""
    p = Path(path)
    cats = list(TRUTH_OUTCOMES) + ["broken_or_slipped"]
    fields = ["label", "value", "n"] + [f"{c}_{x}" for c in cats for x in ("count", "rate", "ci_low", "ci_high")]
    fields.append("agreement")
    with open(p, "w", newline="") as fh:
        w = csv.DictWriter(fh, fields, lineterminator="\n")
        w.writeheader()
        for r in comp.rows():
            row = {"label": r["label"], "value": r["value"], "n": r["n"], "agreement": r["agreement"]}
            for c in cats:
                for x in ("count", "rate", "ci_low", "ci_high"):
                    row[f"{c}_{x}"] = r[c][x]
            w.writerow(row)
    return p


# -- Markdown tables ----------------------------------------------------------
def table5_markdown(cond: ConditionResult, paper: bool = True) -> str:
    """Table 5's layout (sample size, clips broken, slipping, incomplete,
    successful, success rate) with counts, then rates with 95 % CIs."""
    t = cond.truth_table()
    n = len(cond.trials)
    lines = ["| | sample size | clips broken | slipping | incomplete | successful | success rate |",
             "| --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    if paper:
        lines.append("| paper (Table 5, total) | 80 | 4 | 1 | 1 | 74 | 92.5 % [84.6, 96.5] |")
    lines.append(f"| model (ground truth) | {n} | {t['clamp_broken']['count']} | {t['slipping']['count']} | "
                 f"{t['incomplete']['count']} | {t['success']['count']} | {fmt_rate(t['success'])} |")
    m = cond.machine_table()
    lines.append(f"| model (machine's record) | {n} | {m['clamp_broken']['count']} | "
                 f"{m['slipping']['count']} | {m['incomplete']['count']} | {m['success']['count']} | "
                 f"{fmt_rate(m['success'])} |")
    lines += ["", "| category | count | rate [95 % CI] |", "| --- | ---: | --- |"]
    for k in TRUTH_OUTCOMES:
        lines.append(f"| {COLUMN[k]} | {t[k]['count']} | {fmt_rate(t[k])} |")
    extra = [k for k in m if k not in TABLE5 and m[k]["count"]]
    for k in extra:
        lines.append(f"| machine: {k} | {m[k]['count']} | {fmt_rate(m[k])} |")
    lines.append(f"\nmachine agrees with the ground truth on {100 * cond.agreement():.1f} % of trials")
    return "\n".join(lines)


def comparison_markdown(comp: Comparison) -> str:
    cats = ["success", "clamp_broken", "slipping", "incomplete", "not_plucked", "broken_or_slipped"]
    head = f"| {comp.sweep.label} | n | " + " | ".join(COLUMN[c] for c in cats) + " | machine agrees |"
    lines = [head, "| --- | ---: |" + " --- |" * len(cats) + " ---: |"]
    for r in comp.rows():
        lines.append(f"| {r['label']} | {r['n']} | " + " | ".join(fmt_rate(r[c]) for c in cats)
                     + f" | {100 * r['agreement']:.1f} % |")
    if comp.sweep.name == "clamp":
        lines += ["", "success rate by stem diameter:", "",
                  "| diameter (mm) | " + " | ".join(c.label for c in comp.results) + " |",
                  "| --- |" + " --- |" * len(comp.results)]
        bd = comp.by_diameter()
        nb = len(comp.diameter_bins)
        for j, (lo, hi) in enumerate(comp.diameter_bins):
            cells = [bd[i * nb + j] for i in range(len(comp.results))]
            lines.append(f"| {lo:.2f}-{hi:.2f} | " + " | ".join(
                f"{fmt_rate(c['success'])} (n={c['n']})" for c in cells) + " |")
    return "\n".join(lines)


# -- plots ------------------------------------------------------------------------
def plots_available() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _pyplot() -> Any:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _err(cells: Sequence[dict[str, Any]]) -> tuple[list[float], list[list[float]]]:
    y = [100 * c["rate"] for c in cells]
    return y, [[100 * (c["rate"] - c["ci_low"]) for c in cells], [100 * (c["ci_high"] - c["rate"]) for c in cells]]


def plot_study(cond: ConditionResult, path: str | Path) -> Path:
    """Bar chart of Table 5's categories with 95 % CIs, next to the paper's."""
    plt = _pyplot()
    t = cond.truth_table()
    cats = list(TABLE5)
    paper = {"success": 74 / 80, "clamp_broken": 4 / 80, "slipping": 1 / 80, "incomplete": 1 / 80}
    fig, ax = plt.subplots(figsize=(7, 4))
    xs = range(len(cats))
    y, err = _err([t[c] for c in cats])
    ax.bar([x - 0.2 for x in xs], y, 0.4, yerr=err, capsize=4, label=f"model (n={len(cond.trials)})")
    ax.bar([x + 0.2 for x in xs], [100 * paper[c] for c in cats], 0.4, label="paper (n=80)")
    ax.set_xticks(list(xs), [COLUMN[c] for c in cats])
    ax.set_ylabel("share of plucks (%)")
    ax.set_yscale("symlog", linthresh=1)
    ax.set_title("Table 5: plucking outcomes, 95 % Wilson CIs")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_comparison(comp: Comparison, path: str | Path) -> Path:
    """Outcome rates against the swept value (clamp: against stem diameter)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    if comp.sweep.name == "clamp":
        bd = comp.by_diameter()
        nb = len(comp.diameter_bins)
        xs = [(lo + hi) / 2 for lo, hi in comp.diameter_bins]
        for i, c in enumerate(comp.results):
            cells = bd[i * nb:(i + 1) * nb]
            y, err = _err([x["success"] for x in cells])
            ax.errorbar(xs, y, yerr=err, capsize=3, marker="o", label=f"{c.label}: success")
        ax.set_xlabel("stem diameter (mm)")
        ax.set_title("force-feedback vs preset-stroke clamp")
    else:
        rows = comp.rows()
        xs = [float(r["value"]) for r in rows]
        for cat in ("success", "slipping", "clamp_broken", "incomplete"):
            y, err = _err([r[cat] for r in rows])
            ax.errorbar(xs, y, yerr=err, capsize=3, marker="o", label=COLUMN[cat])
        ax.set_xlabel(f"{comp.sweep.label} ({comp.sweep.unit})")
        ax.set_title(f"sensitivity to {comp.sweep.label}")
        pos = [x for x in xs if x > 0]
        if pos and min(xs) >= 0 and max(pos) / min(pos) >= 10:  # 0, 5, ..., 100: spread it out
            ax.set_xscale("symlog", linthresh=min(pos))
    ax.set_ylabel("share of plucks (%), 95 % CI")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


# -- Rerun ------------------------------------------------------------------------
def write_rerun(path: str | Path, comps: Sequence[Comparison] = (),
                study: ConditionResult | None = None) -> Path:
    """The curves as Rerun time series (``send_columns``): the swept value is
    the timeline (scaled to integers, e.g. ``noise_mN``); one entity per
    condition and category under ``study/<comparison>/``."""
    import numpy as np
    import rerun as rr

    rec = rr.RecordingStream("teapluck-study", recording_id=Path(path).stem)
    rec.save(str(path))
    if study is not None:
        t = study.truth_table()
        for cat in TRUTH_OUTCOMES:
            rr.send_columns(f"study/table5/{cat}", indexes=[rr.TimeColumn("category", sequence=[0])],
                            columns=rr.Scalars.columns(scalars=[100 * t[cat]["rate"]]), recording=rec)
    for comp in comps:
        base = f"study/{comp.sweep.name}"
        if comp.sweep.name == "clamp":
            bd = comp.by_diameter()
            nb = len(comp.diameter_bins)
            idx = [int(round(500 * (lo + hi))) for lo, hi in comp.diameter_bins]  # centre, um
            for i, c in enumerate(comp.results):
                cells = bd[i * nb:(i + 1) * nb]
                for cat in ("success", "clamp_broken", "slipping", "not_plucked"):
                    ys = np.array([100 * x[cat]["rate"] for x in cells], dtype=np.float64)
                    rr.send_columns(f"{base}/{_ent(c.label)}/{cat}",
                                    indexes=[rr.TimeColumn("diameter_um", sequence=idx)],
                                    columns=rr.Scalars.columns(scalars=ys), recording=rec)
            continue
        rows = comp.rows()
        idx = [int(round(float(r["value"]) * comp.sweep.index_scale)) for r in rows]
        for cat in ("success", "clamp_broken", "slipping", "incomplete", "broken_or_slipped"):
            for part in ("rate", "ci_low", "ci_high"):
                ys = np.array([100 * r[cat][part] for r in rows], dtype=np.float64)
                rr.send_columns(f"{base}/{cat}/{part}",
                                indexes=[rr.TimeColumn(comp.sweep.index_name, sequence=idx)],
                                columns=rr.Scalars.columns(scalars=ys), recording=rec)
    rec.flush()
    rec.disconnect()
    return Path(path)


def _ent(label: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in label).strip("_")
