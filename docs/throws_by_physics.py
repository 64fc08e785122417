"""Success split by each throw's randomised physics: object friction, mass scale, PD gains, latencies, mode.

`evaluate.py --paired-tosses` draws every counted throw's physics up front (CatchEnvCfg.toss_table) and lists it with
each throw in results.json ("throws"); this pools the throws of one policy's reports and prints its success in bins
of each quantity (thirds of the spread for a continuous one, each value for a discrete one), with Wilson 95%
intervals: is the grasp friction-limited, or mass-limited?

Reports written before the physics was listed hold only the throws' indices: --rebuild draws their table again on
this machine from the seed and size in each report's meta. The table is drawn on the env's device from its
generator, so only a report made on the CPU is rebuilt exactly (the objects are checked against the listed ones).

With --by-object KEY it also prints the success of each object in each bin of KEY (e.g. scale_idx: which objects
fail at which size); with --by ROW COL the success in each cell of two keys (e.g. flight reach: do the short flights
fail where the arm has far to go?); with --outcomes KEY how the throws of each bin of KEY ended (missed, ricochet,
slipped, ...). Besides the physics, reports written since the fifty-fifth session list each throw's flight time to
the target and the palm's distance from the target at launch ("flight", "reach", binned as evaluate.py's tables).

Run from the repository root, e.g.
    python docs/throws_by_physics.py results/s54_bounds_ab_h100/bounds_u2694_seed?      # GPU sets listing physics
    python docs/throws_by_physics.py --by-object scale_idx results/s54_bounds_ab_h100/bounds_u2694_seed?
    python docs/throws_by_physics.py --by flight reach --outcomes flight results/teacher_s55_u2865_flight_cpu
    python docs/throws_by_physics.py --rebuild results/teacher_s52_u2360_paired_cpu     # a CPU report from before
"""

import argparse
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from evaluate import FLIGHT_BINS, REACH_BINS, THROW_PHYSICS, bin_index, bin_labels, wilson  # noqa: E402
from pool_seeds import read_report  # noqa: E402 (docs/, beside this file)


# what each throw may be split by: its randomised physics, then what its launch asked of the arm (newer reports only)
GEOMETRY = {"flight": FLIGHT_BINS, "reach": REACH_BINS}
KEYS = THROW_PHYSICS + tuple(GEOMETRY)


def rebuilt_physics(meta: dict, listed_objects: list[int], index: np.ndarray) -> dict[str, np.ndarray]:
    """The report's toss table drawn again on the CPU (same seed, same size: the same rows), at the listed indices."""
    import warp as wp
    wp.config.enable_backward, wp.config.quiet = False, True
    import evaluate as ev
    from env import CatchEnv
    if meta.get("device") != "cpu":
        raise SystemExit(f"--rebuild: the report was made on {meta.get('device_name')}, whose table a CPU draw does "
                         "not reproduce")
    args = ev.EvalArgs(device="cpu", num_envs=meta["num_envs"], episodes_per_object=meta["episodes_per_object"],
                       warmup_episodes=meta["warmup_episodes"], paired_tosses=True, seed=meta["seed"],
                       bench_tosses="none", overhand_share=meta.get("overhand_share"), manifest=meta.get("manifest"))
    cfg = ev.make_env_cfg(args, meta["split"])
    if cfg.toss_table != meta["toss_table"]:
        raise SystemExit(f"--rebuild: a table of {cfg.toss_table} rows, the report's had {meta['toss_table']}")
    env = CatchEnv(2, device="cpu", cfg=cfg)  # the table depends on the seed and its size, not on the world count
    if not np.array_equal(env.toss_rows["object"].cpu().numpy()[index % cfg.toss_table], np.asarray(listed_objects)):
        raise SystemExit("--rebuild: the rebuilt table's objects differ from the report's: not the same draws")
    return ev.throw_physics(env, index)


def load_throws(paths: list[str], rebuild: bool) -> tuple[dict[str, np.ndarray], list[str]]:
    """The reports' throws pooled (success, object index, physics), and the objects' names the indices refer to."""
    pooled: dict[str, list] = {}
    names = None
    for path in paths:
        res = read_report(path)
        if names is None:
            names = list(res["meta"].get("objects") or [])
        elif list(res["meta"].get("objects") or []) != names:
            raise SystemExit(f"{path}: another object list than the first report's: not one protocol's throws")
        throws = res.get("throws")
        if not throws:
            raise SystemExit(f"{path}: no throws listed (evaluate it with --paired-tosses)")
        index = np.asarray(throws["index"])
        physics = {k: np.asarray(throws[k]) for k in THROW_PHYSICS if k in throws}
        if len(physics) < len(THROW_PHYSICS):
            if not rebuild:
                raise SystemExit(f"{path}: its throws carry no physics (written before it was listed): --rebuild")
            physics = rebuilt_physics(res["meta"], throws["object"], index)
        geometry = {k: np.asarray(throws[k], float) for k in GEOMETRY if k in throws}
        outcome = {"outcome": np.asarray(throws["outcome"])} if "outcome" in throws else {}
        for k, v in {"success": np.asarray(throws["success"], bool), "object": np.asarray(throws["object"]),
                     **outcome, **physics, **geometry}.items():
            pooled.setdefault(k, []).append(v)
    lengths = {k: sum(len(x) for x in v) for k, v in pooled.items()}
    # a key some reports lack (flight and reach before they were listed) is dropped, not misaligned
    return {k: np.concatenate(v) for k, v in pooled.items() if lengths[k] == lengths["success"]}, names


