"""Figures of a campaign: metric against the axis, heat map, histograms and empirical CDFs.

The metrics are ``e_pos`` (m, the largest of ``e_tf_1..3``: position error after
``t_f``, over the agents) and ``e_att`` (rad, ``e_tf_4..6``); cases that failed or did not
pass ``t_f`` are left out (and counted in the titles).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

METRICS = {"e_pos": ("max |e1| after t_f, x y z (m)", (1, 2, 3)), "e_att": ("max |e1| after t_f, phi theta psi (rad)", (4, 5, 6))}


def metric(row: dict, name: str) -> float:
    """``e_pos`` or ``e_att`` of a campaign row; NaN if the case has no such figure."""
    values = [row.get(f"e_tf_{j}") for j in METRICS[name][1]]
    if row.get("status") != "ok" or any(v is None for v in values):
        return math.nan
    return max(values)


def empirical_cdf(samples) -> tuple[np.ndarray, np.ndarray]:
    """``(x, F)``: the sorted finite samples and ``F(x_i) = i / n``, i = 1..n."""
    x = np.sort(np.asarray([s for s in samples if math.isfinite(s)], dtype=float))
    return x, np.arange(1, x.size + 1) / max(x.size, 1)


def plot_campaign(out: Path, sweep, rows: list[dict]) -> list[Path]:
    """Draw the figures that fit the sweep's shape into ``out``; returns their paths."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    axes = [a.path for a in sweep.axes]
    for name, (label, _) in METRICS.items():
        y = np.array([metric(r, name) for r in rows])
        if len(axes) == 1:
            fig, ax = plt.subplots(figsize=(6, 4))
            x = np.array([_number(r[axes[0]]) for r in rows])
            ax.plot(x, y, "o", alpha=0.5, label="cases")
            ux = np.unique(x[np.isfinite(x)])
            med = [np.nanmedian(y[x == u]) if np.isfinite(y[x == u]).any() else np.nan for u in ux]
            ax.plot(ux, med, "-", label="median")
            _log_if_wide(ax, "x", ux)
            ax.set(xlabel=axes[0], ylabel=label, title=f"{sweep.name}: {name} ({_failed(y)})")
            ax.legend()
            paths.append(_save(fig, out / f"{name}_vs_{_slug(axes[0])}.png"))
        elif len(axes) == 2:
            xs, ys = (list(dict.fromkeys(_key(r[a]) for r in rows)) for a in axes)
            grid = np.full((len(ys), len(xs)), np.nan)
            failed = np.zeros(grid.shape, dtype=bool)
            for i, yv in enumerate(ys):
                for j, xv in enumerate(xs):
                    cell = [(r, v) for r, v in zip(rows, y) if _key(r[axes[0]]) == xv and _key(r[axes[1]]) == yv]
                    values = [v for _, v in cell if np.isfinite(v)]
                    grid[i, j] = np.median(values) if values else np.nan
                    failed[i, j] = any(r["status"] == "failed" for r, _ in cell)
            fig, ax = plt.subplots(figsize=(6, 4.5))
            cmap = matplotlib.colormaps["viridis"].with_extremes(bad="lightgrey")
            image = ax.imshow(np.ma.masked_invalid(np.log10(grid)), origin="lower", cmap=cmap, aspect="auto")
            for (i, j), v in np.ndenumerate(grid):
                text = f"{v:.2g}" if np.isfinite(v) else "-"
                ax.text(j, i, text + ("\n(failed)" if failed[i, j] else ""), ha="center", va="center",
                        color="w" if np.isfinite(v) else "k", fontsize=8)
            ax.set_xticks(range(len(xs)), xs)
            ax.set_yticks(range(len(ys)), ys)
            fig.colorbar(image, label=f"log10 {name}")
            ax.set(xlabel=axes[0], ylabel=axes[1], title=f"{sweep.name}: median {name}\n({_failed(y)}; grey: none ok)")
            paths.append(_save(fig, out / f"{name}_heatmap.png"))
        if sweep.draws:
            x, F = empirical_cdf(y)
            fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
            ax1.hist(x, bins=max(5, int(np.sqrt(max(x.size, 1)))))
            ax1.set(xlabel=label, ylabel="cases", title=f"{sweep.name}: {name} histogram ({_failed(y)})")
            ax2.step(x, F, where="post")
            ax2.set(xlabel=label, ylabel="F(x)", title="empirical CDF", ylim=(0, 1.02))
            for ax in (ax1, ax2):  # small errors: 1e-4 m as "1.4 x 1e-4", few ticks
                ax.ticklabel_format(axis="x", style="sci", scilimits=(-2, 3))
                ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(5))
            paths.append(_save(fig, out / f"{name}_distribution.png"))
    return paths


def _number(value) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan


def _key(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _log_if_wide(ax, which: str, values) -> None:
    values = np.asarray(values, dtype=float)
    if values.size > 1 and np.all(values > 0) and values.max() / values.min() >= 10:
        getattr(ax, f"set_{which}scale")("log")


def _failed(y) -> str:
    return f"{int(np.isnan(y).sum())} of {len(y)} failed or short of t_f"


def _slug(path: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in path).strip("_")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
