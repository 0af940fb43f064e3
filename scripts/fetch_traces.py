#!/usr/bin/env python3
"""Records gymnasium-robotics' Fetch scenes (MuJoCo) under seeded action sequences: the
reference a Fetch simulator of ours is validated against (issue 27, item 4).

    python3 scripts/fetch_traces.py OUT.csv [--episodes N] [--seed-base S] [--outcomes-only]
                                            [--sources random,push,knock,pick]

Needs gymnasium-robotics 1.4.2 and a MuJoCo it runs on (3.3.x; its Fetch set-up asserts on
MuJoCo 4's joint types):

    python3 -m venv /tmp/gr && /tmp/gr/bin/pip install "mujoco<3.4" gymnasium-robotics==1.4.2

Per task (FetchPush-v4, FetchPickAndPlace-v4) it runs N episodes of each action source
(`--sources`, by default the first four below), each episode reset with seed S + k and its
action noise seeded the same way:
- `random`: smooth random actions (a first-order filter of uniform draws), gripper included:
  free motion of the end effector and whatever contacts it happens to make;
- `push`: a scripted pusher, noise added: up clear of the block's top, over to a point behind
  the block on the line from the goal, down to the block's height, then through the block
  toward the goal (up and round again when the block slides off the line): the block is pushed,
  and MuJoCo's response is what a plant's pushing must match;
- `knock`: the first version of that pusher, which rises and moves over at once, so that from a
  start at the block's height its fingers sweep through the block at full speed (1.25 m/s) and
  tip it over in most episodes: impacts, kept to measure how far a plant follows them;
- `pick`: a scripted picker, noise added: open, above the block, down, close, lift, carry to
  the goal. MuJoCo's grasp and lift success on these is what ours must match.
- `press` (only when named): what the learned policies do and no script above does: the grip
  goes down until its fingertips are on the table, then wanders over it with smooth random
  Δxy, pressing down a little all the while (a z action of −0.07 ± 0.05, the learners' median;
  fetch-sim/PERF.md), the gripper command smooth and random; it crosses the table's edges and
  meets the block when it happens to.

One row per step t = 0..50 of each episode: the state after t actions (t = 0 is the reset
state) and the action taken next (empty on the last row). Columns:
task,source,episode,seed,t, a0..a3, mocap_x,y,z (the mocap target the weld pulls toward, after
the action of t), grip_x,y,z (the grip site), finger_l, finger_r (finger slide joints, m),
block_x,y,z, block_qw,qx,qy,qz, goal_x,y,z, touch_l, touch_r (the finger is in contact with
the block), block_table (the block touches the table), success (gymnasium's is_success).
A JSON beside the CSV holds MuJoCo's speed on this machine (env steps per second, one core)
and the versions.
"""
import argparse
import csv
import json
import pathlib
import platform
import time

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np

TASKS = {"push": "FetchPush-v4", "pick-place": "FetchPickAndPlace-v4"}
# The shipped sets' sources, in their order; `press` is recorded only when asked for, so that
# the shipped sets regenerate byte for byte.
SOURCES = ("random", "push", "knock", "pick")
ALL_SOURCES = SOURCES + ("press",)


def toward(grip, target, gain=10.0, top=1.0):
    """The Δxyz action that moves the grip toward `target` (0.05 m per unit action), at most
    `top` per axis."""
    return np.clip(gain * (np.asarray(target) - grip), -top, top)


