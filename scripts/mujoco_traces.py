#!/usr/bin/env python3
"""MuJoCo's response of ROBEL's D'Claw model to open-loop action sequences, in the CSV format
of `../shared/reference/mujoco-dclaw-traces.csv` (what `visa-train sim-check --traces` reads).

  pip install mujoco numpy
  python3 scripts/mujoco_traces.py replay ../shared/reference/mujoco-dclaw-traces.csv
      replays a trace file's actions from its initial states and prints how far MuJoCo's joints
      and valve land from the file's (checks that this script steps the model as the file did)
  python3 scripts/mujoco_traces.py generate --seed 2026 --episodes 200 --out FILE
      writes new episodes: half `uniform` (i.i.d. actions in [-1, 1]), half `smooth` (a random
      walk of actions, low-pass filtered), each 40 control steps from the reset pose with the
      valve at a uniform random angle.

Each control step applies ROBEL's action transform (scale by the half-ranges, clip to the joint
limits, rate-limit at 2π/3 rad/s against the measured joints) as the position targets, then 40
physics steps of 2.5 ms. A row holds the step's action and the state after it.
"""
import argparse
import csv
import sys

import mujoco
import numpy as np

MODEL = "../shared/reference/robel-dclaw/dclaw/assets/dclaw3xh_valve3_v0.xml"
RESET = np.array([0.0, -np.pi / 3, np.pi / 3] * 3)
HALF = np.array([0.48, np.pi / 3, np.pi / 2] * 3)
MAX_STEP = 2 * np.pi / 3 * 0.1
SUBSTEPS = 40
STEPS = 40


class Claw:
    def __init__(self, path):
        self.m = mujoco.MjModel.from_xml_path(path)
        self.d = mujoco.MjData(self.m)
        j = self.m.joint("valve_OBJRx").id
        self.vq, self.vv = self.m.jnt_qposadr[j], self.m.jnt_dofadr[j]

    def reset(self, theta0):
        mujoco.mj_resetData(self.m, self.d)
        self.d.qpos[:9] = RESET
        self.d.ctrl[:9] = RESET
        self.d.qpos[self.vq] = theta0
        mujoco.mj_forward(self.m, self.d)

    def step(self, action):
        cur = self.d.qpos[:9].copy()
        target = np.clip(np.clip(action, -1, 1) * HALF, -HALF, HALF)
        self.d.ctrl[:9] = cur + np.clip(target - cur, -MAX_STEP, MAX_STEP)
        for _ in range(SUBSTEPS):
            mujoco.mj_step(self.m, self.d)
        return self.d.qpos[:9].copy(), float(self.d.qpos[self.vq]), float(self.d.qvel[self.vv])


def read(path):
    episodes = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            e = episodes.setdefault(int(row["episode"]), {"kind": row["kind"], "theta0": float(row["theta0"]), "rows": []})
            e["rows"].append(row)
    return episodes


def replay(args):
    claw = Claw(args.model)
    worst_q = worst_v = 0.0
    for n, e in sorted(read(args.traces).items()):
        claw.reset(e["theta0"])
        for row in e["rows"]:
            q, v, _ = claw.step(np.array([float(row[f"a{j}"]) for j in range(9)]))
            worst_q = max(worst_q, np.max(np.abs(q - np.array([float(row[f"q{j}"]) for j in range(9)]))))
            worst_v = max(worst_v, abs(v - float(row["valve"])))
    print(f"mujoco {mujoco.__version__}: worst |Δq| {worst_q:.2e} rad, worst |Δvalve| {worst_v:.2e} rad over {len(read(args.traces))} episodes")


def smooth_actions(rng):
    # A random walk of actions (steps of 0.35), low-pass filtered (α = 0.5) and clipped: slow,
    # correlated motions, as a policy makes, rather than uniform noise.
    a = rng.uniform(-1, 1, 9)
    f = a.copy()
    out = []
    for _ in range(STEPS):
        a = np.clip(a + rng.normal(0, 0.35, 9), -1, 1)
        f = 0.5 * f + 0.5 * a
        out.append(f.copy())
    return out


def generate(args):
    rng = np.random.default_rng(args.seed)
    claw = Claw(args.model)
    w = csv.writer(open(args.out, "w", newline=""), lineterminator="\n")
    w.writerow(["episode", "step", "kind", "theta0"] + [f"a{j}" for j in range(9)] + [f"q{j}" for j in range(9)] + ["valve", "valve_vel"])
    for n in range(args.episodes):
        kind = "uniform" if n < args.episodes // 2 else "smooth"
        theta0 = rng.uniform(-np.pi, np.pi)
        actions = [rng.uniform(-1, 1, 9) for _ in range(STEPS)] if kind == "uniform" else smooth_actions(rng)
        # The file holds six decimals: step the model with exactly what a reader will replay.
        theta0 = round(theta0, 6)
        actions = [np.round(a, 6) for a in actions]
        claw.reset(theta0)
        for t, a in enumerate(actions):
            q, v, vel = claw.step(a)
            w.writerow([n, t, kind, f"{theta0:.6f}"] + [f"{x:.6f}" for x in a] + [f"{x:.6f}" for x in q] + [f"{v:.6f}", f"{vel:.6f}"])
    print(f"wrote {args.episodes} episodes (seed {args.seed}) to {args.out} with mujoco {mujoco.__version__}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default=MODEL)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("replay")
    r.add_argument("traces")
    g = sub.add_parser("generate")
    g.add_argument("--seed", type=int, required=True)
    g.add_argument("--episodes", type=int, default=200)
    g.add_argument("--out", required=True)
    args = p.parse_args()
    {"replay": replay, "generate": generate}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
