#!/usr/bin/env python3
"""PyTorch reference benchmark of ObstaDiff's diffusion policy.

Mirrors what ``obstadiff bench policy --preset quick --json`` measures in Rust, on the
same network written here in plain PyTorch (fp32, CPU, random weights, random inputs):

* StructuredObsEncoder: a mask branch (3 -> 32 channels) and a depth branch (1 -> 16),
  each four Conv2d -> GroupNorm -> ReLU blocks with (kernel, stride) (5,2), (3,2), (3,1),
  (3,1) and padding k//2, then a spatial softmax (expected (x, y) per channel on a
  [-1, 1] grid); 2*32 + 2*16 + 7 (pose) = 103 features per frame, T_o = 2 frames ->
  206-D global condition.
* Diffusion Policy's ConditionalUnet1D: action dim 7, horizon 16, down_dims 64,128,256,
  kernel 5, GroupNorm(8), step embedding 128, FiLM (scale, bias) residual blocks.
* DDIM, squared-cosine ("squaredcos_cap_v2") betas, K = 100 training steps, eta = 0,
  "leading" timesteps K/N apart, set_alpha_to_one, x0 clipped to [-1, 1], prediction
  type "sample" (the quick preset's) or "epsilon".

Figures (keys as the Rust JSON; ``preset`` is "quick-torch", "paper-torch" or
"custom-torch" by the sizes):

* ``step_ms``: median of one denoising step at batch 1 with a fixed global condition
  (one U-Net forward + the DDIM update, as the Rust ``step_ms``), under inference_mode.
* ``replan_ms``: median of one re-plan at batch 1: encoder on the T_o frames + N DDIM steps.
* ``train_samples_per_s``: batch / median time of one training step (encoder on B*T_o
  frames, noise at random timesteps, U-Net forward, MSE, backward, AdamW, EMA update of a
  copy of all parameters with ``torch._foreach_lerp_``).

Setup and run (the full benchmark, default sizes, 2 threads)::

    python3 -m venv ~/torchenv
    ~/torchenv/bin/pip install -r scripts/requirements-bench.txt
    ~/torchenv/bin/python scripts/bench_torch.py --json
    # the paper preset's sizes (about 1.5 min on 2 cores):
    ~/torchenv/bin/python scripts/bench_torch.py --json --height 240 --width 320 \
        --down-dims 512,1024,2048 --steps 100 --prediction epsilon \
        --step-reps 10 --replans 2 --train-steps 3 --train-warmup 1

Compare with ``obstadiff bench policy --preset quick|paper --json`` (Rust uses
RAYON_NUM_THREADS or all cores; pass the same count here with ``--threads``). PyPI's
Linux wheel brings CUDA libraries it does not use here; PyTorch's CPU-only index
(``--index-url https://download.pytorch.org/whl/cpu``) is smaller where reachable.
``--quick`` runs a tiny smoke test (few repetitions) instead of the benchmark.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import statistics
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

POSE_DIM = 7  # end-effector pose (position + quaternion); also the action dimension
HORIZON = 16
N_OBS_STEPS = 2
KERNEL_SIZE = 5
N_GROUPS = 8
STEP_EMBED_DIM = 128
NUM_TRAIN_TIMESTEPS = 100
ENCODER_BLOCKS = ((5, 2), (3, 2), (3, 1), (3, 1))
# The Rust encoder (crates/obstadiff-policy/src/encoder.rs) uses one GroupNorm group per
# 16 channels: 2 groups in the 32-wide mask branch, 1 in the 16-wide depth branch.
ENCODER_GROUP_SIZE = 16


# --------------------------------------------------------------------------- encoder


class ConvBlock2d(nn.Module):
    """Conv2d ("same" padding k//2) -> GroupNorm -> ReLU."""

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int, groups: int):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2)
        self.norm = nn.GroupNorm(groups, c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.norm(self.conv(x)))


def spatial_softmax(features: torch.Tensor) -> torch.Tensor:
    """[N, C, H, W] -> [N, 2C]: expected (x, y) of each channel's softmax over the map,
    x along the width, both on a [-1, 1] grid with pixel centres at the ends; ordered
    x0, y0, x1, y1, ..."""
    n, c, h, w = features.shape
    attention = torch.softmax(features.reshape(n * c, h * w), dim=1)
    xs = torch.linspace(-1.0, 1.0, w) if w > 1 else torch.zeros(1)
    ys = torch.linspace(-1.0, 1.0, h) if h > 1 else torch.zeros(1)
    grid = torch.stack(
        [xs.repeat(h), ys.repeat_interleave(w)], dim=1
    ).to(features)  # [H*W, 2], row-major over (y, x)
    return (attention @ grid).reshape(n, 2 * c)


