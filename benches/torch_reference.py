"""The complete PCR / RAD-SAC update of docs/algorithm.md in eager PyTorch, timed.

What one timed update is (every iteration, as if actor_update_freq = critic_target_update_freq = 1):
  1. critic step  (critic convs, fc, LayerNorm, both Q heads; Adam 0.9/0.999, lr 1e-3)
  2. actor step   (actor fc+LN over the critic's conv weights, detached at the conv output; trunk)
     then temperature step (log alpha; Adam 0.5/0.999, lr 1e-4)
  3. aux step     (pcr variants only: online encoder + h + q_alpha (+ q_beta) (+ W); Adam 0.9/0.999, lr 1e-3)
  4. EMA of the critic target (tau 0.05 encoder, 0.01 Q heads)

Data: random uint8 observations of the encoder input size (9 x S x S) created once on the device,
random actions in [-1, 1] and random rewards. The augmentation (random crop / translate) is NOT part of
the timed update: the batch is given as already augmented views (obs, next_obs) plus the centre views
(obs_c, next_obs_c) the target encoder reads for the aux loss. The uint8 -> float / 255 conversion is
inside the timed region. Timing uses time.perf_counter (with torch.cuda.synchronize() on CUDA):
median and min over --iters updates after --warmup.

Choices worth stating (the Rust side makes the same ones):
  - pcr-no-cons still computes zbar_t and h(zbar_t, a) like the other pcr variants (the analytic
    count below includes them for every pcr variant).
  - The actor backward is restricted to the actor's parameters (backward(inputs=...)), so autograd
    computes only the input gradients through the Q heads and the dW of the actor's own fc, as
    counted (q_bwd_input, enc_bwd_head); the critic's parameters get no gradient from it.

The last line printed on stdout is one JSON object:
  {"variant","backend","adapter","batch","image_size","median_ms","min_ms","gflop","gflops",
   "peak_fraction","precision"}
Everything else goes to stderr.

Usage:
  .venv-torch/bin/python benches/torch_reference.py --variant pcr --batch 64 --image-size 108 \
      --iters 5 --warmup 2 --device cpu --threads 2 [--precision default|strict] [--action-dim 6] [--check]
  .venv-torch/bin/python benches/torch_reference.py --cases pcr:512:108:default,pcr:512:108:strict --device cuda
      (several rows in one process, one JSON line each; "default" is PyTorch's own setting, TF32 in
      cuDNN's convolutions and none in matmuls; "strict" turns TF32 off everywhere)
"""
import argparse
import json
import math
import os
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as Fn

VARIANTS = ("pcr", "pcr-no-cons", "pcr-contrastive", "rad")
FEATURE = 50
HIDDEN = 1024
AUX_HIDDEN = 1024
FILTERS = 32
GAMMA = 0.99
INIT_ALPHA = 0.1
LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0
TAU_ENC, TAU_Q = 0.05, 0.01


def conv_sizes(image_size):
    """Output side of each of the four convs: 3x3 stride 2 then three 3x3 stride 1, no padding."""
    s = (image_size - 3) // 2 + 1
    out = [s]
    for _ in range(3):
        s = s - 2
        out.append(s)
    return out


