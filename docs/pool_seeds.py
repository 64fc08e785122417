"""Pool several evaluate.py reports (one per toss set, `--seed S`) into one rate per policy, with a Wilson 95% interval.

One toss set of 600 throws moves a catch rate by several points, so policies are compared on the same seeds, pooled:

    python docs/pool_seeds.py --policy "student u1096" results/s43_seeds_h100/ppo_u1096_seed{1,2,3} results/student_s43_ppo_u1096_h100 \
        --policy teacher results/s43_seeds_h100/teacher_u1448_seed{1,2,3} results/teacher_s43_u1448_h100 --out summary.json

Each --policy NAME is followed by its report folders (or results.json files). Prints a table (per seed, pooled,
underhand and overhand, first episode after reset and later) and, with --out, writes it as JSON (with the pooled
rates by object, scale, speed, reach and flight time too). `--ratio STUDENT TEACHER` adds one policy's rate as a
fraction of another's on the toss sets both were scored on (the student issue's measure): the pooled ratio, the mean
of the per-set ratios with a Student-t 95% interval over the sets, and the pooled ratio in each of those categories
(where the student falls short: printed by object, scale and flight time, lowest first; `--plot PNG` draws those
three as bars, one colour per --ratio, each category's bars in the order given). Where both policies were scored
with `evaluate.py --paired-tosses`, their reports list every throw's outcome, and the ratio also gives the difference
of the two rates paired throw by throw, with its 95% interval beside the one unpaired sets would have. Every report
pooled under one name must come from the same policy; each report's toss set (its seed, world count, throws per
object and device kind, from its meta) may appear once under one name: twice would count the same throws twice.
Reports pooled or paired must share a protocol (object split, throw stage, overhand share, warm-up episodes): a
novel-object set is not more throws of a training-object one.
"""
import argparse
import gzip
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from evaluate import rate_entry, read_report_json  # noqa: E402


def report_file(path: str) -> str:
    """A report folder's JSON: evaluate.py's results.json, or results.json.gz (the tracked reports are gzipped by
    docs/shrink_tree.py, a quarter of the bytes); a file is itself."""
    if not os.path.isdir(path):
        return path
    plain = os.path.join(path, "results.json")
    return plain if os.path.exists(plain) or not os.path.exists(plain + ".gz") else plain + ".gz"


def read_report(path: str) -> dict:
    file = report_file(path)
    if not os.path.exists(file):
        raise SystemExit(f"no evaluate.py report at {path!r} (looked for {file})")
    try:
        report = read_report_json(file)
    except (json.JSONDecodeError, UnicodeDecodeError, gzip.BadGzipFile, EOFError):  # e.g. a shell glob that caught
        report = None  # a log file beside the folders
    if not isinstance(report, dict) or "meta" not in report:
        raise SystemExit(f"{path!r} is not an evaluate.py report (a folder holding results.json or results.json.gz, "
                         "or that file)")
    return report


def toss_set(report: dict) -> tuple:
    """What decides a report's throws: its seed, world count, throws per object and device kind (the CPU's seed 0
    is not the GPU's)."""
    meta = report["meta"]
    return (meta.get("seed"), meta.get("num_envs"), meta.get("episodes_per_object"),
            str(meta.get("device", "")).split(":")[0])


def checkpoint_name(meta: dict) -> str:
    """The report's checkpoint path, with the update it was saved at where the report names it (two updates saved
    at one path are two policies)."""
    update = meta.get("checkpoint_update")
    return str(meta.get("checkpoint")) + (f" (update {update})" if update is not None else "")


def set_name(toss: tuple) -> str:
    seed, worlds, _, device = toss
    return f"{seed} ({device}, {worlds} worlds)"


