#!/usr/bin/env python3
"""One update of each variant in PyTorch against pcr-gpu's (`scripts/torch-parity`).

Reads FILE (written by `pcr-gpu parity-export`): a small agent's parameters and optimiser state
before and after one update, the batch and the policy noise that update used, its losses, and the
run's configuration. Builds the agent in PyTorch from the "before" parameters, runs the complete
update on the same batch and noise as the algorithm's paper and code write it (critic, actor and
temperature, the auxiliary loss, the target EMA, in that algorithm's order), and compares every
loss and every parameter and Adam moment after it with pcr-gpu's.

Prints `VARIANT: max rel diff X over N tensors` (then ` (LABEL)` with --label; X: the largest, over the tensors, of
max |ours - torch| / max |torch|) and exits 1 when X is above --tol (default 1e-4), naming the
worst tensors. What the update computes is written here from the papers and their repositories
(RAD and CURL: MishaLaskin/rad, MishaLaskin/curl; DrQ: denisyarats/drq; PCR: the paper), not
from pcr-gpu's code; only the hyperparameter values come from the exported configuration.
"""
import argparse
import json
import math
import struct
import sys
import tomllib

import numpy as np
import torch
import torch.nn.functional as F

LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0

# Each algorithm's update settings on cartpole-swingup, from its paper and code (not from
# pcr-gpu's presets, which are what this checks): Adam rates and betas, EMA rates, the encoder's
# tanh, the policy's squash correction, the views, the auxiliary weights.
RAD = dict(lr=1e-3, encoder_lr=1e-3, alpha_lr=1e-4, alpha_beta1=0.5, beta1=0.9, eps=1e-8,
           critic_tau=0.01, encoder_tau=0.05, discount=0.99, encoder_tanh=False, squash="rad",
           obs_views=1, next_views=1)
SETTINGS = {
    # RAD's curl_sac.py defaults as RAD runs them (encoder EMA 0.05, critic EMA 0.01, the
    # temperature at 1e-4 with beta 0.5); PCR's Table B.1 and its lambdas of 1.
    "rad": RAD,
    "pcr": dict(RAD, lambda_pred=1.0, lambda_cons=1.0),
    "pcr-no-cons": dict(RAD, lambda_pred=1.0, lambda_cons=0.0),
    "pcr-contrastive": dict(RAD, lambda_pred=1.0, lambda_cons=1.0),
    # DrQ's config.yaml and drq.py: one rate of 1e-3 (the temperature's too, default betas), one
    # soft update of the whole critic at 0.01, tanh after the LayerNorm, SquashedNormal, K = M = 2.
    "drq": dict(RAD, alpha_lr=1e-3, alpha_beta1=0.9, encoder_tau=0.01, encoder_tanh=True,
                squash="exact", obs_views=2, next_views=2),
    # CURL's train.py defaults (RAD's SAC), its contrastive loss at weight 1.
    "curl": RAD,
}


