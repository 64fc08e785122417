"""Can the student's depth encoder learn where a small object is in a 64x64 image? A toy, on the CPU.

Run from the repository root (2 CPU cores: ~20-40 s a run):
    python docs/encoder_toy.py [--seeds 0 1 2] [--steps 400]

An object of 1 or 3x3 pixels at 1 m, anywhere on a 3 m background (what a throw beyond ~1 m is at 64x64), and the
encoder (models.DepthProprioEncoder) with one linear layer trained by Adam to give its pixel position. Prints, for each
encoder, input (StudentNetCfg.depth_input) and object size, the held-out RMS error over the spread of positions: 1.0
is guessing the mean. Results in docs/benchmarks.md, "The object is in the frames"; tests/test_student.py checks the
1-pixel nearness case for both encoders.
"""
import argparse
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from models import DepthProprioEncoder, StudentNetCfg  # noqa: E402

SHAPE = (1, 64, 64)


def images(n: int, object_px: int):
    """n depth images (m) with the object's top-left pixel anywhere it fits, and its position in [-1, 1]."""
    room = SHAPE[1] - object_px + 1
    corner = torch.randint(0, room, (n, 2))
    depth = torch.full((n, *SHAPE), 3.0)
    for dr in range(object_px):
        for dc in range(object_px):
            depth[torch.arange(n), 0, corner[:, 0] + dr, corner[:, 1] + dc] = 1.0
    return {"depth": depth, "proprio": torch.zeros(n, 4)}, corner.float() / max(room - 1, 1) * 2 - 1


def error_over_spread(cfg: StudentNetCfg, object_px: int, steps: int, seed: int, batch: int = 64) -> float:
    torch.manual_seed(seed)
    encoder = DepthProprioEncoder(SHAPE, 4, cfg)
    head = torch.nn.Linear(encoder.out_dim, 2)
    optimizer = torch.optim.Adam([*encoder.parameters(), *head.parameters()], lr=3e-3)
    for _ in range(steps):
        obs, where = images(batch, object_px)
        loss = (head(encoder(obs)) - where).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    obs, where = images(512, object_px)
    with torch.no_grad():
        return float((head(encoder(obs)) - where).square().mean().sqrt() / where.std())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--steps", type=int, default=400)
    a = p.parse_args()
    print(f"{'encoder':<16}{'input':<10}{'object':<8}" + "".join(f"{f'seed {s}':>9}" for s in a.seeds))
    for encoder in ("conv", "spatial_softmax"):
        for depth_input in ("depth", "nearness"):
            for object_px in (3, 1):
                cfg = StudentNetCfg(encoder=encoder, depth_input=depth_input)
                scores = [error_over_spread(cfg, object_px, a.steps, seed) for seed in a.seeds]
                print(f"{encoder:<16}{depth_input:<10}{f'{object_px} px':<8}" + "".join(f"{x:>9.3f}" for x in scores),
                      flush=True)


if __name__ == "__main__":
    main()
