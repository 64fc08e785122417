"""Where the teacher's training success is heading: two curves fitted to its log, and what each says of 87%.

Each resume of the committed run buys a point or two (docs/benchmarks.md); is the recipe converging below the
paper's 87%, or only slowly toward it? This bins a train_teacher.py progress.csv by --bin updates (the share of each
bin's finished episodes caught, weighted as docs/plot_teacher_arms.py weights them), fits from --from-update on

    a saturating exponential   success = plateau - b * exp(-update / tau)
    a logarithm                success = a + b * ln(update)              (no plateau: every target comes, late)

and prints each fit's residual (points), the exponential's plateau and the update at which the logarithm reaches
--target. The updates are counted in the recipe's (8192 worlds x 32 steps, 262,144 env-steps; --x env_steps, the
default): a resume at --horizon 64 logs updates of twice as many, which count twice (--x update counts them as
logged). Both are extrapolations of one run under one recipe: the one that fits better says which question to ask
next, not what a changed recipe would reach. With --out, the bins and both curves as a PNG.

Run from the repository root (CPU, seconds):
    python docs/teacher_trend.py docs/teacher_progress.csv --from-update 1100 --out docs/teacher_trend.png
"""

import argparse
import json
import math
import sys

import numpy as np

from plot_teacher_arms import binned_success as arms_binned_success, read_log  # noqa: E402 (docs/, beside this file)


RECIPE_UPDATE_ENV_STEPS = 8192 * 32  # one update of the recipe: worlds x horizon


def binned_success(path: str, bin_updates: int, from_update: int, x: str = "update",
                   to_update: int | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """(bin centre, % caught, mean episodes per bin) for bins of bin_updates logged updates after from_update, each
    weighted by the episodes its updates finished (docs/plot_teacher_arms.py's bins), up to to_update. The centre is in
    logged updates (x "update") or in the recipe's updates of RECIPE_UPDATE_ENV_STEPS (x "env_steps")."""
    log = read_log(path, from_update, to_update, extra=(x,) if x != "update" else ())
    centres, rates = arms_binned_success(log, bin_updates, x)
    scale = RECIPE_UPDATE_ENV_STEPS if x == "env_steps" else 1
    return np.array(centres) / scale, 100 * np.array(rates), sum(log["episode/count"]) / max(1, len(centres))


def fit(update: np.ndarray, success: np.ndarray, target: float) -> dict:
    """Both curves' parameters, residuals (points, RMS) and what they say of the target."""
    from scipy.optimize import curve_fit

    def saturating(x, plateau, b, tau):
        return plateau - b * np.exp(-x / tau)

    start = (success[-1] + 5.0, (success[-1] + 5.0 - success[0]) * math.exp(update[0] / update[-1]), update[-1])
    (plateau, b, tau), _ = curve_fit(saturating, update, success, p0=start, maxfev=50000)
    slope, offset = np.polyfit(np.log(update), success, 1)
    exp_rms = float(np.sqrt(np.mean((success - saturating(update, plateau, b, tau)) ** 2)))
    log_rms = float(np.sqrt(np.mean((success - (offset + slope * np.log(update))) ** 2)))
    return {"saturating": {"plateau": float(plateau), "b": float(b), "tau_updates": float(tau), "rms_points": exp_rms,
                           "reaches_target": bool(plateau > target)},
            "logarithm": {"a": float(offset), "b_per_e_fold": float(slope), "rms_points": log_rms,
                          "target_at_update": float(math.exp((target - offset) / slope)) if slope > 0 else None},
            "better_fit": "saturating" if exp_rms < log_rms else "logarithm"}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("progress", help="a train_teacher.py progress.csv (e.g. docs/teacher_progress.csv)")
    parser.add_argument("--from-update", type=int, default=1100, help="fit the bins after this update (the committed "
                        "run's curricula were complete and its physics step today's from update 1081)")
    parser.add_argument("--to-update", type=int, default=None, help="fit the bins up to this update (an earlier "
                        "session's fit from a log that has grown since)")
    parser.add_argument("--bin", type=int, default=50, help="logged updates per bin")
    parser.add_argument("--x", choices=("env_steps", "update"), default="env_steps", help="count updates by their "
                        "env-steps in the recipe's updates of 262,144 (a --horizon 64 update counts twice), or as "
                        "logged")
    parser.add_argument("--target", type=float, default=87.0, help="success in %% to ask the fits about")
    parser.add_argument("--out", help="a PNG of the bins and both curves")
    parser.add_argument("--json", help="write the fits as JSON here")
    args = parser.parse_args(argv)
    update, success, episodes = binned_success(args.progress, args.bin, args.from_update, args.x, args.to_update)
    if len(update) < 4:  # three parameters
        raise SystemExit(f"{len(update)} bins after update {args.from_update}: too few to fit (lower --from-update or "
                         "--bin)")
    res = {"progress": args.progress, "from_update": args.from_update, "bin": args.bin, "x": args.x,
           "target": args.target,
           "bins": len(update), "last_update": float(update[-1] + args.bin / 2), "last_bin_success": float(success[-1]),
           **fit(update, success, args.target)}
    sat, log = res["saturating"], res["logarithm"]
    print(f"{len(update)} bins of {args.bin} updates from {args.from_update}: {success[0]:.1f}% to {success[-1]:.1f}% "
          f"(about {episodes:,.0f} episodes a bin)")
    print(f"  saturating exponential: plateau {sat['plateau']:.1f}%, tau {sat['tau_updates']:.0f} updates, "
          f"RMS {sat['rms_points']:.2f} points")
    reach = f"{args.target:g}% at update {log['target_at_update']:,.0f}" if log["target_at_update"] else "never rises"
    print(f"  logarithm: {log['b_per_e_fold']:+.1f} points per e-fold of updates, {reach}, RMS {log['rms_points']:.2f}")
    print(f"  the closer fit: {res['better_fit']}")
    if args.out:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        ahead = np.linspace(update[0], max(update[-1] * 3, (log["target_at_update"] or 0) * 1.1), 400)
        fig, ax = plt.subplots(figsize=(7.5, 4.2))
        ax.plot(update, success, "o", ms=3, color="k", label=f"training success, bins of {args.bin} updates")
        ax.plot(ahead, sat["plateau"] - sat["b"] * np.exp(-ahead / sat["tau_updates"]),
                label=f"saturating: plateau {sat['plateau']:.1f}% (RMS {sat['rms_points']:.2f})")
        ax.plot(ahead, log["a"] + log["b_per_e_fold"] * np.log(ahead),
                label=f"logarithm: {reach} (RMS {log['rms_points']:.2f})")
        ax.axhline(args.target, color="grey", ls=":", lw=1)
        ax.axvline(update[-1], color="grey", ls="--", lw=0.8)
        ax.set_xlabel("update (8192 worlds x 32 steps each)" if args.x == "env_steps" else "update, as logged")
        ax.set_ylabel("training success, %")
        ax.set_title("the committed teacher's run: two extrapolations", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
        fig.tight_layout()
        fig.savefig(args.out, dpi=110)
        plt.close(fig)
        print(f"wrote {args.out}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return res


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