def update_gflop(variant, batch, image_size, action_dim=6):
    """Analytic floating-point work of one complete update, in GFLOP (FLOPs = 2 x MACs).

    Elementwise ops, LayerNorm, losses and Adam are not counted. Per-sample MACs, with the convs
    conv_i = Ho_i*Wo_i*Cout*Cin_i*9 (Ho: 41,39,37,35 for 84; 53,51,49,47 for 108), flat = 32*D*D,
    F = 50, H = 1024 (critic/actor hidden), G = 1024 (aux hidden), A = action dim:
      enc_fwd = sum_i conv_i + flat*F
      enc_bwd_full = 2*flat*F + conv_0 + 2*(conv_1 + conv_2 + conv_3)   (fc dw+dx; conv0 dw only; others dw+dx)
      enc_bwd_head = flat*F                                              (fc dw only: the detached actor head)
      q_fwd = (F+A)*H + H*H + H ; q_bwd = 2*q_fwd ; q_bwd_input = q_fwd
      t_fwd = F*H + H*H + H*2*A ; t_bwd = 2*t_fwd
      d_fwd = (F+A)*G + G*F ; d_bwd = 2*d_fwd
      p_fwd = 2*F*G ; p_bwd = 2*p_fwd
    Per update (batch B):
      critic = B*(enc_fwd [actor on next obs] + t_fwd + enc_fwd [target] + 2*q_fwd [target]
                  + enc_fwd [critic] + 2*q_fwd + 2*q_bwd + enc_bwd_full)
      actor  = B*(enc_fwd [actor] + t_fwd + enc_fwd [critic, detached] + 2*q_fwd + 2*q_bwd_input
                  + t_bwd + enc_bwd_head)
      aux (pcr variants) = B*(2*enc_fwd [target on obs and next obs] + d_fwd [target h] + enc_fwd [online]
                  + d_fwd + p_fwd + p_bwd + d_bwd + enc_bwd_full)
                + (pcr and pcr-contrastive: B*(p_fwd + p_bwd))
                + (pcr-contrastive: 3*(B*F*F + B*B*F))
      MACs = critic + actor + aux; gflop = 2*MACs/1e9.
    """
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}")
    B, F, H, G, A = batch, FEATURE, HIDDEN, AUX_HIDDEN, action_dim
    ho = conv_sizes(image_size)
    cin = [9, FILTERS, FILTERS, FILTERS]
    conv = [ho[i] * ho[i] * FILTERS * cin[i] * 9 for i in range(4)]
    flat = FILTERS * ho[3] * ho[3]
    enc_fwd = sum(conv) + flat * F
    enc_bwd_full = 2 * flat * F + conv[0] + 2 * (conv[1] + conv[2] + conv[3])
    enc_bwd_head = flat * F
    q_fwd = (F + A) * H + H * H + H
    q_bwd = 2 * q_fwd
    q_bwd_input = q_fwd
    t_fwd = F * H + H * H + H * 2 * A
    t_bwd = 2 * t_fwd
    d_fwd = (F + A) * G + G * F
    d_bwd = 2 * d_fwd
    p_fwd = 2 * F * G
    p_bwd = 2 * p_fwd
    critic = B * (enc_fwd + t_fwd + enc_fwd + 2 * q_fwd + enc_fwd + 2 * q_fwd + 2 * q_bwd + enc_bwd_full)
    actor = B * (enc_fwd + t_fwd + enc_fwd + 2 * q_fwd + 2 * q_bwd_input + t_bwd + enc_bwd_head)
    aux = 0
    if variant != "rad":
        aux = B * (2 * enc_fwd + d_fwd + enc_fwd + d_fwd + p_fwd + p_bwd + d_bwd + enc_bwd_full)
        if variant in ("pcr", "pcr-contrastive"):
            aux += B * (p_fwd + p_bwd)
        if variant == "pcr-contrastive":
            aux += 3 * (B * F * F + B * B * F)
    return 2 * (critic + actor + aux) / 1e9


# ---------------------------------------------------------------- networks

def orthogonal_linear(layer):
    nn.init.orthogonal_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def delta_orthogonal_conv(conv):
    """Zeros except the 3x3 centre, which is orthogonal with the ReLU gain."""
    with torch.no_grad():
        conv.weight.zero_()
        centre = torch.empty(conv.out_channels, conv.in_channels)
        nn.init.orthogonal_(centre, gain=nn.init.calculate_gain("relu"))
        conv.weight[:, :, 1, 1] = centre
        conv.bias.zero_()
    return conv


def mlp(sizes):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(orthogonal_linear(nn.Linear(sizes[i], sizes[i + 1])))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class Convs(nn.Module):
    def __init__(self):
        super().__init__()
        self.convs = nn.ModuleList([
            delta_orthogonal_conv(nn.Conv2d(9, FILTERS, 3, stride=2)),
            delta_orthogonal_conv(nn.Conv2d(FILTERS, FILTERS, 3, stride=1)),
            delta_orthogonal_conv(nn.Conv2d(FILTERS, FILTERS, 3, stride=1)),
            delta_orthogonal_conv(nn.Conv2d(FILTERS, FILTERS, 3, stride=1)),
        ])

    def forward(self, x_uint8):
        x = x_uint8.float() / 255.0
        for c in self.convs:
            x = torch.relu(c(x))
        return x.flatten(1)


