"""Reference pixels from the real dm_control 1.0.50 (mujoco 3.17.0) rendering on EGL, for the Rust
pixel parity tests. Run with MUJOCO_GL=egl (env-tests/main.rs sets it).

Usage: pixels_reference.py OUT_DIR. Writes, per task T (e.g. cheetah-run):
  T.pixels.episode.json   an EPISODE.json (pcr-gpu env-replay format) with "frames_at"
  T.frame-K.rgb           physics.render(100, 100, camera_id=0) after K actions: 100*100*3 bytes, HWC, row 0 on top
  T.camC-frame-K.rgb      the same of camera C, for each other camera of CAMERAS (quadruped's 2)
  T.frame84-K.rgb         physics.render(84, 84, camera_id=0) after K actions (K in FRAMES_AT)
  T.pixels.json           {"K": {"cam_xpos", "cam_xmat", "geom_xpos"}} at each render, and "cameras" rendered
  T.init.episode.json     an EPISODE.json with "init" (a state of another seed, edited model rows) and "frames_at"
  T.init-frame-K.rgb      the frames after K actions from that injected state (T.camC-init-frame-K.rgb of camera C)
  T.init.pixels.json      the kinematics at those renders
  T.wrapper.json          dmc2gym semantics (action conversion onto the spec's bounds, action repeat, summed
                          rewards, done) for float32 actions in [-1, 1]
  T.wrapper-J.rgb         the frame of the task's camera (CAMERA) rendered after agent step J (J = 0: the reset)
and OUT_DIR/.complete last.
"""
import json
import os
import sys

import numpy as np
from dm_control import suite

TASKS = ["cartpole-swingup", "reacher-easy", "cheetah-run", "walker-walk", "ball_in_cup-catch", "finger-spin",
         "cartpole-balance", "cartpole-balance_sparse", "cartpole-swingup_sparse", "reacher-hard",
         "finger-turn_easy", "finger-turn_hard", "walker-stand", "walker-run",
         "acrobot-swingup", "acrobot-swingup_sparse", "pendulum-swingup",
         "hopper-stand", "hopper-hop",
         "humanoid-stand", "humanoid-walk", "humanoid-run", "point_mass-easy",
         "quadruped-walk", "quadruped-run"]
SEED, STEPS, FRAMES_AT = 3, 60, [0, 1, 20, 60]
# RAD's action repeats for the paper's six; 2 (DrQ-v2's) for the others.
REPEAT = {"cartpole-swingup": 8, "reacher-easy": 4, "cheetah-run": 4, "walker-walk": 2,
          "ball_in_cup-catch": 4, "finger-spin": 2}
WRAPPER_SEED, WRAPPER_STEPS = 4, 10
SIZE = 100
# The camera each task's pixels come from (DrQ's and Dreamer's choice: 2 for quadruped, else 0), and the
# cameras whose frames are checked: 0 for every task, and the task's own.
CAMERA = {"quadruped-walk": 2, "quadruped-run": 2}
INIT_SOURCE_SEED, INIT_AFTER, INIT_SEED, INIT_STEPS, INIT_FRAMES_AT = 5, 30, 6, 10, [0, 10]
# Model rows each task edits at reset (as in reference.py); they travel with "init".
EDITED = {
    "reacher-easy": [("geom_pos", "target"), ("geom_size", "target")],
    "finger-spin": [("dof_damping", "hinge"), ("site_rgba", "target"), ("site_rgba", "tip")],
    "reacher-hard": [("geom_pos", "target"), ("geom_size", "target")],
    "finger-turn_easy": [("site_pos", "target"), ("site_size", "target")],
    "finger-turn_hard": [("site_pos", "target"), ("site_size", "target")],
}


def load(task, seed):
    domain, name = task.split("-")
    return suite.load(domain, name, task_kwargs={"random": seed})


def cameras(task):
    return sorted({0, CAMERA.get(task, 0)})


def render(env, size=SIZE, camera=0):
    return np.ascontiguousarray(env.physics.render(height=size, width=size, camera_id=camera), dtype=np.uint8)


def prefix(camera):
    return "" if camera == 0 else f"cam{camera}-"


def kinematics(env):
    d = env.physics.data
    return {"cam_xpos": d.cam_xpos.ravel().tolist(), "cam_xmat": d.cam_xmat.ravel().tolist(),
            "geom_xpos": d.geom_xpos.ravel().tolist()}