def read_safetensors(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        base = 8 + n
        meta = header.pop("__metadata__", {})
        out = {}
        dtypes = {"F32": np.float32, "U32": np.uint32, "U64": np.uint64, "U8": np.uint8}
        for name, t in header.items():
            a, b = t["data_offsets"]
            f.seek(base + a)
            out[name] = np.frombuffer(f.read(b - a), dtype=dtypes[t["dtype"]]).copy()
    return out, meta


class Net:
    """One parameter set as named leaf tensors, from a flat vector and its table."""

    def __init__(self, flat, table):
        self.table = table
        self.p = {}
        for e in table:
            v = torch.tensor(flat[e["off"] : e["off"] + e["len"]]).reshape(e["shape"])
            self.p[e["name"]] = v.clone().requires_grad_(True)

    def __getitem__(self, k):
        return self.p[k]

    def params(self, prefix=""):
        return [v for k, v in self.p.items() if k.startswith(prefix)]

    def flat(self, what="value", opt=None):
        """The set as one flat vector in its table's order: values, or an optimiser's moments."""
        n = sum(e["len"] for e in self.table)
        out = np.zeros(n, dtype=np.float32)
        for e in self.table:
            t = self.p[e["name"]]
            if what == "value":
                v = t.detach()
            else:
                st = opt.state.get(t, {})
                v = st.get("exp_avg" if what == "m" else "exp_avg_sq", torch.zeros_like(t))
            out[e["off"] : e["off"] + e["len"]] = v.reshape(-1).numpy()
        return out


def encoder(net, x, cfg, convs=None, detach_convs=False):
    """RAD's / DrQ's pixel encoder: 4 convs (3x3, strides 2,1,1,1, ReLU), flatten, fc, LayerNorm,
    tanh if the config says so. `convs`: the set whose convs to use (the actor's are the
    critic's)."""
    c = convs if convs is not None else net
    h = x
    for i in range(4):
        h = F.relu(F.conv2d(h, c[f"enc.conv{i}.w"], c[f"enc.conv{i}.b"], stride=2 if i == 0 else 1))
    h = h.reshape(h.shape[0], -1)
    if detach_convs:
        h = h.detach()
    z = F.linear(h, net["enc.fc.w"], net["enc.fc.b"])
    z = F.layer_norm(z, (z.shape[1],), net["enc.ln.gain"], net["enc.ln.bias"], eps=1e-5)
    return torch.tanh(z) if cfg["encoder_tanh"] else z


def mlp(net, name, x, layers):
    for i in range(layers):
        x = F.linear(x, net[f"{name}.{i}.w"], net[f"{name}.{i}.b"])
        if i < layers - 1:
            x = F.relu(x)
    return x


def q_heads(net, z, a):
    za = torch.cat([z, a], dim=1)
    return mlp(net, "q1", za, 3), mlp(net, "q2", za, 3)


def policy(trunk_out, eps, squash):
    """The squashed Gaussian: RAD's log-std squash and log-probability, with RAD's
    log(relu(1 - a^2) + 1e-6) correction or (DrQ's TanhTransform) the exact one."""
    mu, raw = trunk_out.chunk(2, dim=-1)
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1)
    u = mu + eps * log_std.exp()
    a = torch.tanh(u)
    # Where 1 - tanh(u)^2 is within a few f32 ulps of 0 (|u| about 7 to 9.5), RAD's correction and
    # its gradient hang on the last ulp of tanh, which implementations round differently: a
    # comparison there measures rounding, not the update. The exported point keeps u clear of it.
    band = ((u.abs() > 6.5) & (u.abs() < 9.5)).any().item()
    if squash == "rad" and band:
        raise SystemExit(f"the exported point has u = {u[(u.abs() > 6.5) & (u.abs() < 9.5)].tolist()} "
                         "in RAD's ill-conditioned band; change parity.rs's generic point")
    logp = (-0.5 * eps.pow(2) - log_std).sum(-1) - 0.5 * math.log(2 * math.pi) * eps.shape[-1]
    if squash == "exact":
        log_det = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    else:
        log_det = torch.log(F.relu(1 - a.pow(2)) + 1e-6)
    return a, logp - log_det.sum(-1)


def actor_sample(actor, critic, obs, eps, cfg, detach_convs=False):
    z = encoder(actor, obs, cfg, convs=critic, detach_convs=detach_convs)
    return policy(mlp(actor, "trunk", z, 3), eps, cfg["squash"])


def cosine_distance(p, t):
    return (2 - 2 * (F.normalize(p, dim=1, eps=1e-12) * F.normalize(t, dim=1, eps=1e-12)).sum(1)).mean()


def infonce(q, w, k):
    """CURL's logits trick: q W k^T, the row maximum subtracted, cross-entropy on the diagonal."""
    logits = q @ (w @ k.T)
    logits = logits - logits.max(dim=1, keepdim=True)[0]
    return F.cross_entropy(logits, torch.arange(q.shape[0]))


def adam(params, lr, beta1, eps):
    return torch.optim.Adam(params, lr=lr, betas=(beta1, 0.999), eps=eps)


