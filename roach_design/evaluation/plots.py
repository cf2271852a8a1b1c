"""Pictures of evaluations: transition diagrams, the primitive I map, time to success."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no screen
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# node positions, as the paper's Figures 4.5 and 4.7 lay them out
NODES = {"Start": (0.0, 0.5), "Aligned": (0.3, 0.5), "Pitched Up": (0.62, 0.5), "Success": (0.95, 0.5),
         "Flip Over": (0.62, 0.05), "Lateral": (0.62, 0.95)}
COLOURS = {"Success": "#4caf50", "Flip Over": "#e53935", "Lateral": "#fb8c00"}


def transition_diagram(summary: dict[str, Any], path: str | Path, title: str = "") -> Path:
    fig, ax = plt.subplots(figsize=(7.5, 6.4))
    ax.set_xlim(-0.12, 1.08)
    ax.set_ylim(-0.08, 1.08)
    ax.set_aspect("equal")
    ax.axis("off")
    visited = {t["from"] for t in summary["transitions"]} | {t["to"] for t in summary["transitions"]}
    visited |= {s for s, c in summary.get("outcome_counts", {}).items() if c}
    for name, (x, y) in NODES.items():
        if name not in visited:
            continue
        ax.add_patch(plt.Circle((x, y), 0.075, color=COLOURS.get(name, "#90caf9"), alpha=0.9, zorder=2))
        ax.text(x, y, name.replace(" ", "\n"), ha="center", va="center", fontsize=8, zorder=3)
    for t in summary["transitions"]:
        (x0, y0), (x1, y1) = NODES[t["from"]], NODES[t["to"]]
        rad = 0.35 if x1 < x0 else 0.1
        ax.annotate("", xy=(x1, y1), xytext=(x0, y0), zorder=1,
                    arrowprops=dict(arrowstyle="-|>", lw=0.8 + 3 * t["probability"], color="#455a64",
                                    shrinkA=22, shrinkB=22, connectionstyle=f"arc3,rad={rad}"))
        backwards = x1 < x0
        mx = (x0 + x1) / 2
        my = (y0 + y1) / 2 + ((0.12 if backwards else -0.12) if y0 == y1 else 0.0)
        lo, hi = t["ci95"]
        ax.text(mx, my, f"{t['probability']:.3f}\n[{lo:.2f}, {hi:.2f}]", fontsize=7, ha="center",
                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
    left = summary.get("unresolved", 0)
    horizon = f" of up to {summary['horizon_s']:g} s" if "horizon_s" in summary else ""
    ax.set_title(title or f"{summary.get('scenario', '')} on {summary.get('obstacle', '')}: "
                 f"{summary['episodes']} episodes{horizon}"
                 + (f", {left} unresolved at the end (no exit, left out)" if left else ""), fontsize=10)
    return _save(fig, path)


def time_to_success_histogram(times: list[float], path: str | Path, title: str = "") -> Path:
    fig, ax = plt.subplots(figsize=(5, 3.2))
    if times:
        ax.hist(times, bins=min(20, max(5, len(times) // 3)), color="#42a5f5", edgecolor="white")
        ax.axvline(float(np.mean(times)), color="k", lw=1, ls="--", label=f"mean {np.mean(times):.1f} s")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no successful episode", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("time to success (s)")
    ax.set_ylabel("episodes")
    ax.set_title(title or "time to success", fontsize=10)
    return _save(fig, path)


def success_map(points: list[dict[str, float]], path: str | Path, yaw_noise_deg: float = 15.0) -> Path:
    """Primitive I (Figure 4.2): success at each back-robot start, with its yaw bounds."""
    fig, ax = plt.subplots(figsize=(6, 4))
    xs, ys = [p["x2"] for p in points], [p["y2"] for p in points]
    sc = ax.scatter(xs, ys, c=[p["success_rate"] for p in points], cmap="viridis", vmin=0, vmax=1, s=160,
                    edgecolors="k", zorder=3)
    for p in points:
        heading = np.arctan2(-p["y2"], -p["x2"])
        for d in (-yaw_noise_deg, yaw_noise_deg):
            a = heading + np.radians(d)
            ax.plot([p["x2"], p["x2"] + 0.04 * np.cos(a)], [p["y2"], p["y2"] + 0.04 * np.sin(a)], "k-", lw=0.7)
        ax.text(p["x2"], p["y2"] - 0.028, f"{p['success_rate']:.2f}", ha="center", fontsize=7)
    ax.plot([0], [0], "s", color="#fdd835", ms=14, mec="k", label="front robot")
    ax.set_xlabel("x2 (m)")
    ax.set_ylabel("y2 (m)")
    ax.set_aspect("equal")
    ax.legend(fontsize=8, loc="upper right")
    fig.colorbar(sc, ax=ax, label="P(aligned within 10 s)")
    ax.set_title("Primitive I: probability of aligning by start position", fontsize=10)
    return _save(fig, path)


def _save(fig: Any, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