class Head(nn.Module):
    """fc + LayerNorm (no tanh): the projector after the convs."""

    def __init__(self, flat):
        super().__init__()
        self.fc = orthogonal_linear(nn.Linear(flat, FEATURE))
        self.ln = nn.LayerNorm(FEATURE)

    def forward(self, h):
        return self.ln(self.fc(h))


class Critic(nn.Module):
    def __init__(self, flat, action_dim):
        super().__init__()
        self.convs = Convs()
        self.head = Head(flat)
        self.q1 = mlp([FEATURE + action_dim, HIDDEN, HIDDEN, 1])
        self.q2 = mlp([FEATURE + action_dim, HIDDEN, HIDDEN, 1])

    def encode(self, obs, detach_convs=False):
        h = self.convs(obs)
        if detach_convs:
            h = h.detach()
        return self.head(h)

    def qs(self, z, action):
        za = torch.cat([z, action], dim=1)
        return self.q1(za), self.q2(za)

    def encoder_params(self):
        return list(self.convs.parameters()) + list(self.head.parameters())

    def q_params(self):
        return list(self.q1.parameters()) + list(self.q2.parameters())


class Actor(nn.Module):
    """Own fc+LN over the critic's conv weights (the same tensors), detached at the conv output."""

    def __init__(self, convs, flat, action_dim):
        super().__init__()
        self._convs = [convs]  # held outside the module tree: not the actor's parameters
        self.head = Head(flat)
        self.trunk = mlp([FEATURE, HIDDEN, HIDDEN, 2 * action_dim])

    def forward(self, obs):
        h = self._convs[0](obs).detach()
        mu, log_std = self.trunk(self.head(h)).chunk(2, dim=-1)
        log_std = torch.tanh(log_std)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)
        eps = torch.randn_like(mu)
        u = mu + eps * log_std.exp()
        a = torch.tanh(u)
        log_pi = (-0.5 * eps.pow(2) - log_std).sum(-1, keepdim=True) - 0.5 * math.log(2 * math.pi) * mu.shape[-1]
        log_pi = log_pi - torch.log(Fn.relu(1 - a.pow(2)) + 1e-6).sum(-1, keepdim=True)
        return a, log_pi


class Aux(nn.Module):
    def __init__(self, action_dim, variant):
        super().__init__()
        self.h = nn.Sequential(mlp([FEATURE + action_dim, AUX_HIDDEN, FEATURE]), nn.LayerNorm(FEATURE))
        self.q_alpha = mlp([FEATURE, AUX_HIDDEN, FEATURE])
        self.q_beta = mlp([FEATURE, AUX_HIDDEN, FEATURE]) if variant in ("pcr", "pcr-contrastive") else None
        self.W = nn.Parameter(torch.rand(FEATURE, FEATURE)) if variant == "pcr-contrastive" else None

    def dyn(self, z, a):
        return self.h(torch.cat([z, a], dim=1))


def cosine_loss(p, t):
    """D(p, t) = 2 - 2 cos(p, t), averaged over the batch; t carries no gradient."""
    return (2 - 2 * Fn.cosine_similarity(p, t.detach(), dim=-1)).mean()


