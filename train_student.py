"""Depth-only student distilled from the frozen teacher with DAgger (phase 2 of the paper).

Run (GPU machine; loads the committed teacher by default):
    python train_student.py --name student_v1
    python train_student.py --resume runs/student_v1/checkpoint.pt --max-minutes 19
Export the student (and the teacher) policy step to ONNX:
    python train_student.py --checkpoint runs/student_v1/checkpoint.pt --export-onnx student.onnx
CPU smoke run (a few worlds, with a warning):
    python train_student.py --max-updates 2 --teacher runs/<teacher run>/checkpoint.pt
Several GPUs of one host (num_envs per process; gradients, the proprio normaliser and logged statistics averaged over
ranks; rank 0 alone logs and checkpoints):
    torchrun --nproc_per_node=4 train_student.py --name student_4gpu

The worlds are stepped with the STUDENT's actions (DAgger: the student visits its own states); every step is labelled
with the frozen teacher's action, computed from the privileged observations of the same worlds. Loss: action
imitation, each dimension weighted by 1 / sigma_teacher^2 (DextrAH), plus aux_coef x the squared error of the
student's estimate of the object's position relative to the palm (DextrAH uses x10), truncated BPTT over stored
sequences. The student sees only obs["depth"] (the camera behind the robot) and obs["proprio"]; curricula are frozen at
the teacher's final stage. Outputs in runs/<name>/: checkpoint.pt, progress.csv, TensorBoard events, config.json.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field

import torch

from models import (shutdown_distributed, STUDENT_FORMAT, ActorCritic, CheckpointError, PolicyStep, StudentNetCfg, StudentPolicy,
                    all_reduce_grads_, all_reduce_mean_, all_reduce_sum_, broadcast_module_, broadcast_object,
                    capture_rng_state, config_from_args, init_distributed, load_policy, is_main, load_checkpoint,
                    load_state_checked, reset_hidden, restore_rng_state, save_checkpoint)
from train_teacher import CsvLog

CHECKPOINT_FORMAT = STUDENT_FORMAT
# index of the object-minus-palm vector in the critic (noise-free, undelayed) observation: proprio (74), then obj pos
# (3), quat (4), lin vel (3), ang vel (3), then obj - palm (3); see CatchEnv._observe
AUX_TARGET_SLICE = slice(74 + 13, 74 + 16)


@dataclass
class StudentCfg:
    name: str = ""  # run directory under log_dir; "" -> student_<YYYYmmdd-HHMMSS>
    log_dir: str = "runs"
    seed: int = 0  # torchrun rank r uses seed + r (env and action noise)
    device: str | None = None  # None -> cuda:0 when available, else cpu with a warning; torchrun: cuda:LOCAL_RANK
    teacher: str = "checkpoints/teacher.pt"  # the frozen teacher (a train_teacher.py checkpoint)
    resume: str | None = None  # continue a student run: counters, optimiser, RNG
    checkpoint: str | None = None  # with --export-onnx: the student checkpoint to export
    export_onnx: str | None = None  # write the student policy step (and <name>_teacher.onnx) to ONNX, then exit
    max_minutes: float | None = 30.0  # wall-clock budget of the whole run, resumed time included
    max_updates: int | None = None
    num_envs: int | None = None  # per process; None -> 4096 on CUDA, 4 on CPU; DextrAH uses 256 per GPU at 320x240
    horizon: int = 32  # steps per world per update
    seq_len: int = 16  # TBPTT length in steps; rsl_rl distillation gradient_length 15
    epochs: int = 1  # passes over each rollout (DAgger: fresh on-policy data every update)
    num_minibatches: int | None = None  # None -> 4 on CUDA, 1 on CPU
    lr: float = 1e-3  # Adam; DextrAH peak 1e-3, rsl_rl distillation 1e-3
    lr_warmup_updates: int = 20  # linear warm-up from lr/100 (DextrAH warms up from 1e-5)
    aux_coef: float = 10.0  # weight of the object-position loss; DextrAH aux_coeff 10
    std_weighted: bool = True  # weight imitation by 1/sigma_teacher^2 (DextrAH); False: plain MSE (rsl_rl)
    action_noise: bool = True  # act with the student's own Gaussian noise (exploration around its mean)
    max_grad_norm: float = 1.0
    depth_width: int = 64  # px (CatchEnvCfg.depth_width)
    depth_height: int = 64  # px
    checkpoint_every: int = 25  # updates
    net: StudentNetCfg = field(default_factory=StudentNetCfg)


def resolve(cfg: StudentCfg) -> StudentCfg:
    if cfg.device is None:
        cfg = dataclasses.replace(cfg, device="cuda:0" if torch.cuda.is_available() else "cpu")
    gpu = cfg.device.startswith("cuda")
    if not gpu and (cfg.num_envs is None or cfg.num_minibatches is None):
        print("WARNING: no CUDA device: distilling on the CPU with 4 worlds (smoke test, not results)", file=sys.stderr)
    cfg = dataclasses.replace(cfg, num_envs=cfg.num_envs or (4096 if gpu else 4),
                              num_minibatches=cfg.num_minibatches or (4 if gpu else 1))
    if cfg.horizon % cfg.seq_len or cfg.num_envs % cfg.num_minibatches:
        raise ValueError("seq_len must divide horizon and num_minibatches must divide num_envs")
    return cfg


def load_teacher(path: str, device: str) -> tuple[ActorCritic, dict]:
    """The frozen teacher and its checkpoint (for the curriculum state). Raises CheckpointError."""
    teacher, payload = load_policy(path, device, "teacher")
    if "env" not in payload:
        raise CheckpointError(f"teacher checkpoint {path!r} lacks its env (curriculum) state")
    teacher.eval().requires_grad_(False)
    return teacher, payload


def make_env(cfg: StudentCfg, teacher_payload: dict, rank: int = 0):
    """Depth on, curricula frozen where the teacher ended them."""
    from env import CatchEnv, CatchEnvCfg
    env_cfg = CatchEnvCfg(depth=True, depth_width=cfg.depth_width, depth_height=cfg.depth_height,
                          throw_curriculum=False, object_curriculum=False, seed=cfg.seed + rank)
    env = CatchEnv(cfg.num_envs, cfg.device, env_cfg)
    env.load_state_dict(teacher_payload["env"])  # stages as the teacher left them; they no longer move
    if rank > 0:  # the teacher's env RNG came with the state: other ranks draw tosses of their own
        env.gen.manual_seed(cfg.seed + rank)
    return env


@torch.no_grad()
def collect(env, student: StudentPolicy, teacher, buf: dict, cursor: dict, cfg: StudentCfg) -> tuple[dict, dict]:
    """T steps of all worlds with the student acting; stores its inputs and the teacher's labels."""
    obs, h_s, h_t, starts = cursor["obs"], cursor["h_student"], cursor["h_teacher"], cursor["starts"]
    succ, ended = torch.zeros((), device=env.device), torch.zeros((), device=env.device)
    for t in range(cfg.horizon):
        if t % cfg.seq_len == 0:
            buf["h0"][t // cfg.seq_len] = h_s  # the state each stored sequence starts from
        buf["depth"][t] = obs["depth"].half()
        buf["proprio"][t] = obs["proprio"]
        buf["starts"][t] = starts
        buf["aux_target"][t] = obs["critic"][:, AUX_TARGET_SLICE]
        label, h_t = teacher.act_deterministic({"policy": obs["policy"], "critic": obs["critic"]}, h_t)
        buf["label"][t] = label
        mean, _, h_s = student.step(obs, h_s)
        action = mean + torch.exp(student.log_std) * torch.randn_like(mean) if cfg.action_noise else mean
        obs, _, done, info = env.step(action.clamp(-1.0, 1.0))
        h_s = reset_hidden(h_s, done)
        h_t = reset_hidden(h_t, done)
        starts = done
        succ += (done & info["success"]).sum()
        ended += done.sum()
    cursor = {"obs": obs, "h_student": h_s, "h_teacher": h_t, "starts": starts}
    return cursor, {"success": succ, "episodes": ended}


def distill_loss(student: StudentPolicy, batch: dict, teacher_std: torch.Tensor, cfg: StudentCfg):
    """Imitation (+ aux) loss of stored sequences: batch tensors (L, B, ...), h0 (S, B, H)."""
    mean, aux = student.sequence({"depth": batch["depth"].float(), "proprio": batch["proprio"]}, batch["h0"],
                                 batch["starts"])
    weight = 1.0 / teacher_std.square() if cfg.std_weighted else torch.ones_like(teacher_std)
    imitation = ((mean - batch["label"]).square() * weight).mean()
    aux_loss = (aux - batch["aux_target"]).square().mean()
    return imitation + cfg.aux_coef * aux_loss, imitation, aux_loss


def update(student, optimizer, buf: dict, teacher_std, cfg: StudentCfg, gen: torch.Generator) -> dict:
    """Minibatches of whole sequences (world x time chunk), TBPTT over seq_len steps."""
    T, N, L = cfg.horizon, cfg.num_envs, cfg.seq_len
    chunks = T // L

    def chunked(x):  # (T, N, ...) -> (L, chunks * N, ...): one column per stored sequence
        return x.reshape(chunks, L, N, *x.shape[2:]).transpose(0, 1).reshape(L, chunks * N, *x.shape[2:])

    data = {k: chunked(buf[k]) for k in ("depth", "proprio", "starts", "label", "aux_target")}
    h0 = buf["h0"].permute(1, 0, 2, 3).reshape(buf["h0"].shape[1], chunks * N, -1)  # (S, chunks*N, H)
    stats = torch.zeros(3, device=buf["label"].device)
    steps = 0
    for _ in range(cfg.epochs):
        order = torch.randperm(chunks * N, generator=gen).to(buf["label"].device)
        for mb in order.chunk(cfg.num_minibatches):
            batch = {k: v[:, mb] for k, v in data.items()}
            batch["h0"] = h0[:, mb]
            batch["starts"] = batch["starts"].clone()
            batch["starts"][0] = False  # h0 already is the state after any reset at the chunk's first step
            loss, imitation, aux = distill_loss(student, batch, teacher_std, cfg)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            all_reduce_grads_(student.parameters())  # torchrun: mean gradient over ranks (no-op in one process)
            torch.nn.utils.clip_grad_norm_(student.parameters(), cfg.max_grad_norm)
            optimizer.step()
            stats += torch.stack([loss.detach(), imitation.detach(), aux.detach()])
            steps += 1
    return dict(zip(("loss/total", "loss/imitation", "loss/aux"), all_reduce_mean_(stats / steps).tolist()))


def make_checkpoint(cfg: StudentCfg, student: StudentPolicy, optimizer, env, gen: torch.Generator,
                    counters: dict) -> dict:
    """Everything the next update depends on, as plain data (see models.save_checkpoint)."""
    return {"format": CHECKPOINT_FORMAT, "student": student.state_dict(), "model": student.describe(),
            "optimizer": optimizer.state_dict(), "env": env.state_dict(),  # env: its toss RNG (curricula frozen)
            "update": counters["update"], "env_steps": counters["env_steps"], "wall_s": counters["wall_s"],
            "rng": {**capture_rng_state(), "shuffle": gen.get_state()},  # shuffle: the minibatch order
            "config": dataclasses.asdict(cfg), "teacher": cfg.teacher}


def restore_checkpoint(payload: dict, path: str, student: StudentPolicy, optimizer, env, gen: torch.Generator) -> dict:
    """Load a make_checkpoint() payload into live objects (not the global RNGs); returns the counters. Checkpoints
    written before the env and shuffle states were saved still load (those two then start afresh)."""
    if payload["format"] != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path!r} is not a student checkpoint")
    load_state_checked(student, payload["student"], path, "student")
    load_state_checked(optimizer, payload["optimizer"], path, "optimizer")
    if "env" in payload:
        env.load_state_dict(payload["env"])
    if "shuffle" in payload.get("rng", {}):
        gen.set_state(payload["rng"]["shuffle"].cpu())
    return {k: payload[k] for k in ("update", "env_steps", "wall_s")}


