"""Random-sampling success rates of an interaction directory, per category, from its manifest.

``python -m dualwarp.data.report DIR [DIR ...]`` prints one Markdown table per dataset. The
counts cover every trial that was run (the manifest's statistics), not only the stored ones,
so thinning negatives (``--keep-negatives``) does not change them.
"""

from __future__ import annotations

import argparse
import math
import sys

from dualwarp.data.parts import MultiStore, open_dataset
from dualwarp.data.store import InteractionStore


def wilson_interval(k: int, n: int, *, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion ``k / n`` (as fractions); (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def rates_table(store: InteractionStore | MultiStore) -> str:
    """Markdown table of valid / pair-success / solo / positive rates per category and in total.

    Rates are over valid trials except ``valid`` itself (over all trials); the positive column
    also gives its 95 % Wilson interval. A last line counts the invalid trials by reason. A
    sharded dataset's parts are summed; a line names the parts still collecting.
    """
    stats = store.stats()
    total = {
        k: sum(c[k] for c in stats.values())
        for k in ("trials", "valid", "success", "positive", "solo1", "solo2")
    }
    head = (f"task **{store.task}**, {len(store.shards)} rounds of "
            f"{store.config.get('pairs_per_round', '?')} pairs")
    if isinstance(store, MultiStore):
        head += f" over {store.world_size} parts"
        if store.incomplete:
            head += " (still collecting: " + ", ".join(
                f"{n} {h}/{w} positives" for n, (h, w) in store.incomplete.items()) + ")"
    lines = [
        head,
        "",
        "| category | trials | valid % | pair success % | solo 1 % | solo 2 % | positive % (95 % CI) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, c in [*stats.items(), ("**all**", total)]:
        n, v = c["trials"], c["valid"]
        lo, hi = wilson_interval(c["positive"], v)

        def pct(k: int, d: int) -> str:
            return f"{100.0 * k / d:.2f}" if d else "–"

        lines.append(
            f"| {name} | {n} | {pct(v, n)} | {pct(c['success'], v)} | {pct(c['solo1'], v)} | "
            f"{pct(c['solo2'], v)} | {pct(c['positive'], v)} ({100 * lo:.2f}–{100 * hi:.2f}) |"
        )
    bits: dict[str, int] = {}
    for c in stats.values():
        for bit, n in c.get("invalid_bits", {}).items():
            bits[bit] = bits.get(bit, 0) + n
    if bits:
        from dualwarp.sim.kernels import INVALID_REASONS

        n = max(total["trials"], 1)
        reasons = ", ".join(
            f"{INVALID_REASONS.get(int(bit), 'bit ' + bit)} {k} ({100.0 * k / n:.1f} %)"
            for bit, k in sorted(bits.items(), key=lambda kv: int(kv[0]))
        )
        lines += ["", f"invalid trials by reason (of all trials; a trial can have several): {reasons}"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dualwarp.data.report", description=__doc__.splitlines()[0]
    )
    parser.add_argument("datasets", nargs="+", help="interaction directories written by `dualwarp collect`")
    args = parser.parse_args(argv)
    for i, root in enumerate(args.datasets):
        if i:
            print()
        print(f"{root}:\n")
        print(rates_table(open_dataset(root)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