class Agent:
    def __init__(self, variant, image_size, action_dim, device):
        self.variant = variant
        d = conv_sizes(image_size)[-1]
        flat = FILTERS * d * d
        self.critic = Critic(flat, action_dim).to(device)
        self.critic_target = Critic(flat, action_dim).to(device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        for p in self.critic_target.parameters():
            p.requires_grad_(False)
        self.actor = Actor(self.critic.convs, flat, action_dim).to(device)
        self.log_alpha = torch.tensor(math.log(INIT_ALPHA), device=device, requires_grad=True)
        self.target_entropy = -float(action_dim)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=1e-3, betas=(0.9, 0.999))
        self.actor_params = list(self.actor.parameters())  # head + trunk, not the convs
        self.actor_opt = torch.optim.Adam(self.actor_params, lr=1e-3, betas=(0.9, 0.999))
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=1e-4, betas=(0.5, 0.999))
        self.aux = None
        if variant != "rad":
            self.aux = Aux(action_dim, variant).to(device)
            self.aux_opt = torch.optim.Adam(self.critic.encoder_params() + list(self.aux.parameters()),
                                            lr=1e-3, betas=(0.9, 0.999))
        self.enc_pairs = (self.critic_target.encoder_params(), self.critic.encoder_params())
        self.q_pairs = (self.critic_target.q_params(), self.critic.q_params())

    def _actor_step(self, obs, losses):
        a, logp = self.actor(obs)
        q1a, q2a = self.critic.qs(self.critic.encode(obs, detach_convs=True), a)
        alpha = self.log_alpha.exp().detach()
        actor_loss = (alpha * logp - torch.min(q1a, q2a)).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward(inputs=self.actor_params)
        self.actor_opt.step()
        alpha_loss = (self.log_alpha.exp() * (-logp.detach() - self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        losses["actor"] = actor_loss
        losses["temperature"] = alpha_loss

    def update(self, batch, actor=True, target=True):
        """One update; actor=False skips the actor and temperature steps, target=False the EMA
        (RAD's actor_update_freq and critic_target_update_freq; the timed bench does both)."""
        obs, act, rew, next_obs, obs_c, next_obs_c = batch
        losses = {}
        # 1. critic
        with torch.no_grad():
            a_next, logp_next = self.actor(next_obs)
            q1t, q2t = self.critic_target.qs(self.critic_target.encode(next_obs), a_next)
            alpha = self.log_alpha.exp()
            y = rew + GAMMA * (torch.min(q1t, q2t) - alpha * logp_next)  # not_done = 1
        q1, q2 = self.critic.qs(self.critic.encode(obs), act)
        critic_loss = Fn.mse_loss(q1, y) + Fn.mse_loss(q2, y)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        losses["critic"] = critic_loss
        # 2. actor, then temperature
        if actor:
            self._actor_step(obs, losses)
        # 3. aux
        if self.aux is not None:
            aux = self.aux
            with torch.no_grad():
                zbar_t = self.critic_target.encode(obs_c)
                zbar_next = self.critic_target.encode(next_obs_c)
                zhat_next = aux.dyn(zbar_t, act)  # current h, no gradient
            z = self.critic.encode(obs)
            hz = aux.dyn(z, act)
            loss = cosine_loss(aux.q_alpha(hz), zbar_next)
            losses["pred"] = loss
            if self.variant == "pcr":
                cons = cosine_loss(aux.q_beta(hz), zhat_next)
                losses["cons"] = cons
                loss = loss + cons
            elif self.variant == "pcr-contrastive":
                q = aux.q_beta(hz)
                logits = q @ aux.W @ zhat_next.t()
                logits = logits - logits.max(dim=1, keepdim=True)[0]
                nce = Fn.cross_entropy(logits, torch.arange(logits.shape[0], device=logits.device))
                losses["nce"] = nce
                loss = loss + nce
            self.aux_opt.zero_grad(set_to_none=True)
            loss.backward()
            self.aux_opt.step()
        # 4. EMA of the critic target
        if not target:
            return {n: v.detach() for n, v in losses.items()}
        with torch.no_grad():
            torch._foreach_lerp_(self.enc_pairs[0], self.enc_pairs[1], TAU_ENC)
            torch._foreach_lerp_(self.q_pairs[0], self.q_pairs[1], TAU_Q)
        return {n: v.detach() for n, v in losses.items()}


# ---------------------------------------------------------------- timing

def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform
    return platform.processor() or "cpu"


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def matmul_peak_gflops(device):
    """fp32 matmul rate, the best over shapes (m, n, k): on CPU the Rust probe's (1024^3,
    128 x 1024 x 1024, 512 x 512 x 2048), on CUDA 8192^3; TF32 off."""
    if device.type == "cpu":
        shapes, reps = [(1024, 1024, 1024), (128, 1024, 1024), (512, 512, 2048)], 5
    else:
        shapes, reps = [(8192, 8192, 8192)], 10
    saved = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32,
             torch.get_float32_matmul_precision())
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.set_float32_matmul_precision("highest")
    try:
        rate = 0.0
        for m, n, k in shapes:
            a = torch.randn(m, k, device=device)
            b = torch.randn(k, n, device=device)
            c = a @ b
            sync(device)
            best = float("inf")
            for _ in range(reps):
                t = time.perf_counter()
                c = a @ b
                sync(device)
                best = min(best, time.perf_counter() - t)
            del c
            rate = max(rate, 2 * m * n * k / best / 1e9)
        return rate
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = saved[0], saved[1]
        torch.set_float32_matmul_precision(saved[2])


def random_batch(batch, image_size, action_dim, device, gen):
    shape = (batch, 9, image_size, image_size)
    obs = [torch.randint(0, 256, shape, dtype=torch.uint8, generator=gen).to(device) for _ in range(4)]
    act = (torch.rand(batch, action_dim, generator=gen) * 2 - 1).to(device)
    rew = torch.rand(batch, 1, generator=gen).to(device)
    return obs[0], act, rew, obs[1], obs[2], obs[3]


def parse_cases(text, ap):
    """--cases VARIANT:BATCH:SIZE:PRECISION,... (one process for many rows: on CUDA the import and
    context start cost seconds each)."""
    cases = []
    for item in text.split(","):
        parts = item.strip().split(":")
        if len(parts) != 4 or parts[0] not in VARIANTS or parts[3] not in ("default", "strict"):
            ap.error(f"--cases item {item!r}: want VARIANT:BATCH:SIZE:default|strict, VARIANT one of {VARIANTS}")
        try:
            batch, size = int(parts[1]), int(parts[2])
        except ValueError:
            ap.error(f"--cases item {item!r}: BATCH and SIZE must be integers")
        cases.append((parts[0], batch, size, parts[3]))
    return cases


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variant", default="pcr", choices=VARIANTS)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--image-size", type=int, default=108, help="encoder input: 84 (crop) or 108 (translate)")
    ap.add_argument("--cases", default=None,
                    help="VARIANT:BATCH:SIZE:PRECISION,... : several rows in one process (replaces "
                         "--variant, --batch, --image-size and --precision); one JSON line each")
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    ap.add_argument("--precision", default="default", choices=("default", "strict"))
    ap.add_argument("--threads", type=int, default=None, help="CPU threads (torch.set_num_threads)")
    ap.add_argument("--action-dim", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-peak", action="store_true", help="skip the matmul peak probe (peak_fraction null)")
    ap.add_argument("--check", action="store_true",
                    help="also run 20 updates on one fixed batch: losses finite, critic loss decreasing")
    args = ap.parse_args()
    cases = (parse_cases(args.cases, ap) if args.cases
             else [(args.variant, args.batch, args.image_size, args.precision)])
    for _, batch, size, _ in cases:
        if size < 15 or batch < 1:
            ap.error("need an image size >= 15 and a batch >= 1")
    if args.iters < 1 or args.warmup < 0:
        ap.error("need --iters >= 1 and --warmup >= 0")
    if args.device == "cuda" and not torch.cuda.is_available():
        print("torch_reference: --device cuda but torch.cuda.is_available() is False", file=sys.stderr)
        sys.exit(2)
    device = torch.device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    # The probe is the same for every case (strict fp32), so it runs once.
    peak = None
    if not args.no_peak:
        peak = matmul_peak_gflops(device)
        print(f"matmul peak (fp32, strict): {peak:.1f} GFLOP/s", file=sys.stderr)
    for variant, batch_size, image_size, precision in cases:
        run_case(args, device, peak, variant, batch_size, image_size, precision)
        sys.stdout.flush()


def run_case(args, device, peak, variant, batch_size, image_size, precision):
    """One timed row: builds the agent and batch afresh, prints one JSON line."""
    if precision == "strict":
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
        torch.set_float32_matmul_precision("highest")
    else:
        # PyTorch's own defaults: TF32 for convolutions, not for matmuls.
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = True
        torch.set_float32_matmul_precision("highest")
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed + 1)

    agent = Agent(variant, image_size, args.action_dim, device)
    batch = random_batch(batch_size, image_size, args.action_dim, device, gen)
    print(f"torch {torch.__version__} device={device} threads={torch.get_num_threads()} "
          f"precision={precision} variant={variant} batch={batch_size} S={image_size}",
          file=sys.stderr)

    if args.check:
        check(agent, batch)

    for _ in range(args.warmup):
        agent.update(batch)
    sync(device)
    times, cpu_times = [], []
    for _ in range(args.iters):
        t, c = time.perf_counter(), time.process_time()
        agent.update(batch)
        sync(device)
        times.append(time.perf_counter() - t)
        cpu_times.append(time.process_time() - c)
    # CPU seconds this process used per update (all threads): on a busy machine, wall time well above
    # cpu_s / threads says the cores were shared with other work.
    print(f"per update: wall {[round(x, 3) for x in times]} s, process CPU {[round(x, 3) for x in cpu_times]} s "
          f"(threads {torch.get_num_threads()}; load average {os.getloadavg()[0]:.2f})", file=sys.stderr)
    median_ms = statistics.median(times) * 1e3
    min_ms = min(times) * 1e3
    gflop = update_gflop(variant, batch_size, image_size, args.action_dim)
    gflops = gflop / (median_ms / 1e3)
    peak_fraction = round(gflops / peak, 4) if peak else None
    if device.type == "cuda":
        adapter, backend = torch.cuda.get_device_name(device), "torch-cuda"
    else:
        adapter, backend = cpu_model(), "torch-cpu"
    print(json.dumps({
        "variant": variant, "backend": backend, "adapter": adapter, "batch": batch_size,
        "image_size": image_size, "median_ms": round(median_ms, 3), "min_ms": round(min_ms, 3),
        "gflop": round(gflop, 4), "gflops": round(gflops, 2), "peak_fraction": peak_fraction,
        "precision": precision,
    }))
    del agent, batch
    if device.type == "cuda":
        torch.cuda.empty_cache()


