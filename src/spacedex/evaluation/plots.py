"""PNG figures: success by category and by layer (per method, Wilson error bars), failure
breakdown, and fingertip force-intensity profiles of one cuboid and one near-spherical grasp
(the paper's tactile figure, from the recorded reduced tactile of the target's grasp)."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from spacedex.io import atomic_write_bytes

CATEGORY_LABELS = {
    "cuboid": "Rigid Cuboids",
    "cylinder": "Rigid Cylinders",
    "spherical": "Near-spherical",
    "deformable": "Deformable",
}
CATEGORY_ORDER = ("cuboid", "cylinder", "spherical", "deformable")  # Table II's row order
FINGERS = ("thumb", "index", "middle", "ring", "little")


def _figure(width: float = 6.4, height: float = 3.6):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, *plt.subplots(figsize=(width, height))


def _save(plt, fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _grouped_rates(
    summaries: Mapping[str, Mapping[str, Any]],
    section: str,
    keys: Sequence[str],
    labels: Sequence[str],
    title: str,
    path: Path,
) -> Path:
    plt, fig, ax = _figure()
    n = len(summaries)
    width = 0.8 / max(n, 1)
    x = np.arange(len(keys))
    for j, (method, s) in enumerate(summaries.items()):
        rates = [s[section][k] for k in keys]
        y = np.array([100 * r["rate"] if r["trials"] else 0.0 for r in rates])
        lo = np.array([100 * r["ci95"][0] for r in rates])
        hi = np.array([100 * r["ci95"][1] for r in rates])
        err = np.vstack([np.maximum(y - lo, 0), np.maximum(hi - y, 0)])
        ax.bar(x + (j - (n - 1) / 2) * width, y, width, yerr=err, capsize=3, label=method)
    ax.set_xticks(x, labels)
    ax.set_ylim(0, 105)
    ax.set_ylabel("success rate (%)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _save(plt, fig, path)


def plot_success_by_category(summaries: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    keys = [*CATEGORY_ORDER, "overall"]
    patched = {
        m: {**s, "cat_all": {**s["per_category"], "overall": s["overall"]}}
        for m, s in summaries.items()
    }
    labels = [CATEGORY_LABELS[c] for c in CATEGORY_ORDER] + ["Overall"]
    return _grouped_rates(
        patched, "cat_all", keys, labels, "Success by category (95% Wilson)", path
    )


def plot_success_by_layer(summaries: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    keys = ["1", "2", "3"]
    labels = ["layer 1 (bottom)", "layer 2", "layer 3 (top)"]
    return _grouped_rates(summaries, "per_layer", keys, labels, "Success by shelf layer", path)


def plot_failure_breakdown(summaries: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    from spacedex.evaluation.failures import FAILURE_CLASSES

    plt, fig, ax = _figure(7.0, 3.8)
    classes = list(FAILURE_CLASSES)
    methods = list(summaries)
    left = np.zeros(len(methods))
    cmap = plt.get_cmap("tab10")
    for i, c in enumerate(classes):
        counts = np.array([summaries[m]["failures"].get(c, 0) for m in methods], float)
        if counts.sum() == 0:
            continue
        ax.barh(methods, counts, left=left, color=cmap(i % 10), label=FAILURE_CLASSES[c][0])
        left += counts
    ax.set_xlabel("failed trials")
    ax.set_title("Failure breakdown")
    if left.sum() > 0:
        ax.legend(fontsize=7, loc="lower right")
    else:
        ax.text(0.5, 0.5, "no failures", transform=ax.transAxes, ha="center")
    return _save(plt, fig, path)


def pick_tactile_trial(records: Sequence[dict], category: str) -> dict | None:
    """The trial of a category to show: a success with the largest peak force, else any trial
    with contact (largest peak), else None."""
    cands = [r for r in records if r.get("category") == category and r.get("tactile_trace")]

    def peak(r: dict) -> float:
        return float(np.max(np.asarray(r["tactile_trace"], float).sum(axis=1)))

    with_contact = [r for r in cands if peak(r) > 0]
    wins = [r for r in with_contact if r.get("success")]
    pool = wins or with_contact
    return max(pool, key=peak) if pool else None


def plot_tactile_profiles(records: Sequence[dict], path: Path) -> tuple[Path, dict[str, Any]]:
    """Per-finger reduced force over time, (a) cuboid and (b) near-spherical grasp."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.2), sharex=False)
    chosen: dict[str, Any] = {}
    for ax, (tag, cat) in zip(axes, (("(a)", "cuboid"), ("(b)", "spherical")), strict=True):
        r = pick_tactile_trial(records, cat)
        label = CATEGORY_LABELS[cat].rstrip("s") if cat == "cuboid" else "Near-spherical object"
        if r is None:
            ax.text(0.5, 0.5, f"no {cat} grasp with fingertip contact recorded",
                    transform=ax.transAxes, ha="center", va="center")  # fmt: skip
            ax.set_title(f"{tag} {label} grasp")
            chosen[cat] = None
            continue
        f = np.asarray(r["tactile_trace"], float)
        t = np.arange(1, len(f) + 1) / float(r.get("control_hz", 20.0))
        for k, name in enumerate(FINGERS):
            ax.plot(t, f[:, k], label=name, lw=1.4)
        ax.set_ylabel("force intensity (N)")
        outcome = "success" if r["success"] else (r.get("failure") or "failed")
        ax.set_title(f"{tag} {label} grasp: {r['object']} (trial {r['index']}, {outcome})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=5, loc="upper left")
        chosen[cat] = {"trial_id": r["trial_id"], "index": r["index"], "object": r["object"],
                       "success": r["success"], "first_contact_s": first_contacts(f, t)}  # fmt: skip
    axes[-1].set_xlabel("time since the grasp sub-task started (s)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue()), chosen


def first_contacts(
    f: np.ndarray, t: np.ndarray, threshold: float = 0.05
) -> dict[str, float | None]:
    """Time each finger first exceeds ``threshold`` N (the staggered vs synchronous onset)."""
    out: dict[str, float | None] = {}
    for k, name in enumerate(FINGERS):
        hit = np.flatnonzero(f[:, k] > threshold)
        out[name] = float(t[hit[0]]) if hit.size else None
    return out