def protocol(report: dict) -> tuple:
    """What the rate is of, beside the throws: the object split, throw stage, overhand share and episodes left
    uncounted per world (`--warmup-episodes`; reports from before that flag counted every episode)."""
    meta = report["meta"]
    return (meta.get("split"), meta.get("throw_stage"), meta.get("overhand_share"), meta.get("warmup_episodes") or 0)


def one_protocol(reports: list[dict], what: str) -> None:
    found = sorted({protocol(r) for r in reports}, key=str)
    if len(found) > 1:
        raise SystemExit(f"{what} mixes evaluation protocols (object split, throw stage, overhand share, warm-up "
                         f"episodes): {found}; a pooled rate or a ratio is of one protocol")


# evaluate.py's breakdowns of one report's throws, pooled over the reports as the whole rate is
SPLITS = ("per_mode", "per_world_episode", "per_object", "per_scale", "per_speed", "per_reach", "per_flight")
PRINTED_SPLITS = ("per_object", "per_scale", "per_flight")  # the ratio's categories worth a line each


def pool(reports: list[dict]) -> dict:
    one_protocol(reports, "a --policy")
    sets = [toss_set(r) for r in reports]
    if len(set(sets)) != len(sets):
        raise SystemExit(f"a toss set given twice ({sets}): pooling it would count the same throws twice")
    # the seed names a set where it alone tells them apart; else "seed (device, worlds)"
    seeds = [str(t[0]) for t in sets]
    if len(set(seeds)) != len(seeds):
        seeds = [set_name(t) for t in sets]
    total = rate_entry(sum(r["successes"] for r in reports), sum(r["episodes"] for r in reports))

    def pooled_split(key: str) -> dict:
        tables = [r.get(key, {}) for r in reports]  # a report from before a breakdown lacks it
        names = list(dict.fromkeys(name for t in tables for name in t))  # evaluate.py's order
        return {name: rate_entry(sum(t[name]["successes"] for t in tables if name in t),
                                 sum(t[name]["episodes"] for t in tables if name in t)) for name in names}

    def seed_order(name: str) -> tuple:  # 2 before 10
        head = name.split(" ")[0]
        return (0, int(head), name) if head.isdigit() else (1, 0, name)

    return {"per_seed": {s: r["success_rate"] for s, r in sorted(zip(seeds, reports), key=lambda x: seed_order(x[0]))},
            "pooled": total["rate"], "ci95": total["ci95"], "successes": total["successes"],
            "episodes": total["episodes"],
            **{key: pooled_split(key) for key in SPLITS},
            "checkpoints": sorted({checkpoint_name(r["meta"]) for r in reports}),
            "devices": sorted({str(r["meta"].get("device_name")) for r in reports})}


# Student's t, two-sided 95%, by degrees of freedom; a df between two entries takes the smaller one's (wider) value
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228,
        11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120, 17: 2.110, 18: 2.101, 19: 2.093, 20: 2.086,
        25: 2.060, 30: 2.042, 40: 2.021, 60: 2.000, 120: 1.980}


def ratio(num: list[dict], den: list[dict]) -> dict:
    """`num`'s rate over `den`'s on the toss sets both hold, paired set by set."""
    one_protocol(num + den, "--ratio")
    num_sets, den_sets = {toss_set(r): r for r in num}, {toss_set(r): r for r in den}
    shared = [t for t in num_sets if t in den_sets]
    if not shared:
        raise SystemExit("--ratio: the two policies share no toss set (seed, worlds, throws per object, device kind)")
    if any(den_sets[t]["successes"] == 0 for t in shared):
        raise SystemExit("--ratio: the second policy caught nothing on a shared toss set; no ratio to take")
    per_set = [num_sets[t]["success_rate"] / den_sets[t]["success_rate"] for t in shared]
    num_pool, den_pool = pool([num_sets[t] for t in shared]), pool([den_sets[t] for t in shared])
    mean = sum(per_set) / len(per_set)
    entry = {"sets": len(shared), "pooled": num_pool["pooled"] / den_pool["pooled"], "mean": mean,
             "per_set": {set_name(t): v for t, v in zip(shared, per_set)},
             # by category: None where the second policy caught none of that category's throws
             **{key: {name: (num_pool[key][name]["rate"] / den_pool[key][name]["rate"]
                             if den_pool[key][name]["successes"] else None)
                      for name in num_pool[key] if name in den_pool[key]} for key in SPLITS}}
    if len(shared) > 1:
        sd = (sum((v - mean) ** 2 for v in per_set) / (len(per_set) - 1)) ** 0.5
        t = T975[max(k for k in T975 if k <= len(per_set) - 1)]
        entry["t95"] = [mean - t * sd / len(per_set) ** 0.5, mean + t * sd / len(per_set) ** 0.5]
    paired = paired_by_throw([(num_sets[t], den_sets[t]) for t in shared])
    if paired is not None:
        entry["paired"] = paired
    return entry


