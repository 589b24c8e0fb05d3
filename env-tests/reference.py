"""Reference episodes from the real dm_control 1.0.50 (mujoco 3.17.0) for the Rust parity tests.

Usage: reference.py OUT_DIR. Writes, per task T (e.g. cheetah-run):
  T.mjb                  the compiled model before any reset (mj_saveModel bytes)
  T.resets.json          for each of RESET_SEEDS, N_RESETS consecutive resets: state, observation, edited model rows
  T.seed.episode.json    an EPISODE.json (pcr-gpu env-replay format) from a seed, 1000 actions
  T.init.episode.json    an EPISODE.json with "init": a state captured mid-episode from another seed
  T.wide.episode.json    300 actions in [-1.5, 1.5): dm_control applies them unclipped (MuJoCo clamps)
  T.goal.episode.json    for the sparse tasks (GOAL): an "init" at the goal, whose 300 small actions leave it,
                         so that the reward is checked on both sides of its bound
  T.*.expected.json      what dm_control returned for each episode: rewards, discounts, observations
and OUT_DIR/.complete last. Physics only: no rendering, so MUJOCO_GL is not needed.
"""
import json
import os
import sys

import mujoco
import numpy as np
from dm_control import suite

TASKS = ["cartpole-swingup", "reacher-easy", "cheetah-run", "walker-walk", "ball_in_cup-catch", "finger-spin",
         "cartpole-balance", "cartpole-balance_sparse", "cartpole-swingup_sparse", "reacher-hard",
         "finger-turn_easy", "finger-turn_hard", "walker-stand", "walker-run",
         "acrobot-swingup", "acrobot-swingup_sparse", "pendulum-swingup",
         "hopper-stand", "hopper-hop",
         "humanoid-stand", "humanoid-walk", "humanoid-run", "point_mass-easy",
         "quadruped-walk", "quadruped-run"]
RESET_SEEDS, N_RESETS = [5, 0, 2**32 - 1], 6
EPISODE_SEED, EPISODE_STEPS = 0, 1000
INIT_SOURCE_SEED, INIT_AFTER, INIT_SEED, INIT_STEPS = 3, 57, 11, 300

# Model rows each task edits at reset: (field, object name); they travel with resets and "init".
EDITED = {
    "reacher-easy": [("geom_pos", "target"), ("geom_size", "target")],
    "finger-spin": [("dof_damping", "hinge"), ("site_rgba", "target"), ("site_rgba", "tip")],
    "reacher-hard": [("geom_pos", "target"), ("geom_size", "target")],
    "finger-turn_easy": [("site_pos", "target"), ("site_size", "target")],
    "finger-turn_hard": [("site_pos", "target"), ("site_size", "target")],
}


# Sparse tasks whose random episodes never reach the goal: a state at it (qpos, qvel; None keeps the
# reset's), and whether the target moves onto the effector's position at that qpos.
GOAL = {
    "cartpole-swingup_sparse": ([0.0, 0.0], None, None),
    "acrobot-swingup_sparse": ([0.0, 0.0], None, None),
    "pendulum-swingup": ([0.0], None, None),
    "finger-spin": (None, {"hinge": -20.0}, None),
    "reacher-easy": ([0.0, 0.0], None, ("geom_pos", "target", "finger")),
    "reacher-hard": ([0.0, 0.0], None, ("geom_pos", "target", "finger")),
}
GOAL_SEED, GOAL_STEPS, GOAL_BOUND = 13, 300, 1.0


def goal_init(task):
    """A state at the goal of `task`, from a reset with GOAL_SEED, in the "init" format."""
    qpos, qvel, move = GOAL[task]
    env = load(task, GOAL_SEED)
    env.reset()
    p = env.physics
    if qpos is not None:
        p.data.qpos[:] = qpos
    for joint, v in (qvel or {}).items():
        p.named.data.qvel[joint] = v
    p.after_reset()
    if move is not None:
        field, target, effector = move
        rows = getattr(p.named.model, field)
        rows[target] = np.r_[p.named.data.geom_xpos[effector][:2], rows[target][2]]
        p.after_reset()
    d = p.data
    return {"qpos": d.qpos.tolist(), "qvel": d.qvel.tolist(), "act": d.act.tolist(),
            "qacc_warmstart": d.qacc_warmstart.tolist(), "time": float(d.time),
            "model": model_rows(env, task)}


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


def inject_and_run(task, seed, init, acts):
    """A fresh env reset with `seed`, `init` written over it (as env-replay does), then `acts`."""
    env = load(task, seed)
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
    return run(env, acts, first)


def blas_kind():
    """Whether numpy's short dot products fuse multiply and add here (src/env/blas.rs), and the
    OpenBLAS kernel set numpy runs, for the test's message."""
    e = 2.0 ** -30
    fused = float(np.dot([-1.0, 1.0 + e], [1.0, 1.0 + e])) == 2 * e + e * e
    core = "unknown"
    try:
        import ctypes, glob
        libs = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "*openblas*"))
        f = ctypes.CDLL(libs[0]).scipy_openblas_get_corename64_
        f.restype = ctypes.c_char_p
        core = f().decode()
    except (IndexError, OSError, AttributeError):
        pass
    return {"fused": fused, "openblas_core": core}


def main(out):
    os.makedirs(out, exist_ok=True)
    dump(os.path.join(out, "blas.json"), blas_kind())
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
        acts = actions(nu, INIT_STEPS, 9)
        dump(os.path.join(out, f"{task}.init.episode.json"),
             {"task": task, "seed": INIT_SEED, "init": init, "actions": acts})
        dump(os.path.join(out, f"{task}.init.expected.json"), inject_and_run(task, INIT_SEED, init, acts))

        if task in GOAL:
            init = goal_init(task)
            acts = actions(nu, GOAL_STEPS, 14, bound=GOAL_BOUND)
            dump(os.path.join(out, f"{task}.goal.episode.json"),
                 {"task": task, "seed": GOAL_SEED, "init": init, "actions": acts})
            dump(os.path.join(out, f"{task}.goal.expected.json"), inject_and_run(task, GOAL_SEED, init, acts))
    open(os.path.join(out, ".complete"), "w").close()


if __name__ == "__main__":
    main(sys.argv[1])