def key_bins(throws: dict[str, np.ndarray], key: str) -> tuple[list[str], np.ndarray]:
    """(labels, each throw's bin) of KEY: evaluate.py's bins for flight and reach, else bins_of."""
    if key not in throws:
        raise SystemExit(f"{key}: not listed in every report's throws (flight and reach: reports written since the "
                         "fifty-fifth session)")
    if key in GEOMETRY:
        return bin_labels(GEOMETRY[key]), np.asarray(bin_index(throws[key], GEOMETRY[key]))
    return bins_of(throws[key])


def bins_of(values: np.ndarray) -> tuple[list[str], np.ndarray]:
    """(labels, each value's bin): each value of a discrete quantity (a mode, a scale's index, a latency in steps),
    else thirds of its spread."""
    distinct = np.unique(values)
    if len(distinct) <= 8 and np.all(distinct == np.round(distinct)):
        return [f"{v:g}" for v in distinct], np.searchsorted(distinct, values)
    edges = np.linspace(values.min(), values.max(), 4)
    return ([f"{edges[b]:.2f}-{edges[b + 1]:.2f}" for b in range(3)],
            np.clip(np.searchsorted(edges, values, side="right") - 1, 0, 2))


def split(labels: list[str], bins: np.ndarray, success: np.ndarray) -> list[tuple[str, int, int]]:
    """(label, caught, throws) per bin (an empty bin left out)."""
    return [(label, int(success[bins == b].sum()), int((bins == b).sum())) for b, label in enumerate(labels)
            if (bins == b).any()]


def cross(rows: list[tuple[str, np.ndarray]], col_labels: list[str], col_bins: np.ndarray,
          success: np.ndarray) -> dict[str, list[dict]]:
    """Each row's (label, throw mask) caught and thrown in each column's bin, printed a line per row."""
    cells = {}
    for label, sel in rows:
        cells[label] = [{"bin": col, "caught": int(success[sel & (col_bins == c)].sum()),
                         "throws": int((sel & (col_bins == c)).sum())} for c, col in enumerate(col_labels)]
        print(f"  {label:>10}: " + " | ".join(f"{100 * c['caught'] / c['throws']:3.0f}% ({c['throws']})"
                                              if c["throws"] else "   -" for c in cells[label]))
    return cells


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("reports", nargs="+", help="evaluate.py report folders (or results.json files) of one policy")
    parser.add_argument("--rebuild", action="store_true", help="draw the tables of reports without listed physics "
                        "again (CPU reports only)")
    parser.add_argument("--by-object", choices=KEYS, metavar="KEY", help="also each object's success in "
                        f"each bin of KEY, one of {', '.join(KEYS)}")
    parser.add_argument("--by", nargs=2, choices=KEYS, metavar=("ROW", "COL"), help="also the success in each cell "
                        "of two keys")
    parser.add_argument("--outcomes", choices=KEYS, metavar="KEY", help="also how the throws of each bin of KEY ended")
    parser.add_argument("--out", help="write the table as JSON here")
    args = parser.parse_args(argv)
    throws, names = load_throws(args.reports, args.rebuild)
    success = throws["success"]
    table = {"throws": int(len(success)), "caught": int(success.sum())}
    print(f"{len(success)} throws, {100 * success.mean():.1f}% caught")
    for key in (k for k in KEYS if k in throws):
        cells = split(*key_bins(throws, key), success)
        table[key] = [{"bin": label, "caught": k, "throws": n, "ci95": list(wilson(k, n))} for label, k, n in cells]
        print(f"  {key}: " + " | ".join(f"{label}: {100 * k / n:.1f}% [{100 * wilson(k, n)[0]:.0f}, "
                                        f"{100 * wilson(k, n)[1]:.0f}] of {n}" for label, k, n in cells))
    if args.by_object:
        labels, bins = key_bins(throws, args.by_object)  # the pooled bins, the same for every object
        print(f"by object and {args.by_object} (% caught, throws in brackets): " + " | ".join(labels))
        rows = [(names[o] if o < len(names) else str(o), throws["object"] == o) for o in np.unique(throws["object"])]
        table["by_object"] = {"key": args.by_object, "objects": cross(rows, labels, bins, success)}
    if args.by:
        (row_labels, row_bins), (col_labels, col_bins) = (key_bins(throws, k) for k in args.by)
        print(f"by {args.by[0]} (rows) and {args.by[1]} (columns), % caught, throws in brackets: "
              + " | ".join(col_labels))
        rows = [(label, row_bins == r) for r, label in enumerate(row_labels)]
        table["by"] = {"rows": args.by[0], "columns": args.by[1], "cells": cross(rows, col_labels, col_bins, success)}
    if args.outcomes:
        labels, bins = key_bins(throws, args.outcomes)
        if "outcome" not in throws:
            raise SystemExit("--outcomes: not every report lists its throws' outcomes")
        kinds = sorted(set(throws["outcome"].tolist()), key=lambda c: (c != "success", c))
        shares = {}
        print(f"outcomes by {args.outcomes} (% of the bin's throws): " + " | ".join(kinds))
        for b, label in enumerate(labels):
            n = int((bins == b).sum())
            if not n:
                continue
            shares[label] = {"throws": n, **{c: int(((bins == b) & (throws["outcome"] == c)).sum()) for c in kinds}}
            print(f"  {label:>10} ({n}): " + " | ".join(f"{c} {100 * shares[label][c] / n:.1f}%" for c in kinds))
        table["outcomes"] = {"key": args.outcomes, "bins": shares}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(table, f, indent=1)
    return table


if __name__ == "__main__":
    main()
