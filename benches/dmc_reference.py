"""dm_control's own control-step rates, measured like `pcr-gpu bench env`: per task, physics only
(env.step under uniform random float32 actions, resets included) and with pixels
(env.step then physics.render(100, 100, camera_id=C) after every control step, C the task's
camera, as dmc2gym with frame_skip=1). One JSON line per task and mode: with --trials R, the median
rate of R trials (state and pixels in turn) and each trial's rate in "trial_rates".

Usage (in the venv of scripts/dmc-venv):
  MUJOCO_GL=egl .venv/bin/python benches/dmc_reference.py [--steps 5000] [--pixel-steps 200] [--trials 1] [--task T]
"""
import argparse
import json
import time

import numpy as np
from dm_control import suite

TASKS = ["cartpole-swingup", "reacher-easy", "cheetah-run", "walker-walk", "ball_in_cup-catch", "finger-spin",
         "cartpole-balance", "cartpole-balance_sparse", "cartpole-swingup_sparse", "reacher-hard",
         "finger-turn_easy", "finger-turn_hard", "walker-stand", "walker-run",
         "acrobot-swingup", "acrobot-swingup_sparse", "pendulum-swingup", "hopper-stand", "hopper-hop",
         "humanoid-stand", "humanoid-walk", "humanoid-run", "point_mass-easy", "quadruped-walk", "quadruped-run"]
# The camera each task renders (pcr-gpu tasks): 0, but 2 for quadruped as DrQ and DrQ-v2 render it.
CAMERA = {"quadruped-walk": 2, "quadruped-run": 2}


def rate(task, steps, pixels):
    domain, name = task.split("-")
    env = suite.load(domain, name, task_kwargs={"random": 0})
    nu = env.action_spec().shape[0]
    acts = np.random.RandomState(7).uniform(-1, 1, size=(1000, nu)).astype(np.float32)
    cam = CAMERA.get(task, 0)
    env.reset()
    if pixels:
        env.physics.render(height=100, width=100, camera_id=cam)  # the GL context, as at reset
    t = time.perf_counter()
    for k in range(steps):
        ts = env.step(acts[k % 1000])
        if pixels:
            env.physics.render(height=100, width=100, camera_id=cam)
        if ts.last():
            env.reset()
    s = time.perf_counter() - t
    return {"implementation": "dm_control", "task": task, "mode": "pixels" if pixels else "state", "repeat": 1,
            "control_steps": steps, "seconds": s, "control_steps_per_s": steps / s}


def median(trials):
    rates = [t["control_steps_per_s"] for t in trials]
    m = float(np.median(rates))
    return dict(trials[0], seconds=trials[0]["control_steps"] / m, control_steps_per_s=m,
                trials=len(rates), trial_rates=rates)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--pixel-steps", type=int, default=200)
    ap.add_argument("--trials", type=int, default=1)
    ap.add_argument("--task", choices=TASKS)
    a = ap.parse_args()
    if a.trials < 1:
        ap.error("--trials must be at least 1")
    for task in [a.task] if a.task else TASKS:
        state, pixels = [], []
        for _ in range(a.trials):
            state.append(rate(task, a.steps, False))
            pixels.append(rate(task, a.pixel_steps, True))
        print(json.dumps(median(state)), flush=True)
        print(json.dumps(median(pixels)), flush=True)


if __name__ == "__main__":
    main()
