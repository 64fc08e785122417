"""How far back the teacher's GRU remembers: evaluate.py with the policy's memory cut to a sliding window of the last
K observations, so a drop in success from the full memory says the policy uses what it saw more than K steps ago.

Why: the teacher learns with truncated backpropagation through time over seq_len = 16 steps (0.32 s at 50 Hz); a
longer --seq-len was tried on that evidence (docs/benchmarks.md, "A twenty-second resume": a tie). If a window of 16
steps already catches as the full memory does, the policy has learned no memory beyond what its gradients reach.

    python docs/memory_horizon.py --window 16 --checkpoint checkpoints/teacher.pt --device cpu --num-envs 64 \\
        --episodes-per-object 16 --bench-tosses none --paired-tosses --out /tmp/mem16   # any evaluate.py flags

The window is exact, not a zeroed state mid-episode (a state the GRU only ever met at an episode's start): K copies
of the recurrent state run side by side, copy j restarted from zero at the world-steps s (counted from the episode's
first observation) with s = j mod K, and each step acts with the copy restarted K - 1 steps ago, which has seen
exactly the last K observations (in the first K steps of an episode, the copy never restarted: the whole episode).
Costs K forward passes per step. --window 0 is the plain policy. CPU, minutes.
"""
import os
import shlex
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import evaluate as ev  # noqa: E402
from models import reset_hidden  # noqa: E402


class WindowedMemory:
    """A RecurrentPolicy whose actions come from a sliding window of its last `window` observations; every other
    attribute is the policy's own (evaluate.py reads its env_overrides, check_env, update, last_mean)."""

    def __init__(self, policy: ev.RecurrentPolicy, window: int):
        if window < 1:
            raise ValueError(f"--window must be >= 1 (0: the plain policy), got {window}")
        self.policy, self.window = policy, window
        self.hidden = None  # (layers, window * N, H) per trunk: copy j of world n is row j * N + n
        self.steps = None  # (N,) world-steps since the episode's first observation

    @torch.no_grad()
    def mean(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        K, N, agent = self.window, env.num_envs, self.policy.agent
        if self.hidden is None or self.steps.shape[0] != N:
            self.hidden = agent.initial_hidden(K * N, starts.device)
            self.steps = torch.zeros(N, dtype=torch.long, device=starts.device)
        self.steps = torch.where(starts, torch.zeros_like(self.steps), self.steps + 1)
        copy = torch.arange(K, device=starts.device).view(K, 1)
        restart = starts.view(1, N) | ((self.steps.view(1, N) - copy) % K == 0)  # steps is 0 only at a start
        self.hidden = reset_hidden(self.hidden, restart.reshape(K * N))
        repeated = {k: v.repeat(K, *([1] * (v.dim() - 1))) for k, v in obs.items()}
        actions, self.hidden = agent.act_deterministic(repeated, self.hidden)
        oldest = (self.steps + 1) % K  # the copy restarted K - 1 steps ago (or never, early in the episode)
        action = actions.view(K, N, -1)[oldest, torch.arange(N, device=starts.device)]
        self.last_mean = action
        return action

    def __call__(self, obs: dict, env, starts: torch.Tensor) -> torch.Tensor:
        return self.mean(obs, env, starts).clamp(-1.0, 1.0)

    def __getattr__(self, name):
        return getattr(self.policy, name)


def main(argv: list[str]) -> int:
    window = 0
    if "--window" in argv:
        i = argv.index("--window")
        try:
            window = int(argv[i + 1])
        except (IndexError, ValueError):
            raise SystemExit("memory_horizon.py: --window takes a whole number of steps (0: the plain policy)")
        argv = argv[:i] + argv[i + 2:]
    if window < 0:
        raise SystemExit(f"memory_horizon.py: --window must be >= 0, got {window}")
    if window:
        load = ev.POLICY_LOADERS["teacher"]
        ev.POLICY_LOADERS["teacher"] = lambda path, device: WindowedMemory(load(path, device), window)
        ev.write_report = marking(ev.write_report, window, argv)
    return ev.main(argv)


def marking(write_report, window: int, argv: list[str]):
    """evaluate.py's report writer, the report saying it was this script with this window (its command line, and
    meta["memory_window"] in results.json), not a plain evaluate.py run."""
    def wrapped(res, out_dir):
        res["meta"]["command"] = shlex.join(["python", "docs/memory_horizon.py", "--window", str(window)] + argv)
        res["meta"]["memory_window"] = window
        return write_report(res, out_dir)
    return wrapped


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
