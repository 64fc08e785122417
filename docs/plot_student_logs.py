"""Student runs side by side: training catches and imitation loss against updates, from their progress.csv logs.

Each run's success_rate is the share of its training episodes caught (with the noise it acts with in training),
smoothed over a window of updates; the imitation loss is the action term alone (no aux or PPO terms).

Run from the repository root (CPU, seconds):
    python docs/plot_student_logs.py --out docs/student_proprio_object.png \
        none=docs/student_progress_s36_u423.csv detect=docs/student_progress_s41_detect_u674.csv oracle=docs/student_progress_s41_oracle.csv
    python docs/plot_student_logs.py --out docs/student_ppo_lr.png --from-update 1000 \
        "lr 3e-4 (committed)=docs/student_progress.csv" "lr 1e-3=docs/student_progress_s44_lr1e-3.csv"
"""
import argparse
import csv
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_log(path: str) -> dict[str, list[float]]:
    """update, success_rate and loss/imitation of a train_student.py progress.csv (blank cells skipped)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    missing = {"update", "success_rate", "loss/imitation"} - set(rows[0] if rows else {})
    if missing:
        raise SystemExit(f"{path}: not a train_student.py log (no {', '.join(sorted(missing))} column)")
    keep = [r for r in rows if r["success_rate"] and r["loss/imitation"]]
    return {k: [float(r[k]) for r in keep] for k in ("update", "success_rate", "loss/imitation")}


def smooth(values: list[float], window: int) -> list[float]:
    """Trailing mean over up to `window` values (the first points average what there is)."""
    out, total = [], 0.0
    for i, v in enumerate(values):
        total += v - (values[i - window] if i >= window else 0.0)
        out.append(total / min(i + 1, window))
    return out


def label_csv_pairs(parser: argparse.ArgumentParser, specs: list[str]) -> list[tuple[str, str]]:
    """LABEL=CSV arguments -> (label, path) pairs; a malformed one or a missing file is a parser error."""
    pairs = []
    for spec in specs:
        label, sep, path = spec.partition("=")
        if not sep or not label or not path:
            parser.error(f"{spec!r}: give LABEL=CSV")
        if not os.path.isfile(path):
            parser.error(f"no such log: {path}")
        pairs.append((label, path))
    return pairs


def save_figure(fig, axes, out: str) -> None:
    """Grid and legend on every panel, then the PNG (its folder made)."""
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="LABEL=CSV", help="a label and a train_student.py progress.csv")
    p.add_argument("--out", required=True, help="the PNG to write")
    p.add_argument("--window", type=int, default=25, help="updates the success rate is averaged over")
    p.add_argument("--from-update", type=int, default=0, help="plot only the updates after this one (a resume's part)")
    args = p.parse_args(argv)
    runs = []
    for label, path in label_csv_pairs(p, args.runs):
        log = read_log(path)
        keep = [i for i, u in enumerate(log["update"]) if u > args.from_update]
        if not keep:
            p.error(f"{path}: no update after {args.from_update}")
        runs.append((label, {k: [v[i] for i in keep] for k, v in log.items()}))
    if args.window < 1:
        p.error("--window must be >= 1")

    fig, (ax_success, ax_imitation) = plt.subplots(1, 2, figsize=(11, 4))
    for label, log in runs:
        ax_success.plot(log["update"], smooth(log["success_rate"], args.window), label=label)
        ax_imitation.plot(log["update"], log["loss/imitation"], label=label)
    ax_success.set(xlabel="update", ylabel=f"training success (mean of {args.window} updates)")
    ax_imitation.set(xlabel="update", ylabel="imitation loss", yscale="log")
    save_figure(fig, (ax_success, ax_imitation), args.out)


if __name__ == "__main__":
    main()