def export_onnx(student_path: str, teacher_path: str | None, out: str, device: str = "cpu") -> list[str]:
    """Student (and teacher) policy step to ONNX: inputs, hidden in -> action, hidden out. Returns written paths."""
    student, _ = load_policy(student_path, device, "student")
    student.eval()
    d = student.obs_dims
    h0 = student.initial_hidden(2, device)
    written = []
    torch.onnx.export(PolicyStep(student), (torch.rand(2, *d["depth"]) * 3, torch.randn(2, d["proprio"]), h0), out,
                      input_names=["depth", "proprio", "hidden"], output_names=["action", "hidden_out"],
                      dynamic_axes={"depth": {0: "batch"}, "proprio": {0: "batch"}, "hidden": {1: "batch"},
                                    "action": {0: "batch"}, "hidden_out": {1: "batch"}}, dynamo=False)
    written.append(out)
    if teacher_path and os.path.exists(teacher_path):
        teacher, _ = load_teacher(teacher_path, device)
        teacher_out = os.path.splitext(out)[0] + "_teacher.onnx"
        th = teacher.initial_hidden(2, device)["actor"]
        torch.onnx.export(PolicyStep(teacher), (torch.randn(2, teacher.obs_dims["policy"]), th), teacher_out,
                          input_names=["policy", "hidden"], output_names=["action", "hidden_out"],
                          dynamic_axes={"policy": {0: "batch"}, "hidden": {1: "batch"}, "action": {0: "batch"},
                                        "hidden_out": {1: "batch"}}, dynamo=False)
        written.append(teacher_out)
    return written


