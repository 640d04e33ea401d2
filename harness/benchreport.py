"""The benchmark's outputs: the Markdown table, the issue's targets checked, the JSON file and the figure.

Runs arrive as JSON-ready records (one dict per scenario x controller x seed, see `benchrun`); a failed
run carries `"error"` and null figures, and is counted, never dropped.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vtrack.errors import VtrackError
from vtrack.metrics import SeedSummary, summarise

Record = Mapping[str, Any]
XY = tuple[Sequence[float], Sequence[float]]


@dataclass(frozen=True, slots=True)
class Trace:
    """A run's true vehicle-centre path and its position and lateral error (left of the desired
    heading positive) against the desired pose at the same time, for the figure."""

    t: Sequence[float]
    x: Sequence[float]
    y: Sequence[float]
    error: Sequence[float]
    lateral: Sequence[float]

# (record key, column title, scale from SI to the shown unit, decimals)
COLUMNS: tuple[tuple[str, str, float, int], ...] = (
    ("rms_m", "RMS [cm]", 100.0, 2),
    ("max_m", "max [cm]", 100.0, 2),
    ("path_rms_m", "path RMS [cm]", 100.0, 2),
    ("heading_rms_rad", "heading RMS [deg]", 180.0 / math.pi, 2),
    ("effort_mps", "effort [m/s]", 1.0, 3),
    ("saturation_s", "saturated [s]", 1.0, 2),
)
SUMMARY_KEYS = ("rms_m", "max_m", "final_m", "path_rms_m", "path_max_m", "heading_rms_rad", "effort_mps",
                "effort_rate_mps2", "saturation_s")
FIGURE_EIGHT = "figure-eight"
BENCH_BUDGET_S = 180.0
FIGURE_EIGHT_RMS_TARGET_M = 0.02
# predicted RMS must be at most this multiple of each other controller's RMS on every scenario with slip
RATIO_TARGETS: tuple[tuple[str, float], ...] = (("naive", 0.5), ("pure-pursuit", 0.7), ("oracle", 1.3))


@dataclass(frozen=True, slots=True)
class TargetCheck:
    """One target of the issue, what was measured and whether it holds (None: not measurable here)."""

    target: str
    measured: str
    met: bool | None


def _ordered(records: Sequence[Record], key: str) -> list[str]:
    return list(dict.fromkeys(str(r[key]) for r in records))


def _group(records: Sequence[Record], scenario: str, controller: str) -> list[Record]:
    return [r for r in records if r["scenario"] == scenario and r["controller"] == controller]


def summary(records: Sequence[Record]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per scenario and controller: runs, completed, failed and mean/spread of each figure over seeds.

    Figures are summarised over the runs that produced them (a run that raised has none); a figure no
    run produced is None.
    """
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for scenario in _ordered(records, "scenario"):
        out[scenario] = {}
        for controller in _ordered(records, "controller"):
            group = _group(records, scenario, controller)
            if not group:
                continue
            entry: dict[str, Any] = {
                "runs": len(group),
                "completed": sum(bool(r["completed"]) for r in group),
                "failed": sum(r.get("error") is not None for r in group),
            }
            for key in SUMMARY_KEYS:
                values = [float(r[key]) for r in group if r.get(key) is not None]
                s = summarise(values) if values else None
                entry[key] = None if s is None else {"mean": s.mean, "spread": s.spread, "n": s.n}
            out[scenario][controller] = entry
    return out


def _cell(stat: Mapping[str, float] | None, scale: float, decimals: int) -> str:
    if stat is None:
        return "n/a"
    return f"{stat['mean'] * scale:.{decimals}f} ± {stat['spread'] * scale:.{decimals}f}"