def paired_by_throw(pairs: list[tuple[dict, dict]]) -> dict | None:
    """(num, den) reports of each shared toss set: where both of every pair list their throws (evaluate.py
    --paired-tosses), the two outcomes of every throw side by side: the difference of the rates with a 95% interval
    from the throws caught by one policy alone (the paired, McNemar-style variance), and the interval two unpaired
    sets of as many throws would give. None unless every pair lists them."""
    if not pairs or not all("throws" in num and "throws" in den for num, den in pairs):
        return None
    both = num_only = den_only = n = 0
    for num, den in pairs:
        mine = dict(zip(num["throws"]["index"], num["throws"]["success"]))
        theirs = dict(zip(den["throws"]["index"], den["throws"]["success"]))
        for i in mine.keys() & theirs.keys():
            n += 1
            both += mine[i] and theirs[i]
            num_only += mine[i] and not theirs[i]
            den_only += theirs[i] and not mine[i]
    if n == 0:
        return None
    diff = (num_only - den_only) / n
    se = max(num_only + den_only - n * diff ** 2, 0.0) ** 0.5 / n
    p_num, p_den = (both + num_only) / n, (both + den_only) / n
    se_unpaired = ((p_num * (1 - p_num) + p_den * (1 - p_den)) / n) ** 0.5
    return {"throws": n, "both": both, "num_only": num_only, "den_only": den_only, "difference": diff,
            "ci95": [diff - 1.96 * se, diff + 1.96 * se],
            "unpaired_ci95": [diff - 1.96 * se_unpaired, diff + 1.96 * se_unpaired]}


def parse(argv: list[str]) -> tuple[list[tuple[str, list[str]]], list[list[str]], str | None]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", nargs="+", action="append", required=True, metavar="NAME REPORT",
                    help="a policy's name, then its report folders")
    ap.add_argument("--out", default=None, help="write the table as JSON here")
    ap.add_argument("--ratio", nargs=2, action="append", default=[], metavar=("NUM", "DEN"),
                    help="NUM's rate as a fraction of DEN's (two --policy names) on their shared toss sets")
    ap.add_argument("--plot", default=None, metavar="PNG",
                    help="the --ratio pairs by object, scale and flight time as bars, into this PNG")
    args = ap.parse_args(argv)
    if args.plot and not args.ratio:
        ap.error("--plot draws the --ratio pairs: give at least one")
    groups = []
    for name, *paths in args.policy:
        if not paths:
            ap.error(f"--policy {name!r} has no reports")
        groups.append((name, paths))
    for pair in args.ratio:
        for name in pair:
            if name not in [g[0] for g in groups]:
                ap.error(f"--ratio names {name!r}, which no --policy has")
    return groups, args.ratio, args.out, args.plot


