"""An independent RAD-SAC (or PCR) training run from pixels in PyTorch, on dm_control itself, to compare
learning curves with `pcr-gpu train` at the same settings.

The environment is wrapped as dmc2gym does for RAD/CURL: camera 0 rendered at 100 x 100 (uint8, channels
first) after the last repeat of each action, `--action-repeat` physics-control steps per agent step with
rewards summed, 3 frames stacked (the first frame repeated at reset), an episode of 1000 control steps.
The agent is benches/torch_reference.py's (the networks and the update of RAD: random crop 100 -> 84
drawn independently for obs and next obs, centre crop when acting; actor and target updates every 2nd
agent step; 1000 random warm-up agent steps; one update per agent step after them). The replay keeps
obs and next obs as uint8 arrays sized to the run.

Writes OUT/config.toml (variant `torch-rad` or `torch-pcr`, so `pcr-gpu report` draws it beside
pcr-gpu's runs) and OUT/metrics.jsonl with the same lines as pcr-gpu (`{"kind":"train","env_step","episode_return"}`,
`{"kind":"eval","env_step","mean_return","returns"}`, `{"kind":"update",...}`), and each evaluation
line also carries `q_start` (min(Q1, Q2) of the first state and deterministic action, per episode) and
`disc_return` (the discounted return that episode obtained, discount 0.99 per agent step), so critics
can be compared with what they predict. `--save-views N` writes OUT/views.png: N augmented observations and
next observations of the first update, laid out as `pcr-gpu eval --views` lays out its own.

OUT/checkpoint.pt (every --checkpoint-every env steps, at an episode end, written atomically)
holds the agent, its optimisers, the replay, every random generator and the counters; `--resume`
continues OUT from it to --env-steps with the same metrics as an uninterrupted run (checked: a
run of 12k env steps equals 8k then a resume to 12k, every line but steps_per_s).

Usage (venv: scripts/torch-venv, then .venv-torch/bin/pip install dm_control==1.0.50 mujoco==3.17.0):
  MUJOCO_GL=egl .venv-torch/bin/python benches/rad_reference.py --task cartpole-swingup --batch 32 \
      --env-steps 100000 --out /tmp/ref-rad-b32 [--variant rad|pcr] [--seed 1] [--threads 2] [--image-size 100]
"""
import argparse
import collections
import json
import os
import sys
import time

import numpy as np
import torch
# Loaded before MuJoCo's EGL context exists: triton (pulled in lazily by the first optimiser step)
# segfaults on import once Mesa's EGL has loaded its own LLVM.
import torch._dynamo  # noqa: F401, E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch_reference as ref  # noqa: E402

TASKS = {
    "cartpole-swingup": ("cartpole", "swingup", 8),
    "reacher-easy": ("reacher", "easy", 4),
    "cheetah-run": ("cheetah", "run", 4),
    "walker-walk": ("walker", "walk", 2),
    "ball_in_cup-catch": ("ball_in_cup", "catch", 4),
    "finger-spin": ("finger", "spin", 2),
}
# The rendered side and the crop the encoder sees (RAD: 100 -> 84); --image-size sets SIDE, CROP = SIDE - 16.
SIDE, CROP, STACK = 100, 84, 3


class PixelEnv:
    def __init__(self, task, seed, action_repeat):
        from dm_control import suite
        domain, name, _ = TASKS[task]
        self.env = suite.load(domain, name, task_kwargs={"random": seed})
        self.repeat = action_repeat
        self.frames = collections.deque(maxlen=STACK)
        spec = self.env.action_spec()
        self.action_dim = spec.shape[0]

    def render(self):
        return self.env.physics.render(SIDE, SIDE, camera_id=0).transpose(2, 0, 1).copy()

    def obs(self):
        return np.concatenate(list(self.frames), axis=0)

    def reset(self):
        self.env.reset()
        f = self.render()
        for _ in range(STACK):
            self.frames.append(f)
        return self.obs()

    def step(self, action):
        reward, done = 0.0, False
        for _ in range(self.repeat):
            ts = self.env.step(action)
            reward += ts.reward or 0.0
            if ts.last():
                done = True
                break
        self.frames.append(self.render())
        return self.obs(), reward, done