class Pusher:
    """Up clear of the block, over to a point behind it on the line from the goal, down, then
    through it toward the goal, going up and round again whenever the block has slid off that
    line. With `rise_first=False` it is the `knock` source: up and over at once."""

    # Grip heights above the block's centre: where it travels (the fingertips, 18.5 mm below
    # the grip site, then pass 16 mm over the block's top) and from which it may move over.
    TRAVEL, CLEAR = 0.06, 0.05

    def __init__(self, rise_first=True):
        self.phase = 0 if rise_first else 1
        self.rise_first = rise_first

    def __call__(self, grip, block, goal):
        d = goal[:2] - block[:2]
        d = d / max(np.linalg.norm(d), 1e-6)
        rel = grip[:2] - block[:2]
        along = rel @ d
        lateral = np.linalg.norm(rel - along * d)
        behind = np.array([*(block[:2] - 0.06 * d), block[2]])
        if self.phase == 3 and (lateral > 0.02 or along > -0.015):
            self.phase = 0 if self.rise_first else 1
        if self.phase == 0:
            a = toward(grip, [*grip[:2], block[2] + self.TRAVEL])
            if grip[2] > block[2] + self.CLEAR:
                self.phase = 1
        if self.phase == 1:
            a = toward(grip, behind + [0, 0, self.TRAVEL])
            if np.linalg.norm(grip[:2] - behind[:2]) < 0.01:
                self.phase = 2
        elif self.phase == 2:
            a = toward(grip, behind)
            if abs(grip[2] - behind[2]) < 0.01:
                self.phase = 3
        elif self.phase == 3:
            # Slowly (at most 0.015 m a step), so the block is pushed, not knocked away, and
            # steered: the grip aims at the point behind the block that lines it up.
            a = toward(grip, [*(block[:2] - 0.02 * d), block[2]], gain=5.0, top=0.3)
        return np.array([*a, -1.0])


class Picker:
    """Open, above the block, down, close, lift, carry to the goal."""

    def __init__(self):
        self.phase, self.closing = 0, 0

    def __call__(self, grip, block, goal):
        grip_cmd = 1.0
        if self.phase == 0:
            a = toward(grip, block + [0, 0, 0.1])
            if np.linalg.norm(grip[:2] - block[:2]) < 0.008:
                self.phase = 1
        elif self.phase == 1:
            a = toward(grip, block)
            if abs(grip[2] - block[2]) < 0.006:
                self.phase = 2
        elif self.phase == 2:
            a, grip_cmd = np.zeros(3), -1.0
            self.closing += 1
            if self.closing >= 5:
                self.phase = 3
        else:
            a, grip_cmd = toward(grip, goal), -1.0
        return np.array([*a, grip_cmd])


class Presser:
    """Down onto the table, then a smooth random wander over it, pressing down a little."""

    # The grip height at which the fingertips (18.5 mm below the grip site) are on the table.
    ON_TABLE = 0.4 + 0.0185 + 0.003

    def __init__(self, rng):
        self.rng, self.down, self.drift = rng, False, np.zeros(3)

    def __call__(self, grip, block, goal):
        self.down |= grip[2] <= self.ON_TABLE
        self.drift = np.clip(0.8 * self.drift + 0.5 * self.rng.uniform(-1, 1, 3), -1, 1)
        if not self.down:
            return np.array([0.0, 0.0, -1.0, self.drift[2]])
        return np.array([self.drift[0], self.drift[1], -0.07 + self.rng.normal(0, 0.05), self.drift[2]])


def touching(model, data, body_a, body_b):
    for c in data.contact[: data.ncon]:
        pair = {model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]}
        if pair == {body_a, body_b}:
            return True
    return False


