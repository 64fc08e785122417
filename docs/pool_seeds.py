"""Pool several evaluate.py reports (one per toss set, `--seed S`) into one rate per policy, with a Wilson 95% interval.

One toss set of 600 throws moves a catch rate by several points, so policies are compared on the same seeds, pooled:

    python docs/pool_seeds.py --policy "student u1096" results/s43_seeds_h100/ppo_u1096_seed{1,2,3} results/student_s43_ppo_u1096_h100 \
        --policy teacher results/s43_seeds_h100/teacher_u1448_seed{1,2,3} results/teacher_s43_u1448_h100 --out summary.json

Each --policy NAME is followed by its report folders (or results.json files). Prints a table (per seed, pooled,
underhand and overhand, first episode after reset and later) and, with --out, writes it as JSON. Every report
pooled under one name must come from the same policy; each report's toss set (its seed, world count, throws per
object and device kind, from its meta) may appear once under one name: twice would count the same throws twice.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from evaluate import rate_entry  # noqa: E402


def read_report(path: str) -> dict:
    file = os.path.join(path, "results.json") if os.path.isdir(path) else path
    if not os.path.exists(file):
        raise SystemExit(f"no evaluate.py report at {path!r} (looked for {file})")
    with open(file) as f:
        return json.load(f)


def toss_set(report: dict) -> tuple:
    """What decides a report's throws: its seed, world count, throws per object and device kind (the CPU's seed 0
    is not the GPU's)."""
    meta = report["meta"]
    return (meta.get("seed"), meta.get("num_envs"), meta.get("episodes_per_object"),
            str(meta.get("device", "")).split(":")[0])


def pool(reports: list[dict]) -> dict:
    sets = [toss_set(r) for r in reports]
    if len(set(sets)) != len(sets):
        raise SystemExit(f"a toss set given twice ({sets}): pooling it would count the same throws twice")
    # the seed names a set where it alone tells them apart; else "seed (device, worlds)"
    seeds = [str(t[0]) for t in sets]
    if len(set(seeds)) != len(seeds):
        seeds = [f"{seed} ({device}, {worlds} worlds)" for seed, worlds, _, device in sets]
    total = rate_entry(sum(r["successes"] for r in reports), sum(r["episodes"] for r in reports))

    def pooled_split(key: str) -> dict:
        names = sorted({name for r in reports for name in r[key]})
        return {name: rate_entry(sum(r[key][name]["successes"] for r in reports if name in r[key]),
                                 sum(r[key][name]["episodes"] for r in reports if name in r[key])) for name in names}

    return {"per_seed": {s: r["success_rate"] for s, r in sorted(zip(seeds, reports), key=lambda x: x[0])},
            "pooled": total["rate"], "ci95": total["ci95"], "successes": total["successes"],
            "episodes": total["episodes"],
            "per_mode": pooled_split("per_mode"), "per_world_episode": pooled_split("per_world_episode"),
            "checkpoints": sorted({str(r["meta"].get("checkpoint")) for r in reports}),
            "devices": sorted({str(r["meta"].get("device_name")) for r in reports})}


def parse(argv: list[str]) -> tuple[list[tuple[str, list[str]]], str | None]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", nargs="+", action="append", required=True, metavar="NAME REPORT",
                    help="a policy's name, then its report folders")
    ap.add_argument("--out", default=None, help="write the table as JSON here")
    args = ap.parse_args(argv)
    groups = []
    for name, *paths in args.policy:
        if not paths:
            ap.error(f"--policy {name!r} has no reports")
        groups.append((name, paths))
    return groups, args.out


def main(argv: list[str] | None = None) -> dict:
    groups, out = parse(sys.argv[1:] if argv is None else argv)
    table = {name: pool([read_report(p) for p in paths]) for name, paths in groups}
    for name, row in table.items():
        seeds = " / ".join(f"{100 * v:.1f}" for v in row["per_seed"].values())
        modes = ", ".join(f"{m} {100 * v['rate']:.1f}%" for m, v in row["per_mode"].items())
        lo, hi = row["ci95"]
        print(f"{name}: seeds {', '.join(row['per_seed'])}: {seeds}; pooled {100 * row['pooled']:.1f}% "
              f"[{100 * lo:.1f}, {100 * hi:.1f}] of {row['episodes']}; {modes}")
    if out:
        with open(out, "w") as f:
            json.dump(table, f, indent=1)
    return table


if __name__ == "__main__":
    main()
