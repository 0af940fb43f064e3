#!/usr/bin/env python3
"""Runs a Fetch policy trained in fetch-sim's plant in gymnasium-robotics' MuJoCo scene, closed
loop, and reports its success as `visa-train eval --json` does: the check that what a learner
learnt in our plant is a skill in MuJoCo's too, not something only our plant allows.

    python3 scripts/fetch_policy_mujoco.py RUN_DIR [--episodes 200] [--seed-base S]
        [--bin target/release/visa-train] [--json OUT.json] [--csv OUT.csv] [--paths OUT.csv]
        [--traces OUT.csv]
    python3 scripts/fetch_policy_mujoco.py RUN_DIR --starts RUN_DIR/eval-200-seed12345.csv [...]
    python3 scripts/fetch_policy_mujoco.py --baseline zero|random --task fetch-push [...]

The policy is the run's own, served by `visa-train act RUN_DIR` (the trainer's code, in a
subprocess): each step this script sends gymnasium's 25-d `observation` and 3-d
`desired_goal` and steps MuJoCo with the reply, the deterministic mean action. Episode k is
reset with seed S + k; success is gymnasium's `is_success` after the 50th action (the block
within 0.05 m of the goal), the rule fetch-sim's plain tasks use. By the block's starting
distance from the goal: near < 0.1 m <= middle < 0.2 m <= far, as `eval` bins it. gymnasium's
reset draws come from NumPy's generator and ours from ChaCha8 over the same ranges, so the
two simulators are compared by rates, not episode by episode, unless `--starts` names an
episodes CSV of `visa-train eval --episodes-csv`: then episode k starts from that file's row k
(gymnasium's reset with seed S + k, then the block moved to the row's start and the goal set to
the row's goal, the grip where every reset puts it), so that each episode is paired with ours
and the CSV written here says, per episode, whether each simulator succeeded. `--baseline` acts with zero or
uniform random actions instead (NumPy's generator seeded with S), MuJoCo's counterpart of
`visa-train eval --baseline`.

Success here is the plain tasks' (`fetch-push`, `fetch-pick-place`). The Hard variants' rules
are fetch-sim's own (`fetch_sim::task`) and are not written again here: `--paths` records the
block's path (the reset's position and one after each action), which
`visa-train eval --paths OUT.csv --task fetch-push-hard` judges by them.

`--traces` records every episode in scripts/fetch_traces.py's format (its `Recorder`), so that
`visa-train sim-check --task fetch-push --traces OUT.csv` replays MuJoCo's actions open loop in
our plant and reports how far the block lands from MuJoCo's on the learned policy's own
episodes, not only on the scripted ones. With `--starts`, an episode's source says how the two
simulators judged it closed loop: `policy-both`, `policy-ours-only`, `policy-mujoco-only`,
`policy-neither` (else `policy`).

Needs gymnasium-robotics 1.4.2 on MuJoCo 3.3.x:

    python3 -m venv /tmp/gr && /tmp/gr/bin/pip install "mujoco<3.4" gymnasium-robotics==1.4.2
"""
import argparse
import csv
import json
import pathlib
import subprocess
import sys

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from fetch_traces import TASKS as TRACE_TASKS, Recorder  # noqa: E402  (the trace format has one writer)

ENVS = {"fetch-push": "FetchPush-v4", "fetch-pick-place": "FetchPickAndPlace-v4"}
EDGES = (0.1, 0.2)  # m: visa_train::env::Sim::distance_edges for Fetch (the CLI test checks the bins agree)
HORIZON = 50


def distance_bin(d):
    return "near" if d < EDGES[0] else "middle" if d < EDGES[1] else "far"