def main(out):
    os.makedirs(out, exist_ok=True)
    for task in TASKS:
        env = load(task, SEED)
        nu = env.action_spec().shape[0]
        acts = np.random.RandomState(12).uniform(-1, 1, size=(STEPS, nu)).astype(np.float32).astype(np.float64)
        env.reset()
        kin = {}
        for k in range(STEPS + 1):
            if k > 0:
                env.step(acts[k - 1])
            if k in FRAMES_AT:
                for c in cameras(task):
                    with open(os.path.join(out, f"{task}.{prefix(c)}frame-{k}.rgb"), "wb") as f:
                        f.write(render(env, camera=c).tobytes())
                with open(os.path.join(out, f"{task}.frame84-{k}.rgb"), "wb") as f:
                    f.write(render(env, 84).tobytes())
                kin[str(k)] = kinematics(env)
        with open(os.path.join(out, f"{task}.pixels.episode.json"), "w") as f:
            json.dump({"task": task, "seed": SEED, "actions": acts.tolist(), "frames_at": FRAMES_AT}, f)
        kin["cameras"] = cameras(task)
        with open(os.path.join(out, f"{task}.pixels.json"), "w") as f:
            json.dump(kin, f)

        # A state of another seed injected after a reset (env-replay's "init"), then rendered.
        src = load(task, INIT_SOURCE_SEED)
        src.reset()
        for a in np.random.RandomState(14).uniform(-1, 1, size=(INIT_AFTER, nu)).astype(np.float32):
            src.step(a.astype(np.float64))
        sd = src.physics.data
        named = src.physics.named.model
        init = {"qpos": sd.qpos.tolist(), "qvel": sd.qvel.tolist(), "act": sd.act.tolist(),
                "qacc_warmstart": sd.qacc_warmstart.tolist(), "time": float(sd.time),
                "model": {f"{f}:{n}": np.asarray(getattr(named, f)[n], dtype=np.float64).ravel().tolist()
                          for f, n in EDITED.get(task, [])}}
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
        acts = np.random.RandomState(15).uniform(-1, 1, size=(INIT_STEPS, nu)).astype(np.float32).astype(np.float64)
        kin = {}
        for k in range(INIT_STEPS + 1):
            if k > 0:
                env.step(acts[k - 1])
            if k in INIT_FRAMES_AT:
                for c in cameras(task):
                    with open(os.path.join(out, f"{task}.{prefix(c)}init-frame-{k}.rgb"), "wb") as f:
                        f.write(render(env, camera=c).tobytes())
                kin[str(k)] = kinematics(env)
        kin["cameras"] = cameras(task)
        with open(os.path.join(out, f"{task}.init.episode.json"), "w") as f:
            json.dump({"task": task, "seed": INIT_SEED, "init": init, "actions": acts.tolist(),
                       "frames_at": INIT_FRAMES_AT}, f)
        with open(os.path.join(out, f"{task}.init.pixels.json"), "w") as f:
            json.dump(kin, f)

        # dmc2gym's step: convert, repeat, sum, render once after the last repeat.
        env = load(task, WRAPPER_SEED)
        k = REPEAT.get(task, 2)
        agent = np.random.RandomState(13).uniform(-1, 1, size=(WRAPPER_STEPS, nu)).astype(np.float32)
        env.reset()
        camera = CAMERA.get(task, 0)
        frames = [render(env, camera=camera)]
        rewards, dones = [], []
        # dmc2gym's Box spaces hold float32 bounds: the agent's [-1, 1] and the spec's.
        lo = env.action_spec().minimum.astype(np.float32)
        hi = env.action_spec().maximum.astype(np.float32)
        one = np.ones(nu, dtype=np.float32)
        for a in agent:
            a64 = a.astype(np.float64)
            ctrl = (((a64 - (-one)) / (one - (-one))) * (hi - lo) + lo).astype(np.float32)
            reward = 0.0
            for _ in range(k):
                ts = env.step(ctrl)
                reward += ts.reward or 0
                if ts.last():
                    break
            rewards.append(reward)
            dones.append(bool(ts.last()))
            frames.append(render(env, camera=camera))
        for j, fr in enumerate(frames):
            with open(os.path.join(out, f"{task}.wrapper-{j}.rgb"), "wb") as f:
                f.write(fr.tobytes())
        with open(os.path.join(out, f"{task}.wrapper.json"), "w") as f:
            json.dump({"task": task, "seed": WRAPPER_SEED, "repeat": k, "camera": camera, "actions": agent.astype(np.float64).tolist(),
                       "rewards": rewards, "dones": dones}, f)
    open(os.path.join(out, ".complete"), "w").close()


if __name__ == "__main__":
    main(sys.argv[1])
