"""Reference episodes from the real dm_control 1.0.50 (mujoco 3.17.0) for the Rust parity tests.

Usage: reference.py OUT_DIR. Writes, per task T (e.g. cheetah-run):
  T.mjb                  the compiled model before any reset (mj_saveModel bytes)
  T.resets.json          for each of RESET_SEEDS, N_RESETS consecutive resets: state, observation, edited model rows
  T.seed.episode.json    an EPISODE.json (pcr-gpu env-replay format) from a seed, 1000 actions
  T.init.episode.json    an EPISODE.json with "init": a state captured mid-episode from another seed
  T.wide.episode.json    300 actions in [-1.5, 1.5): dm_control applies them unclipped (MuJoCo clamps)
  T.*.expected.json      what dm_control returned for each episode: rewards, discounts, observations
and OUT_DIR/.complete last. Physics only: no rendering, so MUJOCO_GL is not needed.
"""
import json
import os
import sys

import mujoco
import numpy as np
from dm_control import suite

TASKS = ["cartpole-swingup", "reacher-easy", "cheetah-run", "walker-walk", "ball_in_cup-catch", "finger-spin"]
RESET_SEEDS, N_RESETS = [5, 0, 2**32 - 1], 6
EPISODE_SEED, EPISODE_STEPS = 0, 1000
INIT_SOURCE_SEED, INIT_AFTER, INIT_SEED, INIT_STEPS = 3, 57, 11, 300

# Model rows each task edits at reset: (field, object name); they travel with resets and "init".
EDITED = {
    "reacher-easy": [("geom_pos", "target"), ("geom_size", "target")],
    "finger-spin": [("dof_damping", "hinge"), ("site_rgba", "target"), ("site_rgba", "tip")],
}


def load(task, seed):
    domain, name = task.split("-")
    return suite.load(domain, name, task_kwargs={"random": seed})


def flat(obs):
    return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in obs.values()]).tolist()


def model_rows(env, task):
    named = env.physics.named.model
    return {f"{f}:{n}": np.asarray(getattr(named, f)[n], dtype=np.float64).ravel().tolist() for f, n in EDITED.get(task, [])}


def actions(nu, steps, seed, bound=1.0):
    # float32 like a gym Box(-1, 1) agent, replayed as f64.
    a = np.random.RandomState(seed).uniform(-bound, bound, size=(steps, nu))
    return a.astype(np.float32).astype(np.float64).tolist()


def run(env, acts, first_obs):
    out = {"rewards": [], "discounts": [], "observations": [first_obs]}
    for a in acts:
        ts = env.step(np.asarray(a))
        out["rewards"].append(ts.reward)
        out["discounts"].append(ts.discount)
        out["observations"].append(flat(ts.observation))
    return out


def dump(path, obj):
    with open(path, "w") as f:
        json.dump(obj, f)


def main(out):
    os.makedirs(out, exist_ok=True)
    for task in TASKS:
        env = load(task, RESET_SEEDS[0])
        m = env.physics.model.ptr
        buf = np.zeros(mujoco.mj_sizeModel(m), dtype=np.uint8)
        mujoco.mj_saveModel(m, None, buf)
        with open(os.path.join(out, f"{task}.mjb"), "wb") as f:
            f.write(buf.tobytes())

        by_seed = []
        for seed in RESET_SEEDS:
            env = load(task, seed)
            resets = []
            for _ in range(N_RESETS):
                ts = env.reset()
                d = env.physics.data
                resets.append({"qpos": d.qpos.tolist(), "qvel": d.qvel.tolist(), "act": d.act.tolist(),
                               "time": float(d.time), "obs": flat(ts.observation), "model": model_rows(env, task)})
            by_seed.append({"seed": seed, "resets": resets})
        dump(os.path.join(out, f"{task}.resets.json"), {"task": task, "seeds": by_seed})

        nu = env.action_spec().shape[0]
        env = load(task, EPISODE_SEED)
        acts = actions(nu, EPISODE_STEPS, 7)
        first = flat(env.reset().observation)
        dump(os.path.join(out, f"{task}.seed.episode.json"), {"task": task, "seed": EPISODE_SEED, "actions": acts})
        dump(os.path.join(out, f"{task}.seed.expected.json"), run(env, acts, first))

        env = load(task, EPISODE_SEED + 1)
        acts = actions(nu, 300, 10, bound=1.5)
        first = flat(env.reset().observation)
        dump(os.path.join(out, f"{task}.wide.episode.json"), {"task": task, "seed": EPISODE_SEED + 1, "actions": acts})
        dump(os.path.join(out, f"{task}.wide.expected.json"), run(env, acts, first))

        # A mid-episode state of another seed, injected into a fresh env reset with INIT_SEED.
        src = load(task, INIT_SOURCE_SEED)
        src.reset()
        for a in actions(nu, INIT_AFTER, 8):
            src.step(np.asarray(a))
        sd = src.physics.data
        init = {"qpos": sd.qpos.tolist(), "qvel": sd.qvel.tolist(), "act": sd.act.tolist(),
                "qacc_warmstart": sd.qacc_warmstart.tolist(), "time": float(sd.time), "model": model_rows(src, task)}
        env = load(task, INIT_SEED)
        env.reset()
        p = env.physics
        p.data.qpos[:] = init["qpos"]
        p.data.qvel[:] = init["qvel"]
        p.data.act[:] = init["act"]
        p.data.qacc_warmstart[:] = init["qacc_warmstart"]
        p.data.time = init["time"]
        for key, row in init["model"].items():
            f, n = key.split(":")
            getattr(p.named.model, f)[n] = row
        p.after_reset()  # mj_forward with actuation disabled
        first = flat(env.task.get_observation(p))
        acts = actions(nu, INIT_STEPS, 9)
        dump(os.path.join(out, f"{task}.init.episode.json"),
             {"task": task, "seed": INIT_SEED, "init": init, "actions": acts})
        dump(os.path.join(out, f"{task}.init.expected.json"), run(env, acts, first))
    open(os.path.join(out, ".complete"), "w").close()


if __name__ == "__main__":
    main(sys.argv[1])
