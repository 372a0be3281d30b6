"""The plots of ``harvest evaluate``: confusion matrix, precision-recall curves, the merge study.

Apart from the report's numbers (harvest.evaluate.report) so each stays small; matplotlib is imported on
first use, headless (Agg), and every PNG is written atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harvest.evaluate.metrics import ImageResult, match_predictions, pr_curve


def plt_agg():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> None:
    import io

    from harvest.atomic import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def plot_confusion(cm: np.ndarray, names: list[str], path: Path, title: str) -> None:
    plt = plt_agg()
    labels = [*names, "background"]
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.imshow(cm, cmap="Blues")
    ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right")
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("true")
    ax.set_ylabel("predicted")
    for (i, j), v in np.ndenumerate(cm):
        if v:
            ax.text(j, i, str(v), ha="center", va="center", color="white" if v > cm.max() / 2 else "black", fontsize=8)
    ax.set_title(f"confusion matrix: {title}")
    save_figure(fig, path)
    plt.close(fig)


def plot_pr(images: list[ImageResult], names: list[str], path: Path, title: str) -> None:
    plt = plt_agg()
    fig, ax = plt.subplots(figsize=(6, 5))
    for cls, name in enumerate(names):
        tps, scores, n_gt = [], [], 0
        for im in images:
            mine = im.pred_classes == cls
            tp = match_predictions(im.pred_boxes, im.pred_scores, im.pred_classes, im.gt_boxes, im.gt_classes, [0.5])
            tps.append(tp[mine, 0])
            scores.append(im.pred_scores[mine])
            n_gt += int((im.gt_classes == cls).sum())
        if not n_gt:
            continue
        r, p = pr_curve(np.concatenate(tps), np.concatenate(scores), n_gt)
        ax.plot(np.r_[0, r], np.r_[1, p], label=f"{name} ({n_gt})")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8)
    ax.set_title(f"precision-recall at IoU 0.5: {title}")
    save_figure(fig, path)
    plt.close(fig)


def plot_study(rows: list[dict], path: Path, title: str) -> None:
    plt = plt_agg()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for conf in sorted({r["conf"] for r in rows}):
        rs = [r for r in rows if r["conf"] == conf]
        t = [r["threshold"] for r in rs]
        a1.plot(t, [r["duplicates_per_object_after"] for r in rs], marker="o", label=f"conf {conf}")
        a1.axhline(rs[0]["duplicates_per_object_before"], ls=":", lw=0.8, color=a1.lines[-1].get_color())
        a2.plot(t, [r["recall_after"] for r in rs], marker="o", label=f"conf {conf}")
        a2.axhline(rs[0]["recall_before"], ls=":", lw=0.8, color=a2.lines[-1].get_color())
    a1.set_xlabel("merge threshold (IoS)")
    a1.set_ylabel("duplicates per object (dotted: before merging)")
    a2.set_xlabel("merge threshold (IoS)")
    a2.set_ylabel("recall at IoU 0.5 (dotted: before)")
    a1.legend(fontsize=8)
    fig.suptitle(f"merge study: {title}")
    save_figure(fig, path)
    plt.close(fig)