def train(cfg: StudentCfg, env=None, teacher=None, teacher_payload=None) -> dict:
    start = time.time()
    rank, world, _, rank_device = init_distributed()  # torchrun; WORLD_SIZE 1 changes nothing
    main_rank = is_main()
    if world > 1 and env is None and (cfg.device is None or cfg.device.startswith("cuda")):
        cfg = dataclasses.replace(cfg, device=rank_device)
    cfg = resolve(cfg)
    torch.manual_seed(cfg.seed + rank)
    if teacher is None:
        teacher, teacher_payload = load_teacher(cfg.teacher, cfg.device)
    env = env or make_env(cfg, teacher_payload, rank)
    resume = load_checkpoint(cfg.resume, cfg.device, ("format", "student", "optimizer", "update")) if cfg.resume else None
    run_dir = os.path.dirname(os.path.abspath(cfg.resume)) if resume else \
        broadcast_object(os.path.join(cfg.log_dir, cfg.name or time.strftime("student_%Y%m%d-%H%M%S")))
    if main_rank:
        os.makedirs(run_dir, exist_ok=True)
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump(dataclasses.asdict(cfg), f, indent=2)
    net_cfg = dataclasses.replace(cfg.net, depth_near=env.cfg.depth_near, depth_far=env.cfg.depth_far)
    student = StudentPolicy(env.obs_dims, env.num_actions, net_cfg).to(cfg.device)
    broadcast_module_(student)  # rank 0's initial weights on every rank
    optimizer = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)  # minibatch order, common to all ranks
    counters = {"update": 0, "env_steps": 0, "wall_s": 0.0}
    if resume:
        counters = restore_checkpoint(resume, cfg.resume, student, optimizer, env, gen)
        if rank > 0:  # the checkpoint holds rank 0's env RNG: the others draw tosses of their own
            env.gen.manual_seed(cfg.seed + rank + 7919 * counters["update"])
    teacher_std = torch.exp(teacher._log_std()).detach()  # state-independent sigma of the teacher, (A,)

    T, N, dev = cfg.horizon, cfg.num_envs, env.device
    H, W = cfg.depth_height, cfg.depth_width
    buf = {"depth": torch.zeros(T, N, 1, H, W, dtype=torch.float16, device=dev),
           "proprio": torch.zeros(T, N, env.obs_dims["proprio"], device=dev),
           "starts": torch.zeros(T, N, dtype=torch.bool, device=dev),
           "label": torch.zeros(T, N, env.num_actions, device=dev),
           "aux_target": torch.zeros(T, N, 3, device=dev),
           "h0": torch.zeros(T // cfg.seq_len, student.trunk.state_size, N, cfg.net.rnn_hidden, device=dev)}
    obs = env.reset()
    cursor = {"obs": obs, "h_student": student.initial_hidden(N, dev),
              "h_teacher": teacher.initial_hidden(N, dev), "starts": torch.ones(N, dtype=torch.bool, device=dev)}
    if resume:
        if rank == 0:
            restore_rng_state(resume["rng"])
        else:  # only rank 0's RNG is saved: the others reseed (so a checkpoint resumes with any N)
            torch.manual_seed(cfg.seed + rank + 7919 * counters["update"])
    ckpt_path = os.path.join(run_dir, "checkpoint.pt")
    csv_path = os.path.join(run_dir, "progress.csv")
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm
    writer, log = None, None
    if main_rank:  # rank 0 alone logs and checkpoints
        writer = SummaryWriter(run_dir, purge_step=counters["env_steps"] + 1 if resume else None)
        log = CsvLog(csv_path, counters["update"] if resume else None)  # resume: rows past the checkpoint dropped
    bar = tqdm(total=cfg.max_updates, initial=counters["update"], unit="upd", desc=os.path.basename(run_dir),
               disable=not main_rank)
    wall_before, budget = counters["wall_s"], (cfg.max_minutes or math.inf) * 60
    rows = []

    def save():
        if not main_rank:
            return
        save_checkpoint(ckpt_path, make_checkpoint(cfg, student, optimizer, env, gen, counters))

    try:
        # rank 0's clock decides for all ranks, so they leave the loop together
        while broadcast_object((cfg.max_updates is None or counters["update"] < cfg.max_updates) and
                               wall_before + time.time() - start < budget):
            t0 = time.time()
            for g in optimizer.param_groups:  # linear warm-up
                g["lr"] = cfg.lr * min(1.0, 0.01 + counters["update"] / max(1, cfg.lr_warmup_updates))
            cursor, roll = collect(env, student, teacher, buf, cursor, cfg)
            roll = {k: all_reduce_sum_(v) for k, v in roll.items()}  # global success rate
            stats = update(student, optimizer, buf, teacher_std, cfg, gen)
            # after the gradient steps, so the update saw the same normalisation the rollout acted with
            student.proprio_normalizer.update(buf["proprio"])
            counters["update"] += 1
            counters["env_steps"] += T * N * world
            counters["wall_s"] = wall_before + time.time() - start
            episodes = float(roll["episodes"])
            row = {"update": counters["update"], "env_steps": counters["env_steps"], "wall_s": counters["wall_s"],
                   "success_rate": float(roll["success"]) / episodes if episodes else math.nan,
                   "perf/env_steps_per_s": T * N * world / (time.time() - t0), "lr": optimizer.param_groups[0]["lr"], **stats}
            rows.append(row)
            if not main_rank:
                continue
            log.append(row)
            for k, v in row.items():
                if k != "update" and not (isinstance(v, float) and math.isnan(v)):
                    writer.add_scalar(k, v, counters["env_steps"])
            bar.set_postfix(imit=f"{stats['loss/imitation']:.3f}", aux=f"{stats['loss/aux']:.4f}",
                            succ=f"{row['success_rate']:.2f}", sps=f"{row['perf/env_steps_per_s']:.0f}")
            bar.update(1)
            if counters["update"] % cfg.checkpoint_every == 0:
                save()
    except KeyboardInterrupt:
        print("\ninterrupted: saving a checkpoint", file=sys.stderr)
    finally:
        bar.close()
    save()
    if writer is not None:
        writer.close()
    return {"run_dir": run_dir, "checkpoint": ckpt_path, "update": counters["update"],
            "env_steps": counters["env_steps"], "wall_s": counters["wall_s"], "last": rows[-1] if rows else {}}


def main(argv: list[str]):
    cfg = config_from_args(StudentCfg, argv, description=__doc__.split("\n")[0])
    try:
        if cfg.export_onnx:
            if not cfg.checkpoint:
                raise SystemExit("--export-onnx needs --checkpoint PATH (a student checkpoint)")
            for path in export_onnx(cfg.checkpoint, cfg.teacher, cfg.export_onnx):
                print("wrote", path)
            return None
        summary = train(cfg)
    except CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)
    if is_main():
        print(json.dumps({k: v for k, v in summary.items() if k != "last"}, indent=2))
    shutdown_distributed()
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