class Branch(nn.Module):
    def __init__(self, c_in: int, width: int, groups: int):
        super().__init__()
        self.blocks = nn.Sequential(
            *[
                ConvBlock2d(c_in if i == 0 else width, width, k, s, groups)
                for i, (k, s) in enumerate(ENCODER_BLOCKS)
            ]
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return spatial_softmax(self.blocks(x))


class StructuredObsEncoder(nn.Module):
    """TOB [N, 4, H, W] (3 masks + depth) and pose [N, 7] -> [N, 2*mask + 2*depth + 7]."""

    def __init__(self, mask_channels: int = 32, depth_channels: int = 16, gn_groups: int = 0):
        super().__init__()

        def groups(c: int) -> int:
            g = gn_groups if gn_groups > 0 else max(c // ENCODER_GROUP_SIZE, 1)
            if c % g:
                raise ValueError(f"{g} GroupNorm groups do not divide {c} channels")
            return g

        self.masks = Branch(3, mask_channels, groups(mask_channels))
        self.depth = Branch(1, depth_channels, groups(depth_channels))
        self.out_dim = 2 * mask_channels + 2 * depth_channels + POSE_DIM

    def forward(self, tob: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.masks(tob[:, :3]), self.depth(tob[:, 3:4]), pose], dim=1)

    def global_cond(self, tob: torch.Tensor, pose: torch.Tensor, batch: int) -> torch.Tensor:
        """B*T_o frames (sample-major) -> [B, T_o * out_dim]."""
        return self.forward(tob, pose).reshape(batch, -1)


# --------------------------------------------------------------------------- U-Net


class Conv1dBlock(nn.Module):
    """Conv1d (padding k//2) -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel: int, n_groups: int):
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2)
        self.norm = nn.GroupNorm(n_groups, c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.mish(self.norm(self.conv(x)))


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, n_groups: int):
        super().__init__()
        self.out_channels = c_out
        self.block1 = Conv1dBlock(c_in, c_out, kernel, n_groups)
        self.block2 = Conv1dBlock(c_out, c_out, kernel, n_groups)
        self.cond_encoder = nn.Linear(cond_dim, 2 * c_out)  # Mish applied before it
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def film(self, cond: torch.Tensor) -> torch.Tensor:
        """[B, cond_dim] -> [B, 2C] (first half scale, second half bias)."""
        return self.cond_encoder(F.mish(cond))

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        c = self.out_channels
        scale = film[:, :c].unsqueeze(-1)
        bias = film[:, c:].unsqueeze(-1)
        out = self.block1(x) * scale + bias
        out = self.block2(out)
        return out + self.residual(x)


def sinusoidal_embedding(timesteps: torch.Tensor, dim: int) -> torch.Tensor:
    """[B] -> [B, dim] = [sin(t f), cos(t f)], f_i = exp(-i ln(10000) / (dim/2 - 1))."""
    half = dim // 2
    freqs = torch.exp(
        torch.arange(half, dtype=torch.float64) * -(math.log(10000.0) / (half - 1))
    )
    args = timesteps.to(torch.float64)[:, None] * freqs[None, :]
    return torch.cat([args.sin(), args.cos()], dim=1).to(torch.float32)


class ConditionalUnet1D(nn.Module):
    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        down_dims=(64, 128, 256),
        kernel: int = KERNEL_SIZE,
        n_groups: int = N_GROUPS,
        step_embed_dim: int = STEP_EMBED_DIM,
    ):
        super().__init__()
        d = step_embed_dim
        self.step_embed_dim = d
        self.step_mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        cond = d + global_cond_dim
        dims = [input_dim, *down_dims]
        pairs = list(zip(dims[:-1], dims[1:]))

        def crb(i: int, o: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(i, o, cond, kernel, n_groups)

        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(pairs):
            last = i + 1 == len(pairs)
            self.down.append(
                nn.ModuleList(
                    [
                        crb(c_in, c_out),
                        crb(c_out, c_out),
                        nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1),
                    ]
                )
            )
        mid = dims[-1]
        self.mid = nn.ModuleList([crb(mid, mid), crb(mid, mid)])
        # As Diffusion Policy's reference: up over reversed(pairs[1:]), every level ends in
        # an Upsample1d (its `is_last` test is never true there), so the output has the
        # input's length; the finest down level's skip is left unused.
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(pairs[1:]):
            self.up.append(
                nn.ModuleList(
                    [
                        crb(2 * c_out, c_in),
                        crb(c_in, c_in),
                        nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
                    ]
                )
            )
        start = down_dims[0]
        self.final_block = Conv1dBlock(start, start, kernel, n_groups)
        self.final_conv = nn.Conv1d(start, input_dim, 1)

    def blocks(self):
        """Residual blocks in the order forward_film consumes FiLM terms."""
        out = []
        for res1, res2, _ in self.down:
            out += [res1, res2]
        out += list(self.mid)
        for res1, res2, _ in self.up:
            out += [res1, res2]
        return out

    def films(self, timesteps: torch.Tensor, global_cond: torch.Tensor):
        """FiLM terms of every residual block for timesteps [B] and global_cond [B, G]."""
        step = self.step_mlp(sinusoidal_embedding(timesteps, self.step_embed_dim))
        cond = torch.cat([step, global_cond], dim=1)
        return [b.film(cond) for b in self.blocks()]

    def forward_film(self, sample: torch.Tensor, films) -> torch.Tensor:
        films = iter(films)
        x = sample
        skips = []
        for res1, res2, downsample in self.down:
            x = res1(x, next(films))
            x = res2(x, next(films))
            skips.append(x)
            x = downsample(x)
        for m in self.mid:
            x = m(x, next(films))
        for res1, res2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = res1(x, next(films))
            x = res2(x, next(films))
            x = upsample(x)
        return self.final_conv(self.final_block(x))

    def forward(
        self, sample: torch.Tensor, timesteps: torch.Tensor, global_cond: torch.Tensor
    ) -> torch.Tensor:
        """sample [B, A, T] (channel-first), timesteps [B], global_cond [B, G] -> [B, A, T]."""
        return self.forward_film(sample, self.films(timesteps, global_cond))


class Policy(nn.Module):
    def __init__(self, down_dims, mask_channels=32, depth_channels=16, encoder_gn_groups=0):
        super().__init__()
        self.encoder = StructuredObsEncoder(mask_channels, depth_channels, encoder_gn_groups)
        self.unet = ConditionalUnet1D(POSE_DIM, N_OBS_STEPS * self.encoder.out_dim, down_dims)


def num_params(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


# --------------------------------------------------------------------------- scheduler


class DDIM:
    """squaredcos_cap_v2 betas, DDIM eta = 0, leading timesteps, set_alpha_to_one."""

    def __init__(self, k: int, n: int, prediction: str):
        if not 1 <= n <= k:
            raise ValueError(f"inference steps {n} must be in 1..={k}")

        def alpha_bar(t: float) -> float:
            return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

        betas = np.array(
            [min(1 - alpha_bar((i + 1) / k) / alpha_bar(i / k), 0.999) for i in range(k)],
            dtype=np.float64,
        )
        self.alphas_cumprod = np.cumprod(1.0 - betas)
        self.k, self.ratio, self.prediction = k, k // n, prediction
        self.timesteps = [i * self.ratio for i in reversed(range(n))]

    def alpha_prod(self, t: int) -> float:
        return float(self.alphas_cumprod[t]) if t >= 0 else 1.0

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        a = torch.as_tensor(self.alphas_cumprod, dtype=torch.float32)[t].reshape(-1, 1, 1)
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def step(self, output: torch.Tensor, index: int, x: torch.Tensor) -> torch.Tensor:
        """x_t -> x_{t - K/N} given the network's output (eps or x0)."""
        t = self.timesteps[index]
        a_t, a_prev = self.alpha_prod(t), self.alpha_prod(t - self.ratio)
        sa, sb = math.sqrt(a_t), math.sqrt(1 - a_t)
        if self.prediction == "epsilon":
            eps = output
            x0 = (x - sb * eps) / sa
        else:  # "sample": eps from the unclipped x0, as diffusers
            x0 = output
            eps = (x - sa * x0) / sb
        x0 = x0.clamp(-1.0, 1.0)
        return math.sqrt(a_prev) * x0 + math.sqrt(1 - a_prev) * eps


# --------------------------------------------------------------------------- inputs


def synthetic_frames(n: int, h: int, w: int, gen: torch.Generator):
    """n TOBs (masks one-hot per pixel, depth uniform) [n, 4, H, W] and poses [n, 7]."""
    label = torch.randint(0, 3, (n, h, w), generator=gen)
    masks = F.one_hot(label, 3).permute(0, 3, 1, 2).float()
    depth = torch.rand(n, 1, h, w, generator=gen)
    pose = torch.zeros(n, POSE_DIM)
    pose[:, :3] = torch.rand(n, 3, generator=gen) - 0.5
    pose[:, 6] = 1.0
    return torch.cat([masks, depth], dim=1).contiguous(), pose


def median_ms(times_s) -> float:
    return statistics.median(times_s) * 1e3


# --------------------------------------------------------------------------- benches


def bench_inference(policy: Policy, sched: DDIM, args, gen: torch.Generator):
    enc, unet = policy.encoder, policy.unet
    policy.eval()
    tobs, poses = synthetic_frames(N_OBS_STEPS, args.height, args.width, gen)
    n = len(sched.timesteps)
    with torch.inference_mode():
        cond = enc.global_cond(tobs, poses, 1)
        assert cond.shape == (1, N_OBS_STEPS * enc.out_dim), cond.shape

        def unet_out(x, index, cond, films=None):
            if films is not None:
                return unet.forward_film(x, films[index])
            t = torch.full((x.shape[0],), sched.timesteps[index], dtype=torch.long)
            return unet(x, t, cond)

        def step_films(cond):
            # Optional: FiLM terms precomputed per re-plan, as the Rust inference path.
            if not args.precompute_film:
                return None
            ts = torch.tensor(sched.timesteps, dtype=torch.long)
            per_block = unet.films(ts, cond.expand(n, -1))
            return [[f[i : i + 1] for f in per_block] for i in range(n)]

        x = torch.randn(1, POSE_DIM, HORIZON, generator=gen)  # (B, 16, 7) transposed
        films = step_films(cond)
        out = unet_out(x, 0, cond, films)
        assert out.shape == (1, POSE_DIM, HORIZON), out.shape
        for r in range(args.warmup):
            x = sched.step(unet_out(x, r % n, cond, films), r % n, x)
        step_times = []
        for r in range(args.step_reps):
            t0 = time.perf_counter()
            x = sched.step(unet_out(x, r % n, cond, films), r % n, x)
            step_times.append(time.perf_counter() - t0)

        def replan():
            cond = enc.global_cond(tobs, poses, 1)
            films = step_films(cond)
            x = torch.randn(1, POSE_DIM, HORIZON, generator=gen)
            for index in range(n):
                x = sched.step(unet_out(x, index, cond, films), index, x)
            return x.transpose(1, 2)  # (B, 16, 7)

        plan = replan()  # warm-up
        assert plan.shape == (1, HORIZON, POSE_DIM) and torch.isfinite(plan).all()
        plan_times = []
        for _ in range(args.replans):
            t0 = time.perf_counter()
            replan()
            plan_times.append(time.perf_counter() - t0)
    return median_ms(step_times), median_ms(plan_times)


def bench_training(policy: Policy, sched: DDIM, args, gen: torch.Generator):
    b, enc, unet = args.batch, policy.encoder, policy.unet
    policy.train()
    opt = torch.optim.AdamW(
        policy.parameters(), lr=1e-4, betas=(0.95, 0.999), eps=1e-8, weight_decay=1e-6
    )
    ema = copy.deepcopy(policy).requires_grad_(False)
    ema_params = list(ema.parameters())
    params = list(policy.parameters())
    decay = 0.999
    tobs, poses = synthetic_frames(b * N_OBS_STEPS, args.height, args.width, gen)
    actions = torch.rand(b, POSE_DIM, HORIZON, generator=gen) * 2 - 1

    def step() -> float:
        noise = torch.randn(b, POSE_DIM, HORIZON, generator=gen)
        t = torch.randint(0, sched.k, (b,), generator=gen)
        noisy = sched.add_noise(actions, noise, t)
        cond = enc.global_cond(tobs, poses, b)
        pred = unet(noisy, t, cond)
        target = actions if sched.prediction == "sample" else noise
        loss = F.mse_loss(pred, target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(ema_params, params, 1.0 - decay)
        return loss.item()

    losses = [step() for _ in range(args.train_warmup)]
    times = []
    for _ in range(args.train_steps):
        t0 = time.perf_counter()
        losses.append(step())
        times.append(time.perf_counter() - t0)
    if not all(math.isfinite(v) for v in losses):
        raise RuntimeError(f"non-finite training loss: {losses}")
    return b / statistics.median(times), losses


def preset_name(down_dims, height: int, width: int) -> str:
    """The Rust preset these sizes mirror, suffixed "-torch" ("custom-torch" for others)."""
    sizes = (list(down_dims), height, width)
    if sizes == ([64, 128, 256], 48, 64):
        return "quick-torch"
    if sizes == ([512, 1024, 2048], 240, 320):
        return "paper-torch"
    return "custom-torch"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--height", type=int, default=48)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--steps", type=int, default=16, help="DDIM steps per re-plan")
    p.add_argument("--batch", type=int, default=32, help="training batch")
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    p.add_argument("--down-dims", default="64,128,256", help="comma list of U-Net widths")
    p.add_argument("--prediction", choices=["sample", "epsilon"], default="sample")
    p.add_argument("--mask-channels", type=int, default=32)
    p.add_argument("--depth-channels", type=int, default=16)
    p.add_argument(
        "--encoder-gn-groups",
        type=int,
        default=0,
        help="GroupNorm groups in the encoder; 0 = one per 16 channels, as the Rust encoder",
    )
    p.add_argument(
        "--precompute-film",
        action="store_true",
        help="inference: compute the FiLM terms once per re-plan (as the Rust inference "
        "path) instead of in every U-Net forward",
    )
    p.add_argument("--step-reps", type=int, default=30, help="timed denoising steps")
    p.add_argument("--replans", type=int, default=5, help="timed re-plans")
    p.add_argument("--train-steps", type=int, default=10, help="timed training steps")
    p.add_argument("--warmup", type=int, default=3, help="untimed denoising steps")
    p.add_argument("--train-warmup", type=int, default=3, help="untimed training steps")
    p.add_argument(
        "--quick",
        action="store_true",
        help="smoke test: 3 steps, 1 re-plan, 2 training steps, 1 warm-up each",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    if args.quick:
        args.step_reps, args.replans, args.train_steps = 3, 1, 2
        args.warmup, args.train_warmup = 1, 1
    down_dims = [int(v) for v in args.down_dims.split(",") if v.strip()]
    if not down_dims:
        p.error("--down-dims needs at least one width")
    if min(args.step_reps, args.replans, args.train_steps, args.batch) < 1:
        p.error("repetition counts and --batch must be at least 1")

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    policy = Policy(down_dims, args.mask_channels, args.depth_channels, args.encoder_gn_groups)
    sched = DDIM(NUM_TRAIN_TIMESTEPS, args.steps, args.prediction)

    step_ms, replan_ms = bench_inference(policy, sched, args, gen)
    train_sps, losses = bench_training(policy, sched, args, gen)

    report = {
        "preset": preset_name(down_dims, args.height, args.width),
        "down_dims": down_dims,
        "obs_hw": [args.height, args.width],
        "ddim_steps": args.steps,
        "batch": args.batch,
        "threads": torch.get_num_threads(),
        "unet_params": num_params(policy.unet),
        "encoder_params": num_params(policy.encoder),
        "inference_weights": "f32",
        "prediction": args.prediction,
        "precompute_film": args.precompute_film,
        "step_ms": step_ms,
        "replan_ms": replan_ms,
        "train_samples_per_s": train_sps,
        "torch_version": torch.__version__,
    }
    if args.json:
        print(json.dumps(report))
        return
    print(f"policy bench, PyTorch {torch.__version__} ({report['threads']} threads, fp32, CPU)")
    print(
        f"  U-Net down_dims {down_dims}, obs {args.height}×{args.width}, "
        f"{report['unet_params']} / {report['encoder_params']} parameters (U-Net / encoder)"
    )
    print(f"  one DDIM step (batch 1):          {step_ms:>9.2f} ms")
    print(f"  one re-plan, {args.steps:>3} steps (batch 1): {replan_ms:>9.1f} ms")
    print(f"  training (batch {args.batch}):              {train_sps:>9.1f} samples/s")
    print(f"  training loss (last step):        {losses[-1]:>9.4f}")


if __name__ == "__main__":
    main()
