"""Results tables (Markdown, CSV), the bar chart (PNG) and benchmark records of an evaluation."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from dualwarp.evaluation.protocol import EvaluationResult
from dualwarp.io import write_atomic

__all__ = ["PAPER_TABLE", "load_result", "markdown_table", "write_results"]

_PAPER_ROWS = {
    "Random": (7.40, 10.40, 6.40, 3.00, 3.20, 9.00, 3.00, 6.00),
    "Heuristic": (32.40, 24.20, 54.00, 31.93, 25.80, 21.80, 38.00, 37.90),
    "M-Where2Act": (28.00, 15.67, 36.60, 5.00, 23.40, 10.67, 25.60, 13.80),
    "Ours w/o CA": (35.87, 17.53, 56.00, 28.87, 34.67, 15.33, 39.67, 38.33),
    "Ours": (48.76, 33.73, 65.53, 40.33, 42.93, 35.07, 41.80, 54.33),
}
_TASK_COLUMN = {"pushing": 0, "rotating": 1, "toppling": 2, "picking-up": 3}
PAPER_TABLE = {
    m: {t: {"test_shapes": v[i], "test_categories": v[4 + i]} for t, i in _TASK_COLUMN.items()}
    for m, v in _PAPER_ROWS.items()
}
"""The paper's Table 1: ``PAPER_TABLE[method][task][split]`` sample-success-rate [%]."""

_SPLIT_TITLE = {"test_shapes": "train categories (test shapes)", "test_categories": "test categories"}


def _rows(result: EvaluationResult) -> list[dict]:
    rows = []
    for m in result.methods:
        for split in result.success[m]:
            trials = sum(len(c) for c in result.success[m][split])
            paper = PAPER_TABLE.get(m, {}).get(result.task, {}).get(split)
            rows.append({
                "task": result.task, "method": m, "split": split,
                "sample_success_rate": round(result.rate(m, split), 2), "trials": trials,
                "invalid": result.invalid[m][split], "latency_ms": round(result.latency_ms[m], 3),
                "paper": "" if paper is None else paper, "device": result.device,
            })
    return rows


def markdown_table(result: EvaluationResult) -> str:
    """The results as a Markdown table: one row a method, one column pair (ours, paper) a split."""
    splits = list(next(iter(result.success.values())).keys())
    head = ["method"] + [f"{_SPLIT_TITLE.get(s, s)} [%]" for s in splits] + \
        [f"paper, {_SPLIT_TITLE.get(s, s)} [%]" for s in splits] + ["proposal latency [ms/scan]"]
    lines = [f"Sample-success-rate, task **{result.task}**, device {result.device}, "
             f"{result.config['configurations']} configurations x {result.config['trials']} trials, "
             f"seed {result.config['seed']}.", "",
             "| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    for m in result.methods:
        ours = [f"{result.rate(m, s):.2f}" for s in splits]
        paper = [f"{PAPER_TABLE[m][result.task][s]:.2f}" if m in PAPER_TABLE and s in
                 PAPER_TABLE[m][result.task] else "-" for s in splits]
        lines.append("| " + " | ".join([m, *ours, *paper, f"{result.latency_ms[m]:.2f}"]) + " |")
    return "\n".join(lines) + "\n"


def _csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _bar_chart(result: EvaluationResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    splits = list(next(iter(result.success.values())).keys())
    x = np.arange(len(splits))
    width = 0.8 / max(len(result.methods), 1)
    fig, ax = plt.subplots(figsize=(2.0 + 2.2 * len(splits), 3.6))
    for i, m in enumerate(result.methods):
        vals = [result.rate(m, s) for s in splits]
        ax.bar(x + (i - (len(result.methods) - 1) / 2) * width, vals, width, label=m)
        if m in PAPER_TABLE:
            pv = [PAPER_TABLE[m][result.task].get(s, np.nan) for s in splits]
            ax.scatter(x + (i - (len(result.methods) - 1) / 2) * width, pv, marker="_", s=200, color="k",
                       zorder=3)
    ax.set_xticks(x, [_SPLIT_TITLE.get(s, s) for s in splits])
    ax.set_ylabel("sample-success-rate [%]")
    ax.set_title(f"{result.task} ({result.device}); black ticks: paper")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def write_results(result: EvaluationResult, out_dir: str | os.PathLike, *, records: bool = True,
                  records_path: str | os.PathLike | None = None) -> dict[str, Path]:
    """Write ``results.json``, ``results.md``, ``results.csv`` and ``results.png`` atomically.

    Args:
        result: the evaluation.
        out_dir: directory (created).
        records: also append one ``sample_success_rate`` record per method and split, and one
            ``proposal_latency`` record per method (``dualwarp.records.append_record``).
        records_path: records file (default: the benchmark records file).

    Returns:
        The paths written, by kind (``json``, ``md``, ``csv``, ``png``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = _rows(result)
    paths = {"json": out / "results.json", "md": out / "results.md", "csv": out / "results.csv",
             "png": out / "results.png"}
    write_atomic(paths["json"], json.dumps(result.to_json(), indent=1).encode())
    write_atomic(paths["md"], markdown_table(result).encode())
    write_atomic(paths["csv"], _csv(rows).encode())
    _bar_chart(result, paths["png"])
    if records:
        from dualwarp.records import append_record

        for r in rows:
            append_record("sample_success_rate", r["sample_success_rate"], "%", result.device,
                          path=records_path,
                          extra={"task": r["task"], "method": r["method"], "split": r["split"],
                                 "trials": r["trials"]})
        for m in result.methods:
            append_record("proposal_latency", result.latency_ms[m], "ms/scan", result.device,
                          path=records_path,
                          extra={"task": result.task, "method": m, "points": result.config["points"]})
    return paths


def load_result(path: str | os.PathLike) -> EvaluationResult:
    """Read ``results.json`` back (raises ``ValueError`` naming the file when it is not one)."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
        return EvaluationResult(**d)
    except (OSError, ValueError, TypeError) as e:
        raise ValueError(f"{path}: not an evaluation results.json: {e}") from e
