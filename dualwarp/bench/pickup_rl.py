"""Pick-up data success per category, random vs RL (the paper's Table 2), and the time to 10k positives.

``python -m dualwarp.bench.pickup_rl --device cuda --out /tmp/pickup_rl``

1. Builds the random pick-up source on each split (train, test_categories) and, on CUDA, runs one warm-up
   round each (kernel compilation, graph capture; timed apart).
2. Random: ``--random-rounds`` rounds of the released random sampler per split; per category, the
   share of valid trials that are positives (pair succeeds, neither solo replay does).
3. RL: from no policy, trains the single-gripper prior and the PPO policy on each split, as
   ``dualwarp collect --sampler rl`` trains one per category set (``<out>/sampler-<split>``;
   :func:`dualwarp.rl.collect.prepare_sampler`; a ``--out`` holding them reuses them and their
   recorded training times; ``--shared-policy``: the train split's for every split), then
   ``--rl-rounds`` RL rounds per split, the same statistics.
4. Collects ``--positives`` (default 10,000) RL positives on the train split into ``<out>/data``
   with :func:`dualwarp.trials.collect.collect`; the wall time from no policy to that count is prior
   + PPO training + collection. ``--max-seconds`` bounds one call's collection; a later call with
   the same ``--out`` resumes it and adds up the time (kept in ``<out>/bench_state.json``, with the
   random rates, so a call cut off during PPO does not run them again).

Prints a markdown table (category, split, random %, untrained actor %: the same prior with both
grippers top-down, PPO's starting point; RL %, RL / random) and appends
``pickup_rl_over_random_min_ratio`` (the worst category's ratio; a category without a random
positive counts its random rate as 1 / its valid trials, so the ratio is a lower bound there) and
``pickup_10k_positives_minutes`` (only once the collection is complete).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

from dualwarp.records import append_record


def _tally(data, counts: dict) -> None:
    """Add a round's valid trials and positives per category to ``counts``."""
    import numpy as np

    cats = np.asarray(data.categories)[data.trials["scene"].numpy()]
    valid = data.trials["valid"].numpy()
    positive = data.trials["positive"].numpy()
    for c in np.unique(cats):
        m = cats == c
        counts[str(c)][0] += int(valid[m].sum())
        counts[str(c)][1] += int((positive[m] & valid[m]).sum())


def _rates(source, rounds: int, seed: int) -> dict:
    counts: dict = defaultdict(lambda: [0, 0])
    for r in range(rounds):
        _tally(source.run_round(r, seed + r).cpu(), counts)
    return dict(counts)


