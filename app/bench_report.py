"""Shared pieces of the paper-style benchmarks: rate and latency statistics, markdown tables,
and matplotlib plots written into the report folder (``bench-results/`` by default).

Pure functions over plain Python values; matplotlib is imported only when a plot is drawn
(with the non-interactive Agg backend, so benchmarks run headless).
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95 % (default ``z``) Wilson score interval of a success rate; (0, 1) for no trials.

    Wilson rather than the normal approximation: with few trials and rates near 0 or 1 the
    normal interval leaves [0, 1] or collapses to a point."""
    if trials < 0 or not 0 <= successes <= max(trials, 0):
        raise ValueError(
            f"wilson_interval: need 0 <= successes <= trials, got {successes}/{trials}"
        )
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    d = 1 + z * z / trials
    c = (p + z * z / (2 * trials)) / d
    h = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / d
    return max(0.0, c - h), min(1.0, c + h)


def rate(successes: int, trials: int) -> dict[str, Any]:
    """``{"successes", "trials", "rate", "ci95"}``; rate is None for no trials."""
    lo, hi = wilson_interval(successes, trials)
    return {
        "successes": int(successes),
        "trials": int(trials),
        "rate": None if trials == 0 else round(successes / trials, 4),
        "ci95": [round(lo, 4), round(hi, 4)],
    }