def check(agent, batch, steps=20):
    """Fixed batch, `steps` updates on a copy of the agent's state: every loss finite, critic loss
    falling (mean of the last 3 below the mean of the first 3). Exits 1 when not."""
    import copy
    saved = copy.deepcopy((agent.critic.state_dict(), agent.critic_target.state_dict(),
                           agent.actor.state_dict(), agent.log_alpha.detach().clone(),
                           agent.critic_opt.state_dict(), agent.actor_opt.state_dict(),
                           agent.alpha_opt.state_dict(),
                           agent.aux.state_dict() if agent.aux else None,
                           agent.aux_opt.state_dict() if agent.aux else None))
    critic = []
    ok = True
    for k in range(steps):
        losses = {n: float(v) for n, v in agent.update(batch).items()}
        critic.append(losses["critic"])
        finite = all(math.isfinite(v) for v in losses.values())
        ok &= finite
        print("check step %2d " % k + " ".join(f"{n}={v:.5g}" for n, v in losses.items()), file=sys.stderr)
    first, last = sum(critic[:3]) / 3, sum(critic[-3:]) / 3
    falling = last < first
    print(f"check: losses finite={ok}, critic loss {first:.5g} -> {last:.5g} "
          f"({'falling' if falling else 'NOT falling'})", file=sys.stderr)
    # restore the untouched state so the timing starts from the same place
    agent.critic.load_state_dict(saved[0])
    agent.critic_target.load_state_dict(saved[1])
    agent.actor.load_state_dict(saved[2])
    with torch.no_grad():
        agent.log_alpha.copy_(saved[3])
    agent.critic_opt.load_state_dict(saved[4])
    agent.actor_opt.load_state_dict(saved[5])
    agent.alpha_opt.load_state_dict(saved[6])
    if agent.aux:
        agent.aux.load_state_dict(saved[7])
        agent.aux_opt.load_state_dict(saved[8])
    if not (ok and falling):
        print("check FAILED", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