def _load_state(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def main(argv: list[str] | None = None, *,
         prog: str = "python -m dualwarp.bench.pickup_rl") -> int:
    import torch

    from dualwarp.io import write_atomic
    from dualwarp.rl.collect import RLRoundSource, RLSamplerConfig, prepare_sampler
    from dualwarp.rl.policy import make_runner
    from dualwarp.sim.physics import device_name
    from dualwarp.trials.collect import EngineRoundSource, EngineSourceConfig, collect

    p = argparse.ArgumentParser(
        prog=prog, description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--device", help="torch/Warp device (default: CUDA when available)")
    p.add_argument("--out", required=True, help="directory for the sampler, the dataset and the bench state")
    p.add_argument("--pairs-per-round", type=int, help="trials per round (default 1024 on CUDA, 4 on CPU)")
    p.add_argument("--points", type=int, help="points per scan (default 8192 on CUDA, 512 on CPU)")
    p.add_argument("--image-size", type=int, default=448, help="camera resolution [pixels]")
    p.add_argument("--random-rounds", type=int, default=20, help="random rounds per split")
    p.add_argument("--rl-rounds", type=int, default=5, help="RL rounds per split")
    p.add_argument("--prior", choices=("learned", "geometric"), default="learned", help="contact-point prior")
    p.add_argument("--prior-rounds", type=int, default=4, help="single-gripper rounds for the prior")
    p.add_argument("--prior-epochs", type=int, default=5, help="critic and affordance epochs of the prior")
    p.add_argument("--ppo-iterations", type=int, default=100, help="PPO iterations when no policy is found")
    p.add_argument("--positives", type=int, default=10_000, help="RL positives to collect (0: skip)")
    p.add_argument("--max-seconds", type=float, help="bound on this call's collection [s] (resumable)")
    p.add_argument(
        "--splits",
        nargs="+",
        default=["train", "test_categories"],
        help="catalog splits to report (train, test_shapes, test_categories)",
    )
    p.add_argument(
        "--solo-replays",
        choices=("all", "pair_successes"),
        default="pair_successes",
        help="solo replays of every trial, or of the successful pairs only (same verdicts, fewer "
        "world-steps: PPO then steps B worlds, not 3 B)",
    )
    p.add_argument(
        "--shared-policy",
        action="store_true",
        help="score every split with the train split's prior and policy (default: each split trains "
        "its own, as `dualwarp collect --sampler rl` does for each dataset)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed")
    p.add_argument(
        "--skip-table",
        action="store_true",
        help="skip the random/RL rates (e.g. a later call that only resumes the collection)",
    )
    args = p.parse_args(argv)

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    cpu = device.startswith("cpu")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / "bench_state.json"
    state = _load_state(state_path)
    dev_name = device_name(device)
    base_cfg = dict(
        pairs_per_round=args.pairs_per_round or (4 if cpu else 1024),
        points=args.points or (512 if cpu else 8192),
        image_size=args.image_size,
        solo_replays=args.solo_replays,
    )
    if "train" not in args.splits:
        raise SystemExit("--splits must include train (the policy trains there)")
    sources, warmups = {}, {}
    for split in ["train"] if args.skip_table else args.splits:
        t = time.perf_counter()
        sources[split] = EngineRoundSource(
            "picking-up", config=EngineSourceConfig(split=split, **base_cfg), device=device
        )
        if not cpu:  # compiles and captures the CUDA graphs, so the rates below time steady rounds
            sources[split].run_round(0, seed=987654 + len(split))
        warmups[split] = time.perf_counter() - t
    print(
        f"device {dev_name}; build + warm-up [s]: {json.dumps({k: round(v, 1) for k, v in warmups.items()})}"
    )

    # The random rates are kept in the bench state, so a call cut off during PPO does not redo them.
    random_key = json.dumps({**base_cfg, "solo_replays": args.solo_replays, "rounds": args.random_rounds,
                             "seed": args.seed}, sort_keys=True)
    random_counts = {}
    if not args.skip_table:
        kept = state.get("random", {}).get(random_key, {})
        for split, src in sources.items():
            if split not in kept:
                kept[split] = _rates(src, args.random_rounds, args.seed * 1000 + 1)
                state.setdefault("random", {})[random_key] = kept
                write_atomic(state_path, json.dumps(state, indent=2) + "\n")
            random_counts[split] = kept[split]

    rl_cfg = RLSamplerConfig(
        prior=args.prior,
        prior_rounds=args.prior_rounds,
        prior_critic_epochs=args.prior_epochs,
        prior_affordance_epochs=args.prior_epochs,
        ppo_iterations=args.ppo_iterations,
        seed=args.seed,
    )
    rl_sources, train_times = {}, {}
    for split in sorted(sources, key=lambda name: name != "train"):  # train first
        src = sources[split]
        if split != "train" and args.shared_policy:
            train_rl = rl_sources["train"]
            rl_sources[split] = RLRoundSource(
                src, train_rl.prior, train_rl.runner, config=rl_cfg, policy_id=train_rl.policy_id
            )
            continue
        t = time.perf_counter()
        rl_sources[split] = prepare_sampler(src, out / f"sampler-{split}", config=rl_cfg)
        record = json.loads((out / f"sampler-{split}" / "sampler.json").read_text())
        train_times[split] = float(record.get("prior_seconds", 0.0)) + float(record.get("ppo_seconds", 0.0))
        print(f"{split} sampler ready in {time.perf_counter() - t:.1f} s this call; training recorded "
              f"{train_times[split]:.1f} s")
    train_rl, train_seconds = rl_sources["train"], train_times["train"]
    rl_counts, fixed_counts = {}, {}
    if not args.skip_table:
        rl_counts = {s: _rates(src, args.rl_rounds, args.seed * 1000 + 500) for s, src in rl_sources.items()}
        # The same prior and rounds with an untrained actor at its mean (both grippers top-down): what
        # PPO started from, so the table shows what training added.
        untrained = make_runner(train_rl.env)
        fixed_counts = {
            s: _rates(RLRoundSource(src.base, src.prior, untrained, config=replace(rl_cfg, stochastic=False),
                                    policy_id="untrained"), args.rl_rounds, args.seed * 1000 + 500)
            for s, src in rl_sources.items()
        }

    rows, ratios = [], []
    for split in random_counts:
        for cat in sorted(set(random_counts[split]) | set(rl_counts[split])):
            rn, rp = random_counts[split].get(cat, [0, 0])
            ln, lp = rl_counts[split].get(cat, [0, 0])
            fn, fp = fixed_counts[split].get(cat, [0, 0])
            r_rate = rp / rn if rn else float("nan")
            l_rate = lp / ln if ln else float("nan")
            f_rate = fp / fn if fn else float("nan")
            bound = rp == 0 and rn > 0
            ratio = l_rate / (max(rp, 1) / rn) if rn and ln else float("nan")
            ratios.append(ratio)
            rows.append(
                f"| {cat} | {split} | {rn} | {100 * r_rate:.3f} | {fn} | {100 * f_rate:.2f} | {ln} | "
                f"{100 * l_rate:.2f} | {'>= ' if bound else ''}{ratio:.1f} |"
            )
    if rows:
        print(
            "| category | split | random valid trials | random positive % | untrained actor valid trials "
            "| untrained actor positive % | RL valid trials | RL positive % | RL / random |"
        )
        print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        print("\n".join(rows))
    finite = [r for r in ratios if r == r]
    extra = {
        "pairs_per_round": base_cfg["pairs_per_round"],
        "random_rounds": args.random_rounds,
        "rl_rounds": args.rl_rounds,
        "ppo_iterations": args.ppo_iterations,
        "prior": args.prior,
        "solo_replays": args.solo_replays,
        "shared_policy": args.shared_policy,
    }
    if finite:
        worst = min(finite)
        print(f"pickup_rl_over_random_min_ratio = {worst:.2f}")
        append_record("pickup_rl_over_random_min_ratio", worst, "ratio", dev_name, extra=extra)

    if args.positives > 0:
        summary = collect(
            train_rl,
            out / "data",
            positives=args.positives,
            seed=args.seed,
            max_seconds=args.max_seconds,
            progress=True,
        )
        state["collect_seconds"] = float(state.get("collect_seconds", 0.0)) + summary.seconds
        write_atomic(state_path, json.dumps(state, indent=2) + "\n")
        total_min = (train_seconds + state["collect_seconds"]) / 60.0
        if summary.complete:
            print(
                f"pickup_10k_positives_minutes = {total_min:.2f} ({args.positives} positives; training "
                f"{train_seconds / 60:.2f} min + collection {state['collect_seconds'] / 60:.2f} min)"
            )
            append_record(
                "pickup_10k_positives_minutes",
                total_min,
                "min",
                dev_name,
                extra={**extra, "positives": args.positives},
            )
        else:
            print(
                f"collection incomplete: {summary.positives} of {args.positives} positives after "
                f"{total_min:.2f} min; run the same command again to continue (no record written)"
            )
    return 0


if __name__ == "__main__":
    from dualwarp.warp_interop import quiet_warp

    quiet_warp()  # DUALWARP_VERBOSE=1 keeps Warp's banner and module lines
    sys.exit(main())