class Policy:
    """`visa-train act RUN_DIR` in a subprocess: one request line out, one action line back."""

    def __init__(self, binary, run):
        self.proc = subprocess.Popen(
            [binary, "act", str(run)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )

    def __call__(self, observation, goal):
        self.proc.stdin.write(" ".join(repr(float(x)) for x in [*observation, *goal]) + "\n")
        self.proc.stdin.flush()
        reply = self.proc.stdout.readline()
        if not reply:
            sys.exit(f"visa-train act ended early (exit status {self.proc.wait()}); its message is above")
        action = np.array([float(x) for x in reply.split()])
        if action.shape != (4,):
            sys.exit(f"visa-train act replied {reply!r}: expected 4 numbers")
        return action

    def close(self):
        self.proc.stdin.close()
        if self.proc.wait() != 0:
            sys.exit(f"visa-train act failed (exit status {self.proc.returncode})")


class Baseline:
    """Actions that ignore the observation."""

    def __init__(self, draw):
        self.draw = draw

    def __call__(self, observation, goal):
        return self.draw()

    def close(self):
        pass


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=pathlib.Path, nargs="?", help="a Fetch run directory (learner.bin and config.json)")
    p.add_argument("--baseline", choices=("zero", "random"), help="act without a policy (needs --task)")
    p.add_argument("--task", choices=tuple(ENVS), help="with --baseline: the task")
    p.add_argument("--episodes", type=int, help="episodes (200; with --starts, the file's rows)")
    p.add_argument("--seed-base", type=int, default=12345, help="episode k resets with seed S + k")
    p.add_argument("--bin", default="target/release/visa-train", help="the visa-train binary")
    p.add_argument("--json", type=pathlib.Path, help="write the summary here (else stdout)")
    p.add_argument("--csv", type=pathlib.Path, help="one row per episode")
    p.add_argument(
        "--paths",
        type=pathlib.Path,
        help="the block's path, one row per step (for `visa-train eval --paths`, which judges the Hard rules)",
    )
    p.add_argument(
        "--traces",
        type=pathlib.Path,
        help="every episode as a trace of scripts/fetch_traces.py (for `visa-train sim-check --traces`)",
    )
    p.add_argument(
        "--starts",
        type=pathlib.Path,
        help="an episodes CSV of `visa-train eval --episodes-csv`: its blocks' starts and goals, one episode a row",
    )
    a = p.parse_args()
    if a.episodes is not None and a.episodes < 1:
        p.error("--episodes must be at least 1")
    if (a.run is None) == (a.baseline is None):
        p.error("give a run directory or --baseline, not both")
    if a.baseline:
        if a.task is None:
            p.error("--baseline needs --task")
        task = a.task
    else:
        if a.task is not None:
            p.error("--task is for --baseline: a run acts in its own task")
        try:
            task = json.loads((a.run / "config.json").read_text())["task"]
        except (OSError, ValueError, KeyError) as e:
            sys.exit(f"{a.run / 'config.json'}: cannot read the run's task ({e})")
        if task not in ENVS:
            sys.exit(f"{a.run}: a {task} run; this script runs {', '.join(ENVS)} (the Hard rules are fetch-sim's)")

    starts = None
    if a.starts:
        try:
            with a.starts.open(newline="") as f:
                starts = [
                    (
                        np.array([float(r["block_start_x"]), float(r["block_start_y"])]),
                        np.array([float(r["goal_x"]), float(r["goal_y"]), float(r["goal_z"])]),
                        int(r["success"]),
                    )
                    for r in csv.DictReader(f)
                ]
        except (OSError, KeyError, ValueError) as e:
            sys.exit(f"{a.starts}: not an episodes CSV of `visa-train eval` for a Fetch task ({e!r})")
        if not starts:
            sys.exit(f"{a.starts}: no episodes")
        if a.episodes is not None and a.episodes != len(starts):
            p.error(f"--episodes {a.episodes}, but {a.starts} holds {len(starts)}: leave --episodes out")
        a.episodes = len(starts)
    elif a.episodes is None:
        a.episodes = 200

    gym.register_envs(gymnasium_robotics)
    env = gym.make(ENVS[task])
    u = env.unwrapped
    if a.baseline == "zero":
        policy = Baseline(lambda: np.zeros(4))
    elif a.baseline == "random":
        rng = np.random.default_rng(a.seed_base)
        policy = Baseline(lambda: rng.uniform(-1.0, 1.0, 4))
    else:
        policy = Policy(a.bin, a.run)
    recorder = Recorder(env)
    trace_task = {env_id: name for name, env_id in TRACE_TASKS.items()}[ENVS[task]]
    rows, path_rows, trace_rows = [], [], []
    for k in range(a.episodes):
        obs, _ = env.reset(seed=a.seed_base + k)
        if starts:
            q = u._utils.get_joint_qpos(u.model, u.data, "object0:joint").copy()
            q[:2] = starts[k][0]
            u._utils.set_joint_qpos(u.model, u.data, "object0:joint", q)
            mujoco.mj_forward(u.model, u.data)
            u.goal = starts[k][1].copy()
            obs = u._get_obs()
        start, goal = obs["achieved_goal"].copy(), obs["desired_goal"].copy()
        path, trace, success = [start], [], False
        for t in range(HORIZON + 1):
            act = policy(obs["observation"], obs["desired_goal"]) if t < HORIZON else None
            if a.traces:
                trace.append(recorder.row(trace_task, "policy", k, a.seed_base + k, t, act, obs, success))
            if act is None:
                break
            obs, _, _, _, info = env.step(act)
            success = bool(info["is_success"])
            path.append(obs["achieved_goal"].copy())
        if trace and starts:
            ours = starts[k][2]
            label = "policy-" + ("both" if ours and success else "ours-only" if ours else "mujoco-only" if success else "neither")
            for r in trace:
                r["source"] = label
        trace_rows += trace
        if a.paths:
            path_rows += [
                [a.seed_base + k, t, *(repr(float(x)) for x in b), *(repr(float(x)) for x in goal)]
                for t, b in enumerate(path)
            ]
        final = obs["achieved_goal"]
        rows.append(
            {
                "seed": a.seed_base + k,
                "start_error_m": float(np.linalg.norm(start - goal)),
                "final_error_m": float(np.linalg.norm(final - goal)),
                "success": int(bool(info["is_success"])),
                "distance_bin": distance_bin(float(np.linalg.norm(start - goal))),
                **({"ours_success": starts[k][2]} if starts else {}),
            }
        )
    policy.close()

    def summary(rs):
        n = len(rs)
        return {
            "episodes": n,
            "success": sum(r["success"] for r in rs) / n if n else 0.0,
            "final_error": sum(r["final_error_m"] for r in rs) / n if n else 0.0,
        }

    out = {
        **summary(rows),
        "task": task,
        "simulator": f"MuJoCo {mujoco.__version__} through gymnasium-robotics {gymnasium_robotics.__version__} ({ENVS[task]})",
        "seed_base": a.seed_base,
        "policy": f"baseline {a.baseline}" if a.baseline else str(a.run),
        "starts": str(a.starts) if a.starts else None,
        "by_distance": {b: summary([r for r in rows if r["distance_bin"] == b]) for b in ("near", "middle", "far")},
    }
    if starts:
        both = sum(r["success"] and r["ours_success"] for r in rows)
        out["paired"] = {
            "both": both,
            "mujoco_only": sum(r["success"] for r in rows) - both,
            "ours_only": sum(r["ours_success"] for r in rows) - both,
            "neither": sum(not r["success"] and not r["ours_success"] for r in rows),
        }
    text = json.dumps(out, sort_keys=True)
    if a.json:
        a.json.write_text(text + "\n")
    else:
        print(text)
    if a.csv:
        with a.csv.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    if a.traces:
        with a.traces.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(trace_rows[0]))
            w.writeheader()
            w.writerows(trace_rows)
    if a.paths:
        with a.paths.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["seed", "step", "block_x", "block_y", "block_z", "goal_x", "goal_y", "goal_z"])
            w.writerows(path_rows)
    print(
        f"{task} in MuJoCo: success {100 * out['success']:.1f} % of {a.episodes} "
        + " ".join(f"{b} {100 * s['success']:.1f} % ({s['episodes']})" for b, s in out["by_distance"].items()),
        file=sys.stderr,
    )


if __name__ == "__main__":
    main()