class Recorder:
    """One trace row of the scene's state (the columns above): shared with
    scripts/fetch_policy_mujoco.py --traces, which records a learned policy's episodes."""

    def __init__(self, env):
        u = env.unwrapped
        self.m, self.d = u.model, u.data
        m = self.m
        body = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        self.fingers = body("robot0:l_gripper_finger_link"), body("robot0:r_gripper_finger_link")
        self.block, self.table = body("object0"), body("table0")
        joint = lambda name: m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]
        self.jl, self.jr = joint("robot0:l_gripper_finger_joint"), joint("robot0:r_gripper_finger_joint")

    def row(self, task, source, episode, seed, t, a, obs, success):
        """The row of step `t` (the state after t actions, `a` the action taken next; None on
        the last row)."""
        m, d = self.m, self.d
        row = {
            "task": task, "source": source, "episode": episode, "seed": seed, "t": t,
            **{f"a{i}": (f"{a[i]:.6f}" if a is not None else "") for i in range(4)},
        }
        row.update({f"mocap_{c}": f"{v:.6f}" for c, v in zip("xyz", d.mocap_pos[0])})
        row.update({f"grip_{c}": f"{v:.6f}" for c, v in zip("xyz", obs["observation"][:3])})
        row.update(finger_l=f"{d.qpos[self.jl]:.6f}", finger_r=f"{d.qpos[self.jr]:.6f}")
        row.update({f"block_{c}": f"{v:.6f}" for c, v in zip("xyz", d.xpos[self.block])})
        row.update({f"block_q{c}": f"{v:.6f}" for c, v in zip("wxyz", d.xquat[self.block])})
        row.update({f"goal_{c}": f"{v:.6f}" for c, v in zip("xyz", obs["desired_goal"])})
        row.update(
            touch_l=int(touching(m, d, self.fingers[0], self.block)),
            touch_r=int(touching(m, d, self.fingers[1], self.block)),
            block_table=int(touching(m, d, self.block, self.table)),
            success=int(success),
        )
        return row


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("--episodes", type=int, default=20, help="episodes per task and source (20)")
    p.add_argument("--seed-base", type=int, default=0, help="first reset seed (0)")
    p.add_argument(
        "--outcomes-only",
        action="store_true",
        help="write only each episode's last row (t = 50): outcomes for success rates, a tenth of the size",
    )
    p.add_argument(
        "--sources",
        default=",".join(SOURCES),
        help=f"comma-separated action sources, of {', '.join(ALL_SOURCES)} (default: {','.join(SOURCES)})",
    )
    args = p.parse_args()
    sources = args.sources.split(",")
    unknown = [x for x in sources if x not in ALL_SOURCES]
    if unknown or not sources:
        p.error(f"--sources: unknown {', '.join(unknown)}; known: {', '.join(ALL_SOURCES)}")
    gym.register_envs(gymnasium_robotics)
    out = pathlib.Path(args.out)
    rows, step_time, steps = [], 0.0, 0
    for task, env_id in TASKS.items():
        env = gym.make(env_id)
        recorder = Recorder(env)
        for source in sources:
            for k in range(args.episodes):
                seed = args.seed_base + k
                obs, _ = env.reset(seed=seed)
                rng = np.random.default_rng(seed)
                policy = {
                    "push": Pusher,
                    "knock": lambda: Pusher(rise_first=False),
                    "pick": Picker,
                    "press": lambda: Presser(rng),
                }.get(source, lambda: None)()
                a = np.zeros(4)
                success = 0.0
                for t in range(51):
                    grip, blk, goal = obs["observation"][:3], obs["achieved_goal"], obs["desired_goal"]
                    if t < 50:
                        if source == "random":
                            a = np.clip(0.7 * a + 0.6 * rng.uniform(-1, 1, 4), -1, 1)
                        elif source == "press":
                            a = np.clip(policy(grip, blk, goal), -1, 1)
                        else:
                            a = np.clip(policy(grip, blk, goal) + rng.normal(0, 0.1, 4), -1, 1)
                    row = recorder.row(task, source, k, seed, t, a if t < 50 else None, obs, success)
                    rows.append(row)
                    if t < 50:
                        t0 = time.perf_counter()
                        obs, _, _, _, info = env.step(a)
                        step_time += time.perf_counter() - t0
                        steps += 1
                        success = info["is_success"]
        env.close()
    with out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(r for r in rows if not args.outcomes_only or r["t"] == 50)
    meta = {
        "mujoco": mujoco.__version__,
        "gymnasium_robotics": gymnasium_robotics.__version__,
        "episodes_per_task_and_source": args.episodes,
        "sources": sources,
        "seed_base": args.seed_base,
        "env_steps_per_s_one_core": steps / step_time,
        "machine": platform.processor() or platform.machine(),
    }
    out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    print(json.dumps(meta))


if __name__ == "__main__":
    main()