def plot_ratios(table: dict, ratios: list[list[str]], path: str) -> None:
    """One panel per PRINTED_SPLITS entry: each category's ratio for every pair, with the student issue's 90% and
    parity marked. Objects are sorted by the first pair's ratio, lowest first, so the shortfall reads left to right;
    scales and flight times keep their own order."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    entries = [(f"{num} / {den}", table[f"ratio {num} / {den}"]) for num, den in ratios]
    fig, axes = plt.subplots(len(PRINTED_SPLITS), 1, figsize=(11, 3.2 * len(PRINTED_SPLITS)))
    width = 0.8 / len(entries)
    for ax, key in zip(axes, PRINTED_SPLITS):
        first = entries[0][1][key]
        names = [n for n in first if first[n] is not None]
        if key == "per_object":
            names.sort(key=lambda n: first[n])
        names = list(dict.fromkeys(names + [n for e in entries[1:] for n, v in e[1][key].items() if v is not None]))
        for i, (label, entry) in enumerate(entries):
            values = [100 * entry[key][n] if entry[key].get(n) is not None else 0.0 for n in names]
            ax.bar([j + (i - (len(entries) - 1) / 2) * width for j in range(len(names))], values, width,
                   label=f"{label} (pooled {100 * entry['pooled']:.1f}%)")
        ax.axhline(100, color="k", lw=0.8)
        ax.axhline(90, color="k", lw=0.8, ls="--")
        ax.set_xticks(range(len(names)), names)
        ax.set_ylabel("% of the denominator")
        ax.set_title(f"by {key[4:]}")
        ax.set_ylim(0, 1.3 * max(ax.get_ylim()[1], 100))
    axes[0].legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    groups, ratios, out, plot = parse(sys.argv[1:] if argv is None else argv)
    reports = {name: [read_report(p) for p in paths] for name, paths in groups}
    table = {name: pool(reports[name]) for name, _ in groups}
    for name, row in table.items():
        seeds = " / ".join(f"{100 * v:.1f}" for v in row["per_seed"].values())
        modes = ", ".join(f"{m} {100 * v['rate']:.1f}%" for m, v in row["per_mode"].items())
        lo, hi = row["ci95"]
        print(f"{name}: seeds {', '.join(row['per_seed'])}: {seeds}; pooled {100 * row['pooled']:.1f}% "
              f"[{100 * lo:.1f}, {100 * hi:.1f}] of {row['episodes']}; {modes}")
    for num, den in ratios:
        entry = table[f"ratio {num} / {den}"] = ratio(reports[num], reports[den])
        spread = " (t 95% [{:.1f}, {:.1f}])".format(*(100 * v for v in entry["t95"])) if "t95" in entry else ""
        print(f"{num} / {den} over {entry['sets']} shared toss sets: pooled {100 * entry['pooled']:.1f}%; per set "
              f"{min(entry['per_set'].values()) * 100:.0f}-{max(entry['per_set'].values()) * 100:.0f}%, "
              f"mean {100 * entry['mean']:.1f}%{spread}")
        if "paired" in entry:
            pair = entry["paired"]
            lo, hi = (100 * v for v in pair["ci95"])
            lo_u, hi_u = (100 * v for v in pair["unpaired_ci95"])
            print(f"  paired by throw over {pair['throws']} throws: {100 * pair['difference']:+.1f} points "
                  f"[{lo:+.1f}, {hi:+.1f}] (unpaired sets of as many throws: [{lo_u:+.1f}, {hi_u:+.1f}]); "
                  f"{pair['num_only']} caught by {num} alone, {pair['den_only']} by {den} alone")
        for key in PRINTED_SPLITS:
            shown = sorted(((v, name) for name, v in entry[key].items() if v is not None))
            if shown:
                print(f"  by {key[4:]}, lowest first: " + ", ".join(f"{name} {100 * v:.0f}%" for v, name in shown))
    if out:
        with open(out, "w") as f:
            json.dump(table, f, indent=1)
    if plot:
        plot_ratios(table, ratios, plot)
        print(f"wrote {plot}")
    return table


if __name__ == "__main__":
    main()