def markdown_table(records: Sequence[Record]) -> str:
    """The results as a Markdown table: mean ± standard deviation over seeds, and completed/total runs."""
    head = ["scenario", "controller"] + [title for _, title, _, _ in COLUMNS] + ["completed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for scenario, by_controller in summary(records).items():
        for controller, entry in by_controller.items():
            cells = [_cell(entry[key], scale, decimals) for key, _, scale, decimals in COLUMNS]
            lines.append(f"| {scenario} | {controller} | " + " | ".join(cells)
                         + f" | {entry['completed']}/{entry['runs']} |")
    failures = [r for r in records if r.get("error") is not None]
    if failures:
        lines.append("")
        lines.append("Failed runs:")
        lines.extend(f"- {r['scenario']} / {r['controller']} / seed {r['seed']}: {r['error']}"
                     for r in failures)
    return "\n".join(lines)


def _mean_rms(table: Mapping[str, Mapping[str, Any]], scenario: str, controller: str) -> SeedSummary | None:
    entry = table.get(scenario, {}).get(controller)
    if entry is None or entry["rms_m"] is None or entry["failed"]:
        return None
    stat = entry["rms_m"]
    return SeedSummary(stat["mean"], stat["spread"], stat["n"])


def target_checks(records: Sequence[Record], wall_s: float | None, *, full_grid: bool) -> list[TargetCheck]:
    """The issue's targets, each with the figures measured. A controller with a failed run fails the
    comparison it takes part in (its mean would hide the failure).

    `full_grid` says whether this bench ran all scenarios x controllers x 5 seeds (the time target is
    about that grid only).
    """
    table = summary(records)
    checks: list[TargetCheck] = []
    for scenario in table:
        predicted = _mean_rms(table, scenario, "predicted")
        for other, factor in RATIO_TARGETS:
            if other not in table[scenario] or "predicted" not in table[scenario]:
                continue
            base = _mean_rms(table, scenario, other)
            target = f"{scenario}: predicted RMS <= {factor} x {other}"
            if predicted is None or base is None:
                failed = " and ".join(n for n, v in (("predicted", predicted), (other, base)) if v is None)
                checks.append(TargetCheck(target, f"{failed}: a run failed", False))
                continue
            ratio = predicted.mean / base.mean if base.mean > 0 else math.inf
            measured = f"{predicted.mean * 100:.2f} / {base.mean * 100:.2f} cm = {ratio:.2f}"
            checks.append(TargetCheck(target, measured, ratio <= factor))
    if FIGURE_EIGHT in table and "predicted" in table[FIGURE_EIGHT]:
        predicted = _mean_rms(table, FIGURE_EIGHT, "predicted")
        if "ekf-icr" in table[FIGURE_EIGHT]:
            ekf = _mean_rms(table, FIGURE_EIGHT, "ekf-icr")
            ok = predicted is not None and ekf is not None and predicted.mean <= ekf.mean
            measured = ("a predicted or ekf-icr run failed" if predicted is None or ekf is None
                        else f"{predicted.mean * 100:.2f} vs {ekf.mean * 100:.2f} cm")
            checks.append(TargetCheck("figure-eight: predicted RMS <= ekf-icr", measured, ok))
        checks.append(TargetCheck(
            f"figure-eight: predicted RMS <= {FIGURE_EIGHT_RMS_TARGET_M * 100:.0f} cm",
            "a run failed" if predicted is None else f"{predicted.mean * 100:.2f} cm",
            predicted is not None and predicted.mean <= FIGURE_EIGHT_RMS_TARGET_M))
    if wall_s is not None:
        checks.append(TargetCheck(
            f"whole default bench <= {BENCH_BUDGET_S:.0f} s",
            f"{wall_s:.1f} s" + ("" if full_grid else " (not the full grid)"),
            (wall_s <= BENCH_BUDGET_S) if full_grid else None))
    return checks


def targets_markdown(checks: Sequence[TargetCheck]) -> str:
    """The target checks as a Markdown table."""
    verdict = {True: "met", False: "MISSED", None: "not measured"}
    lines = ["| target | measured | verdict |", "|---|---|---|"]
    lines.extend(f"| {c.target} | {c.measured} | {verdict[c.met]} |" for c in checks)
    return "\n".join(lines)


def write_json(path: Path, records: Sequence[Record], meta: Mapping[str, Any],
               checks: Sequence[TargetCheck]) -> None:
    """Every run, the per-cell summary, the target checks and the bench's metadata as one JSON file."""
    document = {
        "runs": list(records),
        "summary": summary(records),
        "targets": [{"target": c.target, "measured": c.measured, "met": c.met} for c in checks],
        **meta,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(document, indent=1, allow_nan=False) + "\n", encoding="utf-8")


def require_matplotlib(option: str = "--plot") -> None:
    """Raise a VtrackError saying how to install matplotlib (an optional extra) when it is missing."""
    try:
        import matplotlib  # noqa: F401
    except ImportError as exc:
        raise VtrackError(f"{option} needs matplotlib, an optional extra: "
                          "pip install 'vtrack[plot]'") from exc


PAPER_METHOD = "predicted"
_STYLE = {"naive": ("#1f77b4", "-"), "pure-pursuit": ("#ff7f0e", "-"), "fixed": ("#2ca02c", "-"),
          "ekf-icr": ("#9467bd", "-"), "oracle": ("#8c564b", ":"), PAPER_METHOD: ("#d62728", "-")}


def _style(controller: str) -> dict[str, Any]:
    """The paper's method thick, red and on top; the others thin."""
    colour, line = _STYLE.get(controller, ("#7f7f7f", "-"))
    if controller == PAPER_METHOD:
        return {"color": colour, "ls": line, "lw": 2.4, "zorder": 5}
    return {"color": colour, "ls": line, "lw": 1.1, "zorder": 3, "alpha": 0.9}


def plot_paths(path: Path, desired: Mapping[str, XY], traces: Mapping[tuple[str, str], Trace],
               records: Sequence[Record] = (), caption: str = "") -> None:
    """The bench as one figure that reads at a paper's column width: per scenario the desired path
    with each controller's true path (seed 0) and, under it, the lateral error over time (where the
    paths overlap at the paths' scale); the last panel the RMS position error, mean ± sd over seeds,
    per scenario and controller. One legend for all; the paper's method emphasised; `caption` under it.

    matplotlib is an optional extra; without it a VtrackError says how to install it.
    """
    require_matplotlib()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    scenarios = list(desired)
    controllers = list(dict.fromkeys([c for _, c in traces] + [str(r["controller"]) for r in records]))
    cells = len(scenarios) + (1 if records else 0)
    cols = 2 if cells > 1 else 1
    rows = max(1, math.ceil(cells / cols))
    # 7.2 in wide: at a column's 3.5 in, 14 pt reads as 7 pt
    with plt.rc_context({"font.size": 14, "axes.titlesize": 15, "axes.labelsize": 14, "legend.fontsize": 14,
                         "xtick.labelsize": 13, "ytick.labelsize": 13}):
        fig = plt.figure(figsize=(7.2 * cols / 2 + 3.6 * (cols == 1), 4.1 * rows + 2.6))
        outer = fig.add_gridspec(rows, cols, hspace=0.38, wspace=0.55, left=0.13, right=0.97,
                                 top=1 - 0.95 / fig.get_figheight(), bottom=2.3 / fig.get_figheight())
        for index, scenario in enumerate(scenarios):
            inner = outer[index // cols, index % cols].subgridspec(2, 1, height_ratios=[2.3, 1], hspace=0.08)
            top, bottom = fig.add_subplot(inner[0]), fig.add_subplot(inner[1])
            dx, dy = desired[scenario]
            top.plot(dx, dy, color="black", ls="--", lw=1.2, zorder=4)
            for (name, controller), trace in traces.items():
                if name == scenario:
                    top.plot(trace.x, trace.y, **_style(controller))
                    bottom.plot(trace.t, [100.0 * e for e in trace.lateral], **_style(controller))
            top.set_title(scenario, fontweight="bold")
            top.set_aspect("equal", adjustable="datalim")
            top.tick_params(labelbottom=False, bottom=False)
            top.set_ylabel("y [m]")
            top.grid(True, alpha=0.3)
            bottom.axhline(0.0, color="black", lw=0.8, ls="--")
            bottom.set_xlabel("t [s]")
            bottom.set_ylabel("lateral\nerror [cm]")
            bottom.grid(True, alpha=0.3)
        if records:
            _rms_panel(fig.add_subplot(outer[len(scenarios) // cols, len(scenarios) % cols]), records,
                       scenarios, controllers)
        for index in range(cells, rows * cols):
            fig.add_subplot(outer[index // cols, index % cols]).set_visible(False)
        handles = [Line2D([], [], color="black", ls="--", lw=1.2, label="desired")]
        handles += [Line2D([], [], label=c + (" (paper)" if c == PAPER_METHOD else ""), **_style(c))
                    for c in controllers]
        fig.legend(handles=handles, loc="upper center", ncol=min(4, len(handles)), frameon=False,
                   bbox_to_anchor=(0.5, 1.0), columnspacing=1.0, handlelength=1.6, fontsize=13)
        if caption:
            fig.text(0.02, 0.006, caption, ha="left", va="bottom", fontsize=12.5, wrap=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=150)
        plt.close(fig)


def _rms_panel(ax: Any, records: Sequence[Record], scenarios: Sequence[str],
               controllers: Sequence[str]) -> None:
    """RMS position error (cm), mean ± sd over seeds, one group of bars per scenario."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    table = summary(records)
    height = 0.8 / max(1, len(controllers))
    for k, controller in enumerate(controllers):
        means, spreads, ys = [], [], []
        for i, scenario in enumerate(scenarios):
            stat = table.get(scenario, {}).get(controller, {}).get("rms_m")
            if stat is not None:
                ys.append(i - 0.4 + (k + 0.5) * height)
                means.append(100.0 * stat["mean"])
                spreads.append(100.0 * stat["spread"])
        style = _style(controller)
        ax.barh(ys, means, height=height, xerr=spreads, color=style["color"], ecolor="black",
                error_kw={"lw": 0.8, "capsize": 1.5}, linewidth=1.0,
                edgecolor="black" if controller == PAPER_METHOD else "none")
    ax.set_yticks(range(len(scenarios)), scenarios)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("RMS position error [cm]\n(mean ± sd over seeds)")
    seeds = max((len({r["seed"] for r in records if r["scenario"] == s}) for s in scenarios), default=0)
    ax.set_title(f"RMS error, {seeds} seeds", fontweight="bold")
    ax.grid(True, axis="x", which="both", alpha=0.3)
