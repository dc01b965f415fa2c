"""Headless figures of benchmark results (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def match_figure(per_object: dict, rows: list[dict], path: Path, title: str) -> None:
    """Two panels: mean geodesic error per object and method (log scale), and the cold
    seconds per pair per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(per_object)
    methods = list(dict.fromkeys(m for o in names for m in per_object[o]))
    colors = matplotlib.colormaps["tab10"]
    fig, (ax_err, ax_t) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [3, 1.3]})
    width = 0.8 / len(methods)
    x = np.arange(len(names))
    for i, m in enumerate(methods):
        errs = [per_object[o].get(m, {}).get("mean_error", np.nan) for o in names]
        ax_err.bar(x + (i - (len(methods) - 1) / 2) * width, errs, width, label=m, color=colors(i))
    ax_err.set_yscale("log")
    ax_err.set_xticks(x, names)
    ax_err.set_ylabel("mean geodesic error / sqrt(area)")
    ax_err.axhline(0.03, color="k", lw=0.8, ls="--")
    ax_err.text(len(names) - 0.5, 0.031, "0.03", ha="right", va="bottom", fontsize=8)
    ax_err.legend(fontsize=8, ncol=len(methods))
    ax_err.set_title(title, fontsize=10)
    times = [[r["timings"]["total"] for r in rows if r["method"] == m] for m in methods]
    ax_t.boxplot(times, showfliers=True)
    ax_t.set_xticks(np.arange(1, len(methods) + 1), methods, rotation=30, fontsize=8)
    ax_t.set_ylabel("seconds per pair, cold")
    ax_t.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table1_figure(totals: dict, paper: dict, path: Path, title: str) -> None:
    """Per method, the four totals (lift, rotate, shake, part in %): measured bars beside
    the paper's Table I."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tests = [t for t in ("lift", "rotate", "shake", "part") if any(totals[m].get(t) is not None for m in totals)]
    methods = list(totals)
    fig, axes = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 3.8), squeeze=False)
    x = np.arange(len(tests))
    for ax, m in zip(axes[0], methods):
        measured = [totals[m].get(t) or 0.0 for t in tests]
        published = [paper.get(m, {}).get(t, np.nan) for t in tests]
        ax.bar(x - 0.2, published, 0.4, label="paper", color="0.7")
        bars = ax.bar(x + 0.2, measured, 0.4, label="fmgrasp (measured)", color="tab:blue")
        for b, v in zip(bars, measured):
            ax.text(b.get_x() + b.get_width() / 2, v + 1, f"{v:.0f}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(x, tests)
        ax.set_ylim(0, 112)
        n = totals[m]["trials"]
        ax.set_title(f"{m.upper()} ({n} trial{'s' * (n != 1)})")
        ax.set_ylabel("success (%)")
    axes[0][0].legend(loc="lower left", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