def percentile(values: Sequence[float], fraction: float) -> float:
    """The ``fraction`` (0-1) quantile of ``values``, interpolated linearly between order
    statistics (numpy's default); NaN for no values (NaNs are dropped first)."""
    if not 0 <= fraction <= 1:
        raise ValueError(f"percentile: fraction must lie in [0, 1], got {fraction}")
    v = sorted(float(x) for x in values if x is not None and not math.isnan(float(x)))
    if not v:
        return math.nan
    pos = fraction * (len(v) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (v[hi] - v[lo]) * (pos - lo)


def spread(values: Sequence[float]) -> dict[str, Any]:
    """Median and spread of ``values`` (seconds, ...): n, median, p10, p90, min, max, mean
    and standard deviation; None entries for no values (NaNs are dropped first)."""
    v = sorted(float(x) for x in values if x is not None and not math.isnan(float(x)))
    if not v:
        keys = ("median", "p10", "p90", "min", "max", "mean", "std")
        return {"n": 0, **dict.fromkeys(keys)}

    return {
        "n": len(v),
        "median": statistics.median(v),
        "p10": percentile(v, 0.1),
        "p90": percentile(v, 0.9),
        "min": v[0],
        "max": v[-1],
        "mean": statistics.fmean(v),
        "std": statistics.pstdev(v) if len(v) > 1 else 0.0,
    }


def fmt_rate(r: Mapping[str, Any]) -> str:
    """``"85.0 % (17/20, 95 % CI 64-95)"`` or ``"– (0 trials)"``."""
    if not r["trials"]:
        return "– (0 trials)"
    lo, hi = r["ci95"]
    return (
        f"{100 * r['rate']:.1f} % ({r['successes']}/{r['trials']}, "
        f"CI {100 * lo:.0f}–{100 * hi:.0f} %)"
    )


def fmt_seconds(s: Mapping[str, Any]) -> str:
    """``"0.123 s [0.100–0.150] (n=12)"``: median [p10–p90]."""
    if not s["n"]:
        return "–"
    return f"{s['median']:.3f} s [{s['p10']:.3f}–{s['p90']:.3f}] (n={s['n']})"


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub markdown table; cells are ``str()``-ed and ``|`` escaped."""
    if not headers:
        raise ValueError("markdown_table: no headers")
    for i, r in enumerate(rows):
        if len(r) != len(headers):
            raise ValueError(
                f"markdown_table: row {i} has {len(r)} cells, the header has {len(headers)}"
            )

    def cell(x: Any) -> str:
        return str(x).replace("|", "\\|").replace("\n", " ")

    lines = [
        "| " + " | ".join(cell(h) for h in headers) + " |",
        "|" + "|".join("---" for _ in headers) + "|",
    ]
    lines += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_success_bars(
    path: str | Path,
    groups: Mapping[str, Mapping[str, Any]],  # label -> rate() dict
    title: str,
    targets: Mapping[str, float] | None = None,  # label -> target rate in [0, 1]
) -> Path:
    """Bar chart of success rates with Wilson 95 % intervals and trial counts; targets as
    short horizontal marks. Returns the written path (PNG)."""
    plt = _pyplot()
    labels = list(groups)
    vals = [100 * (groups[k]["rate"] or 0.0) for k in labels]
    lo = [v - 100 * groups[k]["ci95"][0] for k, v in zip(labels, vals, strict=True)]
    hi = [100 * groups[k]["ci95"][1] - v for k, v in zip(labels, vals, strict=True)]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(labels) + 1.5), 3.6))
    x = list(range(len(labels)))
    ax.bar(x, vals, yerr=[lo, hi], capsize=4, color="#4c78a8")
    for i, k in enumerate(labels):
        g = groups[k]
        inside = vals[i] > 12  # a label on an empty bar would be white on white
        ax.text(
            i,
            2,
            f"{g['successes']}/{g['trials']}",
            ha="center",
            va="bottom",
            color="white" if inside else "black",
        )
        if targets and k in targets:
            ax.hlines(100 * targets[k], i - 0.4, i + 0.4, colors="#e45756", linewidth=2)
    ax.set_xticks(x, labels, rotation=20, ha="right")
    ax.set_ylim(0, 105)
    ax.set_ylabel("success [%]")
    ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_paired_bars(
    path: str | Path,
    labels: Sequence[str],
    series: Mapping[str, Sequence[float]],  # name -> one value per label
    title: str,
    ylabel: str,
) -> Path:
    """Grouped bars (one group per label, one bar per series), e.g. IoU of two methods."""
    plt = _pyplot()
    names = list(series)
    for k in names:
        if len(series[k]) != len(labels):
            raise ValueError(
                f"plot_paired_bars: series {k!r} has {len(series[k])} values for "
                f"{len(labels)} labels"
            )
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(labels) + 2.0), 3.6))
    width = 0.8 / max(1, len(names))
    for j, k in enumerate(names):
        x = [i + (j - (len(names) - 1) / 2) * width for i in range(len(labels))]
        ax.bar(x, list(series[k]), width=width, label=k)
    ax.set_xticks(range(len(labels)), list(labels), rotation=20, ha="right")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_latency_boxes(
    path: str | Path,
    samples: Mapping[str, Sequence[float]],  # stage -> seconds
    title: str,
    log_scale: bool = True,
) -> Path:
    """Box plot of per-stage latencies (one box per stage, n in the tick label)."""
    plt = _pyplot()
    labels = [k for k, v in samples.items() if len(v)]
    data = [list(samples[k]) for k in labels]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(labels) + 1.5), 3.6))
    if data:
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(
            range(1, len(labels) + 1),
            [f"{k}\n(n={len(d)})" for k, d in zip(labels, data, strict=True)],
        )
        if log_scale and min(min(d) for d in data) > 0:
            ax.set_yscale("log")
    ax.set_ylabel("seconds")
    ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_markdown(path: str | Path, text: str) -> Path:
    """Write a markdown report (folder created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def start_jsonl(path: str | Path) -> Path:
    """An empty JSON-lines file (folder created) for :func:`append_jsonl`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("")
    return path


def append_jsonl(path: str | Path, record: Mapping[str, Any]) -> None:
    """Append one record as a JSON line (progress that survives an interrupted run)."""
    with open(path, "a") as f:
        f.write(json.dumps(record, default=float) + "\n")


def loadavg() -> list[str]:
    """The 1/5/15-minute load averages (timings on a shared machine need them)."""
    try:
        with open("/proc/loadavg") as f:
            return f.read().split()[:3]
    except OSError:
        return []