class Replay:
    def __init__(self, capacity, action_dim):
        self.obs = np.empty((capacity, 3 * STACK, SIDE, SIDE), np.uint8)
        self.next = np.empty_like(self.obs)
        self.act = np.empty((capacity, action_dim), np.float32)
        self.rew = np.empty((capacity, 1), np.float32)
        self.cap, self.n, self.i = capacity, 0, 0

    def add(self, o, a, r, o2):
        self.obs[self.i], self.act[self.i], self.rew[self.i], self.next[self.i] = o, a, r, o2
        self.i = (self.i + 1) % self.cap
        self.n = min(self.n + 1, self.cap)

    def sample(self, batch, rng):
        k = rng.integers(0, self.n, size=batch)
        return self.obs[k], self.act[k], self.rew[k], self.next[k]


def random_crop(x, rng):
    """Each sample its own CROP x CROP window, offsets uniform in 0..SIDE - CROP (RAD's random_crop)."""
    n = x.shape[0]
    r = rng.integers(0, SIDE - CROP + 1, size=n)
    c = rng.integers(0, SIDE - CROP + 1, size=n)
    return np.stack([x[i, :, r[i]:r[i] + CROP, c[i]:c[i] + CROP] for i in range(n)])


def write_views_png(path, obs, nxt):
    """One PNG as `pcr-gpu eval --views` writes it: a row per sample, the stacked frames of the
    augmented observation and then of the next observation (uint8, n x 9 x H x W each)."""
    import struct
    import zlib
    n, c, h, w = obs.shape
    tiles = np.concatenate([x[:, 3 * f:3 * f + 3] for x in (obs, nxt) for f in range(c // 3)], axis=3)
    img = tiles.transpose(0, 2, 3, 1).reshape(n * h, tiles.shape[3], 3)
    raw = b"".join(b"\0" + row.tobytes() for row in img)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", img.shape[1], img.shape[0], 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(png)


def center(x):
    o = (SIDE - CROP) // 2
    return x[..., o:o + CROP, o:o + CROP]


def mean_action(agent, obs_u8):
    """tanh(mu): the deterministic action, and min(Q1, Q2) of it."""
    actor = agent.actor
    with torch.no_grad():
        mu, _ = actor.trunk(actor.head(actor._convs[0](obs_u8))).chunk(2, dim=-1)
        a = torch.tanh(mu)
        q1, q2 = agent.critic.qs(agent.critic.encode(obs_u8), a)
    return a, torch.min(q1, q2)


def evaluate(agent, env, episodes, device, discount):
    returns, qs, disc = [], [], []
    for _ in range(episodes):
        o, done, total, g, t = env.reset(), False, 0.0, 0.0, 0
        first = True
        while not done:
            x = torch.from_numpy(center(o)[None].copy()).to(device)
            a, q = mean_action(agent, x)
            if first:
                qs.append(float(q))
                first = False
            o, r, done = env.step(a[0].cpu().numpy())
            total += r
            g += discount ** t * r
            t += 1
        returns.append(total)
        disc.append(g)
    return returns, qs, disc


def agent_state(agent):
    st = {k: getattr(agent, k).state_dict() for k in ("critic", "critic_target", "actor",
                                                       "critic_opt", "actor_opt", "alpha_opt")}
    st["log_alpha"] = agent.log_alpha.detach().clone()
    if agent.aux is not None:
        st["aux"], st["aux_opt"] = agent.aux.state_dict(), agent.aux_opt.state_dict()
    return st


def load_agent(agent, st):
    for k in ("critic", "critic_target", "actor", "critic_opt", "actor_opt", "alpha_opt"):
        getattr(agent, k).load_state_dict(st[k])
    with torch.no_grad():
        agent.log_alpha.copy_(st["log_alpha"])
    if agent.aux is not None:
        agent.aux.load_state_dict(st["aux"])
        agent.aux_opt.load_state_dict(st["aux_opt"])


def write_run_config(args, repeat):
    keys = {"task": args.task, "variant": f"torch-{args.variant}", "seed": args.seed, "obs": "pixels",
            "backend": "torch-cpu", "env_steps": args.env_steps, "batch_size": args.batch,
            "image_size": args.image_size, "augmentation": "crop", "action_repeat": repeat,
            "init_steps": args.init_steps, "eval_every": args.eval_every,
            "eval_episodes": args.eval_episodes}
    with open(os.path.join(args.out, "config.toml"), "w") as f:
        f.write("# benches/rad_reference.py run (read by pcr-gpu report)\n")
        for k, v in keys.items():
            f.write(f"{k} = {json.dumps(v)}\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="cartpole-swingup", choices=sorted(TASKS))
    ap.add_argument("--variant", default="rad", choices=("rad", "pcr"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--env-steps", type=int, default=100_000)
    ap.add_argument("--init-steps", type=int, default=1000, help="random warm-up, agent steps")
    ap.add_argument("--eval-every", type=int, default=10_000, help="env steps")
    ap.add_argument("--eval-episodes", type=int, default=5)
    ap.add_argument("--log-every", type=int, default=100, help="updates")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--save-views", type=int, default=0)
    ap.add_argument("--image-size", type=int, default=100,
                    help="rendered side (pcr-gpu's image_size); the crop the encoder sees is 16 smaller")
    ap.add_argument("--checkpoint-every", type=int, default=10_000,
                    help="env steps; OUT/checkpoint.pt at the first episode end on or after each multiple")
    ap.add_argument("--resume", action="store_true",
                    help="continue OUT from its checkpoint.pt to --env-steps (the other flags must match)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    global SIDE, CROP
    SIDE, CROP = args.image_size, args.image_size - 16
    ck_path = os.path.join(args.out, "checkpoint.pt")
    if args.resume and not os.path.exists(ck_path):
        ap.error(f"{args.out} has no checkpoint.pt to resume from")
    if not args.resume and os.path.exists(os.path.join(args.out, "metrics.jsonl")):
        ap.error(f"{args.out} already holds a run; choose another --out (or --resume it)")
    os.makedirs(args.out, exist_ok=True)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    device = torch.device("cpu")
    repeat = TASKS[args.task][2]
    env = PixelEnv(args.task, args.seed, repeat)
    eval_env = PixelEnv(args.task, args.seed + 10_000, repeat)
    agent = ref.Agent(args.variant, CROP, env.action_dim, device)
    agent_steps = -(-args.env_steps // repeat)
    replay = Replay(agent_steps, env.action_dim)
    t0, step, env_step, updates, next_eval = time.time(), 0, 0, 0, args.eval_every
    next_ck = args.checkpoint_every
    metrics_path = os.path.join(args.out, "metrics.jsonl")
    if args.resume:
        ck = torch.load(ck_path, weights_only=False)
        load_agent(agent, ck["agent"])
        n = ck["replay_n"]
        for k in ("obs", "next", "act", "rew"):
            getattr(replay, k)[:n] = ck["replay"][k]
        replay.n, replay.i = n, n % replay.cap
        rng.bit_generator.state = ck["rng"]
        torch.set_rng_state(ck["torch_rng"])
        env.env.task.random.set_state(ck["env_random"])
        eval_env.env.task.random.set_state(ck["eval_random"])
        step, env_step, updates, next_eval, next_ck = ck["counters"]
        # The log as the checkpoint saw it: lines written after it are dropped.
        with open(metrics_path) as f:
            lines = f.readlines()[:ck["metrics_lines"]]
        with open(metrics_path, "w") as f:
            f.writelines(lines)
    log = open(metrics_path, "a")
    log_lines = sum(1 for _ in open(metrics_path))

    def write(d):
        nonlocal log_lines
        log.write(json.dumps(d) + "\n")
        log.flush()
        log_lines += 1

    def save_checkpoint():
        n = replay.n
        ck = {"agent": agent_state(agent), "replay_n": n,
              "replay": {k: getattr(replay, k)[:n].copy() for k in ("obs", "next", "act", "rew")},
              "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
              "env_random": env.env.task.random.get_state(),
              "eval_random": eval_env.env.task.random.get_state(),
              "counters": (step, env_step, updates, next_eval, next_ck), "metrics_lines": log_lines}
        torch.save(ck, ck_path + ".tmp")
        os.replace(ck_path + ".tmp", ck_path)

    json.dump(vars(args) | {"action_repeat": repeat, "torch": torch.__version__},
              open(os.path.join(args.out, "reference-config.json"), "w"), indent=1)
    # A config.toml as `pcr-gpu report` reads one, so the reference draws as its own variant.
    write_run_config(args, repeat)
    # An episode starts at the top of the loop, so a checkpoint (taken at an episode end) holds
    # no environment state beyond the task's random generator.
    o, ep_ret, interval = None, 0.0, (time.time(), step)
    while env_step < args.env_steps:
        if o is None:
            o = env.reset()
        if step < args.init_steps:
            a = rng.uniform(-1, 1, env.action_dim).astype(np.float32)
        else:
            with torch.no_grad():
                a, _ = agent.actor(torch.from_numpy(center(o)[None].copy()).to(device))
            a = a[0].cpu().numpy()
            obs, act, rew, nxt = replay.sample(args.batch, rng)
            obs_a, nxt_a = random_crop(obs, rng), random_crop(nxt, rng)
            if updates == 0 and args.save_views:
                n = min(args.save_views, args.batch)
                write_views_png(os.path.join(args.out, "views.png"), obs_a[:n], nxt_a[:n])
            t = lambda x: torch.from_numpy(x).to(device)  # noqa: E731
            batch = (t(obs_a), t(act), t(rew), t(nxt_a), t(center(obs).copy()), t(center(nxt).copy()))
            losses = agent.update(batch, actor=step % 2 == 0, target=step % 2 == 0)
            updates += 1
            if updates % args.log_every == 0:
                now = time.time()
                line = {"kind": "update", "env_step": env_step + repeat,
                        "critic_loss": float(losses["critic"]),
                        "steps_per_s": (step - interval[1]) / max(now - interval[0], 1e-9)}
                if "actor" in losses:
                    line["actor_loss"] = float(losses["actor"])
                line["alpha"] = float(agent.log_alpha.exp())
                for k in ("pred", "cons"):
                    if k in losses:
                        line[f"{k}_loss"] = float(losses[k])
                write(line)
                interval = (now, step)
        o2, r, done = env.step(a)
        replay.add(o, a, r, o2)
        ep_ret += r
        o = o2
        step += 1
        env_step += repeat
        if done:
            write({"kind": "train", "env_step": env_step, "episode_return": ep_ret})
            print(f"env step {env_step}: episode return {ep_ret:.1f} ({time.time() - t0:.0f} s)", file=sys.stderr)
            o, ep_ret = None, 0.0
        if env_step >= next_eval or env_step >= args.env_steps:
            rets, qs, disc = evaluate(agent, eval_env, args.eval_episodes, device, ref.GAMMA)
            write({"kind": "eval", "env_step": env_step, "mean_return": float(np.mean(rets)), "returns": rets,
                   "q_start": qs, "disc_return": disc})
            print(f"env step {env_step}: evaluation {np.mean(rets):.1f}", file=sys.stderr)
            next_eval += args.eval_every
        if o is None and (env_step >= next_ck or env_step >= args.env_steps):
            while next_ck <= env_step:
                next_ck += args.checkpoint_every
            save_checkpoint()
    print(json.dumps({"run": args.out, "env_steps": env_step, "wall_s": time.time() - t0}))


if __name__ == "__main__":
    main()
