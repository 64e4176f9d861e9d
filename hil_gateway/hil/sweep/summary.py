"""A sweep's report: summary.json (per scenario x settings cell), the settings table and the plots.

Per cell: runs planned and recorded, failed runs, completed fraction, runs with a collision, p50 / p95 /
max (and the seed of the max) of each error and of the solve time over the runs, and the worst run.
The worst run is ranked by (collision, not completed, ``worst_by`` error): a run that hit something or
did not reach the end is worse than any that did. With a settings grid, the table compares the cells
of each scenario on that worst case and names the better setting.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil_gateway.hil.report import write_plots
from hil_gateway.hil.sweep.spec import ERROR_METRICS, SUMMARY_METRICS, RunTask, SweepSpec
from hil_gateway.hil.sweep.task import STATUS_OK
from hil_gateway.world.scenario import load_scenario

SUMMARY_FILE = "summary.json"
SETTINGS_TABLE_FILE = "settings.md"
REPORT_DIR = "report"


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _stats(recs: list[dict], key: str) -> dict[str, Any]:
    vals = [(r["metrics"].get(key), r["seed"]) for r in recs]
    vals = [(float(v), s) for v, s in vals if _finite(v)]
    if not vals:
        return {"n": 0, "p50": None, "p95": None, "max": None, "worst_seed": None}
    x = np.array([v for v, _ in vals])
    i = int(np.argmax(x))
    return {
        "n": len(vals),
        "p50": float(np.percentile(x, 50)),
        "p95": float(np.percentile(x, 95)),
        "max": float(x[i]),
        "worst_seed": int(vals[i][1]),
    }


def _badness(r: dict, by: str) -> tuple:
    m = r["metrics"]
    v = m.get(by)
    return (
        int(m.get("collisions") or 0) > 0,
        not m.get("completed", False),
        float(v) if _finite(v) else math.inf,
    )


def worst_run(recs: list[dict], by: str) -> dict | None:
    """The worst of the runs that produced metrics (see the module docstring), or None."""
    ok = [r for r in recs if r.get("status") == STATUS_OK and r.get("metrics")]
    return max(ok, key=lambda r: _badness(r, by)) if ok else None


@dataclass(frozen=True)
class Cell:
    """One scenario x settings cell of a sweep."""

    scenario: str
    scenario_file: str
    label: str
    settings: dict[str, Any]
    tasks: tuple[RunTask, ...]


def cells_of(tasks: list[RunTask]) -> list[Cell]:
    """The cells of a sweep, in the order of its tasks."""
    groups: dict[tuple[str, str], list[RunTask]] = {}
    for t in tasks:
        groups.setdefault((t.scenario_label, t.settings_label), []).append(t)
    return [Cell(s, ts[0].scenario, lab, dict(ts[0].settings), tuple(ts)) for (s, lab), ts in groups.items()]


def summarize(spec: SweepSpec, tasks: list[RunTask], records: Mapping[str, dict]) -> dict[str, Any]:
    """The summary.json content for the records of ``tasks`` found in ``records`` (by run id)."""
    by = spec.worst_by
    out_cells = []
    for c in cells_of(tasks):
        recs = [records[t.run_id] for t in c.tasks if t.run_id in records]
        ok = [r for r in recs if r.get("status") == STATUS_OK and r.get("metrics")]
        completed = sum(bool(r["metrics"].get("completed")) for r in ok)
        w = worst_run(ok, by)
        out_cells.append(
            {
                "scenario": c.scenario,
                "settings_label": c.label,
                "settings": c.settings,
                "runs": len(c.tasks),
                "recorded": len(recs),
                "failed": len(recs) - len(ok),
                "completed": completed,
                "completed_fraction": completed / len(recs) if recs else None,
                "collision_runs": sum(int(r["metrics"].get("collisions") or 0) > 0 for r in ok),
                "collisions": sum(int(r["metrics"].get("collisions") or 0) for r in ok),
                "metrics": {k: _stats(ok, k) for k in SUMMARY_METRICS},
                "worst": None
                if w is None
                else {
                    "run_id": w["run_id"],
                    "seed": w["seed"],
                    "sample": w["sample"],
                    "by": by,
                    "value": w["metrics"].get(by),
                    "completed": bool(w["metrics"].get("completed")),
                    "collisions": int(w["metrics"].get("collisions") or 0),
                },
                "errors": sorted({r["error"] for r in recs if r.get("error")})[:10],
            }
        )
    summary: dict[str, Any] = {
        "name": spec.name,
        "source": spec.source,
        "mode": spec.mode,
        "seed": spec.seed,
        "samples": spec.samples,
        "scenarios": list(dict.fromkeys(c["scenario"] for c in out_cells)),
        "settings_grid": {k: list(v) for k, v in spec.settings},
        "draws": {d.key: d.to_toml_value() for d in spec.draws},
        "worst_by": by,
        "runs_planned": len(tasks),
        "runs_recorded": sum(c["recorded"] for c in out_cells),
        "runs_failed": sum(c["failed"] for c in out_cells),
        "cells": out_cells,
        "settings_comparison": settings_comparison(out_cells, by),
    }
    return summary


def settings_comparison(cells: list[dict], by: str) -> dict[str, Any]:
    """Per scenario with more than one settings cell: the cells on the worst case and the better one.

    Better = fewer runs with a collision, then fewer failed runs, then a higher completed fraction, then
    a lower worst (max) ``by`` error.
    """
    out: dict[str, Any] = {}
    scenarios = list(dict.fromkeys(c["scenario"] for c in cells))
    for s in scenarios:
        rows = []
        for c in cells:
            if c["scenario"] != s:
                continue
            st = c["metrics"][by]
            rows.append(
                {
                    "settings_label": c["settings_label"],
                    "settings": c["settings"],
                    "recorded": c["recorded"],
                    "failed": c["failed"],
                    "completed_fraction": c["completed_fraction"],
                    "collision_runs": c["collision_runs"],
                    "p50": st["p50"],
                    "p95": st["p95"],
                    "worst": st["max"],
                    "worst_seed": st["worst_seed"],
                }
            )
        if len(rows) < 2:
            continue
        scored = [r for r in rows if r["worst"] is not None]

        def key(r: dict) -> tuple:
            return (r["collision_runs"], r["failed"], -(r["completed_fraction"] or 0.0), r["worst"])

        best = min(scored, key=key)["settings_label"] if scored else None
        out[s] = {"by": by, "rows": rows, "best_on_worst_case": best}
    return out


def settings_table_markdown(summary: dict[str, Any]) -> str:
    """The settings comparison as Markdown (one table per scenario); empty without a grid."""
    by = summary["worst_by"]
    lines = []
    for s, comp in summary["settings_comparison"].items():
        lines += [
            f"### {s}: {by} (better setting on the worst case: **{comp['best_on_worst_case']}**)",
            "",
            "| settings | runs | failed | completed | collision runs | p50 | p95 | worst | worst seed |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in comp["rows"]:
            mark = " (better)" if r["settings_label"] == comp["best_on_worst_case"] else ""
            lines.append(
                f"| {r['settings_label']}{mark} | {r['recorded']} | {r['failed']} | "
                f"{_pct(r['completed_fraction'])} | {r['collision_runs']} | {_num(r['p50'])} | "
                f"{_num(r['p95'])} | {_num(r['worst'])} | {r['worst_seed']} |"
            )
        lines.append("")
    return "\n".join(lines)


def cells_table_text(summary: dict[str, Any]) -> str:
    """A plain-text table of the cells (for the terminal)."""
    by = summary["worst_by"]
    head = f"{'scenario':<10} {'settings':<24} {'runs':>5} {'fail':>5} {'compl':>6} {'coll':>5} "
    head += f"{'p50':>9} {'p95':>9} {'max':>9}  worst seed   ({by})"
    lines = [head]
    for c in summary["cells"]:
        st = c["metrics"][by]
        lines.append(
            f"{c['scenario']:<10} {c['settings_label']:<24} {c['recorded']:>5} {c['failed']:>5} "
            f"{_pct(c['completed_fraction']):>6} {c['collision_runs']:>5} {_num(st['p50']):>9} "
            f"{_num(st['p95']):>9} {_num(st['max']):>9}  {st['worst_seed']}"
        )
    return "\n".join(lines)


def _num(v: Any) -> str:
    return "-" if v is None else f"{v:.4g}"


def _pct(v: Any) -> str:
    return "-" if v is None else f"{100 * v:.0f}%"


# ---- files and plots -------------------------------------------------------------------------------


class _SavedLog:
    """A run_log.npz read back, with what ``report.write_plots`` uses of a RunLog."""

    def __init__(self, path: Path, scenario: str, controller: str, solver: str) -> None:
        with np.load(path) as z:
            self._a = {k: z[k] for k in z.files}
        self._a["behaviour"] = list(self._a.get("behaviour", []))
        r_w = self._a.pop("wheel_radius_m", None)
        self.wheel_radius_m = float(r_w) if r_w is not None else None
        self.scenario, self.controller, self.solver = scenario, controller, solver

    def arrays(self) -> dict:
        return self._a


def write_report(
    spec: SweepSpec, tasks: list[RunTask], records: Mapping[str, dict], out: Path, plots: bool = True
) -> dict[str, Any]:
    """Write summary.json, report/settings.md and (``plots``) the PNGs; returns the summary."""
    summary = summarize(spec, tasks, records)
    rep = out / REPORT_DIR
    rep.mkdir(parents=True, exist_ok=True)
    files: dict[str, Any] = {}
    table = settings_table_markdown(summary)
    if table:
        (rep / SETTINGS_TABLE_FILE).write_text(table)
        files["settings_table"] = f"{REPORT_DIR}/{SETTINGS_TABLE_FILE}"
    if plots:
        files.update(_plots(summary, tasks, records, out))
    summary["files"] = files
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2, sort_keys=False) + "\n")
    return summary


def _plots(summary: dict, tasks: list[RunTask], records: Mapping[str, dict], out: Path) -> dict[str, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rep = out / REPORT_DIR
    files: dict[str, Any] = {"error_distributions": {}, "worst_runs": {}}
    cells = cells_of(tasks)
    by = summary["worst_by"]
    keys = [*ERROR_METRICS, "solve_ms_p99"]
    for scen in dict.fromkeys(c.scenario for c in cells):
        sc = [c for c in cells if c.scenario == scen]
        fig, axes = plt.subplots(2, 3, figsize=(14, 7))
        for ax, key in zip(axes.flat, keys, strict=True):
            data, labels = [], []
            for c in sc:
                vals = [records[t.run_id]["metrics"].get(key) for t in c.tasks if _ok(records, t)]
                data.append([float(v) for v in vals if _finite(v)])
                labels.append(c.label)
            nonempty = [d if d else [math.nan] for d in data]
            ax.boxplot(nonempty, showfliers=False)
            for j, d in enumerate(data, start=1):
                ax.plot(np.full(len(d), j) + np.linspace(-0.08, 0.08, len(d)), d, "o", ms=3, alpha=0.7)
            ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20, fontsize=7)
            ax.set_title(key, fontsize=9)
            ax.grid(True, alpha=0.3)
        fig.suptitle(f"{summary['name']}: distribution over the runs, {scen}")
        fig.tight_layout()
        name = f"errors_{scen}.png"
        fig.savefig(rep / name, dpi=100)
        plt.close(fig)
        files["error_distributions"][scen] = f"{REPORT_DIR}/{name}"

    for c in summary["cells"]:
        w = c["worst"]
        if w is None:
            continue
        log_path = out / "runs" / w["run_id"] / "run_log.npz"
        if not log_path.exists():
            continue
        rec = records[w["run_id"]]
        m = rec["metrics"]
        log = _SavedLog(
            log_path, m.get("scenario", c["scenario"]), m.get("controller", ""), m.get("solver", "")
        )
        folder = rep / "worst" / c["scenario"] / c["settings_label"]
        try:
            scenario = load_scenario(rec["inputs"]["scenario"])
        except ValueError:
            scenario = None
        title = (
            f"worst run of {c['scenario']} [{c['settings_label']}]: seed {w['seed']}, {by} {_num(w['value'])}"
        )
        write_plots(log, folder, title=title, scenario=scenario)
        files["worst_runs"][f"{c['scenario']}/{c['settings_label']}"] = str(
            (folder / "tracking.png").relative_to(out)
        )

    if summary["settings_comparison"]:
        comps = summary["settings_comparison"]
        fig, axes = plt.subplots(1, len(comps), figsize=(6 * len(comps), 4.5), squeeze=False)
        for ax, (scen, comp) in zip(axes[0], comps.items(), strict=True):
            rows = comp["rows"]
            x = np.arange(len(rows))
            nan = float("nan")
            worst = [r["worst"] if r["worst"] is not None else nan for r in rows]
            ax.bar(x, worst, color="tab:red", alpha=0.35, label="worst (max)")
            ax.plot(x, [r["p95"] if r["p95"] is not None else nan for r in rows], "ks--", label="p95")
            ax.plot(x, [r["p50"] if r["p50"] is not None else nan for r in rows], "bo-", label="p50")
            labels = [
                r["settings_label"]
                + ("\n(better)" if r["settings_label"] == comp["best_on_worst_case"] else "")
                for r in rows
            ]
            ax.set_xticks(x, labels, fontsize=8)
            ax.set_ylabel(by)
            ax.set_title(f"{scen}: settings vs {by}")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(rep / "settings_vs_error.png", dpi=100)
        plt.close(fig)
        files["settings_vs_error"] = f"{REPORT_DIR}/settings_vs_error.png"
    return files


def _ok(records: Mapping[str, dict], t: RunTask) -> bool:
    r = records.get(t.run_id)
    return bool(r and r.get("status") == STATUS_OK and r.get("metrics"))
