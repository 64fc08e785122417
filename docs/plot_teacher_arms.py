"""Teacher runs side by side (an A/B of resumes from one checkpoint): training success, lr and KL against updates
(or, --x env_steps, against env-steps: arms whose updates differ in size, such as --horizon 64 against 32).

Each run's training success is the share of its finished training episodes caught, pooled over bins of --bin
updates weighted by the episodes each update finished (a plain mean of per-update rates over-weights updates that
finish few episodes, such as the first ones after a start). Printed per run: the binned rates, the rate over the last
--last updates with its episode count, and a least-squares slope of the binned rates in points per 100 updates (per
100 M env-steps with --x env_steps).

Run from the repository root (CPU, seconds):
    python docs/plot_teacher_arms.py --from-update 2112 --to-update 2238 --out docs/teacher_kl_ab.png \
        "desired_kl 0.008 (committed)=docs/teacher_progress.csv" \
        "desired_kl 0.016=docs/teacher_progress_s51_kl0016.csv" "desired_kl 0.032=docs/teacher_progress_s51_kl0032.csv"
"""
import argparse
import csv

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from plot_student_logs import label_csv_pairs, save_figure  # noqa: E402 (docs/ is the script's folder)

COLUMNS = ("update", "success_rate", "episode/count", "lr", "loss/kl")


def read_log(path: str, from_update: int, to_update: int | None = None,
             extra: tuple[str, ...] = ()) -> dict[str, list[float]]:
    """COLUMNS (and the extra columns) of a train_teacher.py progress.csv, rows after from_update (up to to_update)
    with a success rate."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    columns = COLUMNS + tuple(c for c in extra if c not in COLUMNS)
    missing = set(columns) - set(rows[0] if rows else {})
    if missing:
        raise SystemExit(f"{path}: not a train_teacher.py log (no {', '.join(sorted(missing))} column)")
    last = float("inf") if to_update is None else to_update
    keep = [r for r in rows
            if from_update < int(float(r["update"])) <= last and r["success_rate"] and r["episode/count"]]
    if not keep:
        upto = f" up to {to_update}" if to_update is not None else ""
        raise SystemExit(f"{path}: no update after {from_update}{upto}")
    return {k: [float(r[k]) if r[k] else float("nan") for r in keep] for k in columns}


def binned_success(log: dict[str, list[float]], width: int, x: str = "update") -> tuple[list[float], list[float]]:
    """(mid-bin x, episode-weighted success) for consecutive bins of `width` logged updates; x a logged column."""
    mids, rates = [], []
    for start in range(0, len(log["update"]), width):
        ups, sr, n = (log[k][start:start + width] for k in (x, "success_rate", "episode/count"))
        if sum(n) > 0:
            mids.append(sum(ups) / len(ups))
            rates.append(sum(s * c for s, c in zip(sr, n)) / sum(n))
    return mids, rates


def slope_per_100(xs: list[float], ys: list[float]) -> float:
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    var = sum((x - mx) ** 2 for x in xs)
    return 100.0 * sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / var if var > 0 else float("nan")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="LABEL=CSV", help="a label and a train_teacher.py progress.csv")
    p.add_argument("--out", required=True, help="the PNG to write")
    p.add_argument("--from-update", type=int, default=0, help="only the updates after this one (the resume's part)")
    p.add_argument("--to-update", type=int, default=None, help="only the updates up to this one (a log that runs on "
                   "past the part compared: a later resume of the same run folder)")
    p.add_argument("--bin", type=int, default=16, help="updates per success bin")
    p.add_argument("--last", type=int, default=50, help="updates of the closing rate")
    p.add_argument("--panel", action="append", default=[], metavar="COLUMN", help="one more panel: this progress.csv "
                   "column against updates, e.g. loss/bounds or policy/std (repeatable)")
    p.add_argument("--x", choices=("update", "env_steps"), default="update", help="the horizontal axis: updates, or "
                   "env-steps in millions (arms whose updates differ in size)")
    p.add_argument("--skip", type=int, default=16, help="updates after --from-update left out of the slope (the "
                   "first episodes of a start are its early failures)")
    args = p.parse_args(argv)
    if args.bin < 1 or args.last < 1 or args.skip < 0:
        p.error("--bin and --last must be >= 1, --skip >= 0")
    extra = tuple(args.panel) + ((args.x,) if args.x != "update" else ())
    runs = [(label, read_log(path, args.from_update, args.to_update, extra))
            for label, path in label_csv_pairs(p, args.runs)]
    for _, log in runs:  # env-steps in millions; updates as they are
        if args.x == "env_steps":
            log["env_steps"] = [v / 1e6 for v in log["env_steps"]]
    x_label, slope_unit = (("update", "updates") if args.x == "update" else ("env-steps, millions", "M env-steps"))

    fig, axes = plt.subplots(1, 3 + len(args.panel), figsize=(5 * (3 + len(args.panel)), 4))
    ax_success, ax_lr, ax_kl, *ax_extra = axes
    for label, log in runs:
        xs = log[args.x]
        mids, rates = binned_success(log, args.bin, args.x)
        ax_success.plot(mids, [100 * r for r in rates], marker="o", label=label)
        ax_lr.plot(xs, log["lr"], label=label)
        ax_kl.plot(xs, log["loss/kl"], lw=0.8, label=label)
        for ax, column in zip(ax_extra, args.panel):
            ax.plot(xs, log[column], lw=0.8, label=label)
        tail = slice(-args.last, None)
        n_last = sum(log["episode/count"][tail])
        rate_last = sum(s * c for s, c in zip(log["success_rate"][tail], log["episode/count"][tail])) / n_last
        skip_to = xs[min(args.skip, len(xs)) - 1] if args.skip else -float("inf")  # the x of the last update skipped
        fit = [(m, r) for m, r in zip(mids, rates) if m > skip_to]
        slope = slope_per_100([m for m, _ in fit], [100 * r for _, r in fit]) if len(fit) > 1 else float("nan")
        print(f"{label}: updates {int(log['update'][0])}-{int(log['update'][-1])}; by {args.bin}: "
              + " ".join(f"{100 * r:.1f}" for r in rates)
              + f"; last {args.last}: {100 * rate_last:.2f}% of {int(n_last)} episodes; "
              f"slope {slope:+.2f} points/100 {slope_unit}")
    ax_success.set(xlabel=x_label, ylabel=f"training success, % (episode-weighted, bins of {args.bin} updates)")
    ax_lr.set(xlabel=x_label, ylabel="learning rate", yscale="log")
    ax_kl.set(xlabel=x_label, ylabel="KL(old || new) per update", yscale="log")
    for ax, column in zip(ax_extra, args.panel):
        ax.set(xlabel=x_label, ylabel=column)
    save_figure(fig, axes, args.out)


if __name__ == "__main__":
    main()