def run(path):
    t, meta = read_safetensors(path)
    info = json.loads(meta["parity"])
    run_cfg = tomllib.loads(info["config"])
    variant = info["variant"]
    cfg = dict(SETTINGS[variant], frame_stack=run_cfg["frame_stack"])
    views = info["views"]
    if (views["obs"], views["next"]) != (cfg["obs_views"], cfg["next_views"]):
        return variant, [(math.inf, f"views {views} (the algorithm draws {cfg['obs_views']} and "
                                    f"{cfg['next_views']})", 0.0, 0.0)]
    tables = info["tables"]
    n = int(len(t["batch.rew"]))
    act = torch.tensor(t["batch.act"]).reshape(n, -1)
    a_dim = act.shape[1]
    c_in = 3 * cfg["frame_stack"]
    obs_len = len(t["batch.obs.0"]) // n
    side = int(round(math.sqrt(obs_len / c_in)))

    def img(name):
        return torch.tensor(t[name]).reshape(n, c_in, side, side)

    obs = [img(f"batch.obs.{m}") for m in range(views["obs"])]
    nxt = [img(f"batch.next.{k}") for k in range(views["next"])]
    rew = torch.tensor(t["batch.rew"])
    eps_actor = torch.tensor(t["batch.eps.actor"]).reshape(n, a_dim)
    eps_next = [torch.tensor(t[f"batch.eps.next.{k}"]).reshape(n, a_dim) for k in range(views["next"])]

    nets = {name: Net(t[f"before.agent.{name}.params"], tables[name]) for name in tables}
    critic, target, actor, la = nets["critic"], nets["critic_target"], nets["actor"], nets["log_alpha"]
    aux = nets.get("aux")
    log_alpha = la["log_alpha"]
    gamma, beta1, eps = cfg["discount"], cfg["beta1"], cfg["eps"]
    critic_opt = adam(critic.params(), cfg["lr"], beta1, eps)
    actor_opt = adam(actor.params(), cfg["lr"], beta1, eps)
    alpha_opt = adam([log_alpha], cfg["alpha_lr"], cfg["alpha_beta1"], eps)
    stats = {}

    # Critic: the target averaged over the next views (DrQ's K; 1 elsewhere), the loss summed over
    # the observation views (DrQ's M), each view's two mean squared errors.
    alpha = log_alpha.detach().exp()
    with torch.no_grad():
        ys = []
        for k, o in enumerate(nxt):
            a2, logp2 = actor_sample(actor, critic, o, eps_next[k], cfg)
            t1, t2 = q_heads(target, encoder(target, o, cfg), a2)
            ys.append(rew + gamma * (torch.min(t1, t2).squeeze(1) - alpha * logp2))
        y = sum(ys) / len(ys)
    loss = 0.0
    for o in obs:
        q1, q2 = q_heads(critic, encoder(critic, o, cfg), act)
        loss = loss + F.mse_loss(q1.squeeze(1), y) + F.mse_loss(q2.squeeze(1), y)
    stats["critic_loss"] = loss.item()
    critic_opt.zero_grad()
    loss.backward()
    critic_opt.step()

    # Actor and temperature (agent step 0: due), on observation view 0, the convs detached; the
    # critic's encoder and heads carry the gradient to the action and take none.
    a, logp = actor_sample(actor, critic, obs[0], eps_actor, cfg, detach_convs=True)
    z = encoder(critic, obs[0], cfg).detach()
    q1, q2 = q_heads(critic, z, a)
    actor_loss = (alpha * logp - torch.min(q1, q2).squeeze(1)).mean()
    stats["actor_loss"] = actor_loss.item()
    stats["entropy"] = -logp.mean().item()
    stats["alpha"] = alpha.item()
    actor_opt.zero_grad()
    critic_opt.zero_grad()
    actor_loss.backward()
    actor_opt.step()
    alpha_loss = (log_alpha.exp() * (-logp.detach() + a_dim)).mean()
    alpha_opt.zero_grad()
    alpha_loss.backward()
    alpha_opt.step()
    critic_opt.zero_grad()

    def ema():
        with torch.no_grad():
            for name, p in critic.p.items():
                tau = cfg["encoder_tau"] if name.startswith("enc.") else cfg["critic_tau"]
                target[name].mul_(1 - tau).add_(tau * p)

    enc_params = critic.params("enc.")
    aux_opts = {}
    if variant.startswith("pcr"):
        # PCR (Eq. 5-7): before the EMA; targets from the target encoder on the centre views.
        aux_opt = adam(aux.params(), cfg["encoder_lr"], beta1, eps)
        enc_opt = adam(enc_params, cfg["encoder_lr"], beta1, eps)
        center = torch.tensor(t["batch.center"]).reshape(2 * n, c_in, side, side)
        with torch.no_grad():
            zbar = encoder(target, center, cfg)
            zbar_t, zbar_next = zbar[:n], zbar[n:]
            g = aux["dyn_ln.gain"].shape[0]
            zhat = F.layer_norm(mlp(aux, "dyn", torch.cat([zbar_t, act], 1), 2), (g,),
                                aux["dyn_ln.gain"], aux["dyn_ln.bias"], eps=1e-5)
        z = encoder(critic, obs[0], cfg)
        hz = F.layer_norm(mlp(aux, "dyn", torch.cat([z, act], 1), 2), (g,), aux["dyn_ln.gain"],
                          aux["dyn_ln.bias"], eps=1e-5)
        pred = cosine_distance(mlp(aux, "pred", hz, 2), zbar_next)
        stats["pred_loss"] = pred.item()
        total = cfg["lambda_pred"] * pred
        if variant == "pcr":
            cons = cosine_distance(mlp(aux, "cons", hz, 2), zhat)
        elif variant == "pcr-contrastive":
            cons = infonce(mlp(aux, "cons", hz, 2), aux["w"], zhat)
        if variant != "pcr-no-cons":
            stats["cons_loss"] = cons.item()
            total = total + cfg["lambda_cons"] * cons
        aux_opt.zero_grad()
        enc_opt.zero_grad()
        total.backward()
        aux_opt.step()
        enc_opt.step()
        aux_opts = {"aux": aux_opt, "enc": enc_opt}
        ema()
    elif variant == "curl":
        # CURL: after the EMA (curl_sac.py's update_cpc follows the soft update); keys from the
        # momentum encoder (the critic target's) on an independent crop. Its encoder_optimizer
        # holds the critic encoder, its cpc_optimizer the CURL module: W and the same encoder.
        ema()
        enc_opt = adam(enc_params, cfg["encoder_lr"], 0.9, eps)
        cpc_opt = adam(enc_params + aux.params(), cfg["encoder_lr"], 0.9, eps)
        positive = torch.tensor(t["batch.positive"]).reshape(n, c_in, side, side)
        with torch.no_grad():
            k = encoder(target, positive, cfg)
        loss = infonce(encoder(critic, obs[0], cfg), aux["w"], k)
        stats["curl_loss"] = loss.item()
        enc_opt.zero_grad()
        cpc_opt.zero_grad()
        loss.backward()
        enc_opt.step()
        cpc_opt.step()
        aux_opts = {"aux": cpc_opt, "enc": enc_opt}
    else:
        ema()

    # pcr-gpu's state after the update against this.
    got = {}
    for name in tables:
        got[f"agent.{name}.params"] = nets[name].flat()
    for name, opt in [("critic", critic_opt), ("actor", actor_opt), ("log_alpha", alpha_opt)]:
        got[f"agent.{name}.adam_m"] = nets[name].flat("m", opt)
        got[f"agent.{name}.adam_v"] = nets[name].flat("v", opt)
    if aux is not None:
        got["agent.aux.adam_m"] = aux.flat("m", aux_opts["aux"])
        got["agent.aux.adam_v"] = aux.flat("v", aux_opts["aux"])
        enc_rows = [e for e in tables["critic"] if e["name"].startswith("enc.")]
        lo = min(e["off"] for e in enc_rows)
        hi = max(e["off"] + e["len"] for e in enc_rows)
        got["agent.aux.enc_m"] = critic.flat("m", aux_opts["enc"])[lo:hi]
        got["agent.aux.enc_v"] = critic.flat("v", aux_opts["enc"])[lo:hi]
    rows = []

    def compare(label, ours, want):
        scale = float(np.abs(want).max()) if want.size else 0.0
        diff = float(np.abs(ours - want).max()) if want.size else 0.0
        rows.append((diff / scale if scale > 0 else diff, label, diff, scale))

    for name, want in got.items():
        ours = t[f"after.{name}"]
        if name.startswith("agent.aux.enc_"):
            # The aux step's encoder moments: one range of the critic's set, compared whole.
            compare(name, ours, want)
            continue
        for e in tables[name.split(".")[1]]:
            part = slice(e["off"], e["off"] + e["len"])
            compare(f"{name}[{e['name']}]", ours[part], want[part])
    ours_stats = info["stats"]
    flat_stats = {k: ours_stats[k] for k in ("critic_loss", "actor_loss", "alpha", "entropy")}
    flat_stats.update(ours_stats["terms"])
    for k, v in stats.items():
        rows.append((abs(flat_stats[k] - v) / max(abs(v), 1e-12), f"loss {k}", abs(flat_stats[k] - v), abs(v)))
    return variant, rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--show", type=int, default=3, help="worst tensors shown per variant")
    ap.add_argument("--label", default="", help="appended to each line, e.g. the backend")
    args = ap.parse_args()
    torch.set_num_threads(1)
    bad = False
    for path in args.files:
        variant, rows = run(path)
        rows.sort(reverse=True)
        worst = rows[0][0]
        label = f" ({args.label})" if args.label else ""
        print(f"{variant}: max rel diff {worst:.2e} over {len(rows)} tensors{label}")
        if worst > args.tol:
            bad = True
            for r, label, diff, scale in rows[: args.show]:
                print(f"  {label}: rel {r:.2e} (max abs diff {diff:.3e}, scale {scale:.3e})")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
