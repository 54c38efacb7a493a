"""summary.png: a sweep's metric against its swept fields, mean over seeds with the spread.

One swept field: the mean against the field's values, bars from the smallest to the largest
seed's value, each seed a dot. Two or more: a heatmap of the mean over the first two (averaged
over the others and the seeds too), each cell labelled with its mean and its min-max range.
Only seeds vary: the metric against the seed. Failed and pending cases are left out and
counted in the title; a cell with no finished case is grey.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import patheffects
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mascot_mj.media.figures import DPI, FIGURE_SIZE, save_png
from mascot_mj.sweep.spec import Sweep

SPREAD_FIELD = "seed"


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return math.nan
    return float(value)


def _levels(values: Sequence[Any]) -> list[Any]:
    """Distinct values in order: numbers sorted, anything else as first seen."""
    distinct = list(dict.fromkeys(values))
    if all(not math.isnan(_number(v)) for v in distinct):
        return sorted(distinct)
    return distinct


def _label(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _title(sweep: Sweep, rows: list[dict], extra: str) -> str:
    left_out = sum(row["status"] != "ok" for row in rows)
    missing = f"; {left_out} of {len(rows)} cases failed or pending" if left_out else ""
    if left_out < len(rows) and not any(sweep.metric in row for row in rows):
        missing += "; no report.json has this figure: check metric"
    return f"{sweep.metric}{extra}{missing}"


def _figure() -> tuple[Figure, Any]:
    figure = Figure(figsize=FIGURE_SIZE, dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure, figure.add_subplot()


def _line(axes, sweep: Sweep, rows: list[dict], factor: str, metric: np.ndarray) -> None:
    keys = [row[factor] for row in rows]
    levels = _levels(keys)
    numeric = all(not math.isnan(_number(v)) for v in levels)
    positions = [_number(v) if numeric else i for i, v in enumerate(levels)]
    means, lows, highs = [], [], []
    for level, x in zip(levels, positions, strict=True):
        values = metric[[key == level for key in keys]]
        finite = values[np.isfinite(values)]
        axes.plot(np.full(len(finite), x), finite, "o", color="tab:blue", alpha=0.35, ms=4)
        means.append(finite.mean() if len(finite) else math.nan)
        lows.append(finite.min() if len(finite) else math.nan)
        highs.append(finite.max() if len(finite) else math.nan)
    means, lows, highs = map(np.asarray, (means, lows, highs))
    axes.errorbar(positions, means, yerr=[means - lows, highs - means], color="tab:blue",
                  marker="s", capsize=4, label="mean; bars: min-max")
    axes.set_xlabel(factor)
    axes.set_ylabel(sweep.metric)
    if not numeric:
        axes.set_xticks(positions, [_label(v) for v in levels])
    axes.grid(alpha=0.3)
    axes.legend(loc="best")


def _heatmap(figure, axes, rows: list[dict], factors: list[str], metric: np.ndarray,
             label: str) -> str:
    x_name, y_name = factors[:2]
    x_levels = _levels([row[x_name] for row in rows])
    y_levels = _levels([row[y_name] for row in rows])
    means = np.full((len(y_levels), len(x_levels)), math.nan)
    for j, y in enumerate(y_levels):
        for i, x in enumerate(x_levels):
            values = metric[[row[x_name] == x and row[y_name] == y for row in rows]]
            finite = values[np.isfinite(values)]
            if not len(finite):
                continue
            means[j, i] = finite.mean()
            text = f"{finite.mean():.3g}"
            if finite.min() != finite.max():
                text += f"\n{finite.min():.3g}-{finite.max():.3g}"
            axes.text(i, j, text, ha="center", va="center", fontsize=8, color="white",
                      path_effects=[patheffects.withStroke(linewidth=2, foreground="0.15")])
    cmap = figure.colorbar(axes.imshow(np.ma.masked_invalid(means), origin="lower",
                                       aspect="auto", cmap="viridis"), ax=axes)
    cmap.set_label(label)
    axes.set_facecolor("0.8")
    axes.set_xticks(range(len(x_levels)), [_label(v) for v in x_levels])
    axes.set_yticks(range(len(y_levels)), [_label(v) for v in y_levels])
    axes.set_xlabel(x_name)
    axes.set_ylabel(y_name)
    others = factors[2:]
    return f" (mean over {', '.join(others)} and seeds)" if others else " (mean over seeds)"


def summary_figure(sweep: Sweep, rows: list[dict]) -> Figure:
    """The summary figure of a sweep's result rows (see :mod:`mascot_mj.sweep.summary`)."""
    figure, axes = _figure()
    metric = np.array([_number(row.get(sweep.metric)) if row["status"] == "ok" else math.nan
                       for row in rows])
    factors = [name for name in sweep.swept if name != SPREAD_FIELD]
    if len(factors) >= 2:
        extra = _heatmap(figure, axes, rows, factors, metric, sweep.metric)
    else:
        spread = SPREAD_FIELD in sweep.swept
        _line(axes, sweep, rows, factors[0] if factors else SPREAD_FIELD if spread else "case",
              metric)
        extra = " (mean over seeds)" if factors and spread else ""
    axes.set_title(_title(sweep, rows, extra), fontsize=9)
    return figure


def summary_png(sweep: Sweep, rows: list[dict], path: str | Path) -> Path:
    """Write :func:`summary_figure` to ``path`` atomically."""
    return save_png(summary_figure(sweep, rows), path)
