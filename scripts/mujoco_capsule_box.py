#!/usr/bin/env python3
"""MuJoCo's capsule-box contacts for random poses, as a fixture for `dclaw-sim`'s
`capsule_box` (dclaw-sim/tests/capsule_box.rs), so the test needs no MuJoCo.

  pip install mujoco numpy
  python3 scripts/mujoco_capsule_box.py --seed 7 --poses 1000 --out dclaw-sim/data/mujoco-capsule-box.csv

Each pose puts a capsule (the D'Claw fingertip's: radius 11 mm, half-length 20 mm) at a random
position and orientation near a box (the distal link's plate, 24.5 x 14 x 3 mm half-sizes),
rotated at random too, and records every contact MuJoCo 4 reports with each geom's margin at
0.5 mm (so contacts up to 1 mm apart count, as in the ROBEL model): one row per contact, or one
row with `n = 0` where there is none. Poses are drawn so that about half touch.
"""
import argparse
import csv

import mujoco
import numpy as np

XML = """
<mujoco>
  <worldbody>
    <body name="box" mocap="true"><geom name="box" type="box" size="0.0245 0.014 0.003" margin="0.0005"/></body>
    <body name="cap"><freejoint/><geom name="cap" type="capsule" size="0.011 0.02" margin="0.0005"/></body>
  </worldbody>
</mujoco>
"""


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--poses", type=int, default=1000)
    p.add_argument("--out", required=True)
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    m = mujoco.MjModel.from_xml_string(XML)
    d = mujoco.MjData(m)
    cap = m.geom("cap").id
    w = csv.writer(open(args.out, "w", newline=""), lineterminator="\n")
    w.writerow(["pose", "box_x", "box_y", "box_z", "box_qw", "box_qx", "box_qy", "box_qz",
                "cap_x", "cap_y", "cap_z", "cap_qw", "cap_qx", "cap_qy", "cap_qz",
                "n", "pos_x", "pos_y", "pos_z", "normal_x", "normal_y", "normal_z", "dist"])
    touching = 0
    for k in range(args.poses):
        box_q = random_quat(rng)
        # Half the poses turned at random, a quarter upright, a quarter along the box's axes.
        cap_q = random_quat(rng) if k % 2 else np.array([1.0, 0, 0, 0])
        if k % 4 == 2:
            # Nearly along the box's axes (within 1 mrad: exactly along them, which way a
            # zero component rounds decides the contact set, in MuJoCo and here alike).
            tilt = np.concatenate([[1.0], rng.normal(scale=5e-4, size=3)])
            cap_q = np.zeros(4)
            mujoco.mju_mulQuat(cap_q, box_q, tilt / np.linalg.norm(tilt))
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        reach = rng.uniform(0.008, 0.05)
        box_x = np.zeros(3)
        cap_x = direction * reach
        d.mocap_pos[0], d.mocap_quat[0] = box_x, box_q
        d.qpos[:3], d.qpos[3:7] = cap_x, cap_q
        mujoco.mj_forward(m, d)
        pose = [f"{x:.12g}" for x in [*box_x, *box_q, *cap_x, *cap_q]]
        if d.ncon == 0:
            w.writerow([k, *pose, 0] + [""] * 7)
        touching += d.ncon > 0
        for c in d.contact[: d.ncon]:
            # MuJoCo's normal points from geom1 to geom2; report it from the box to the capsule.
            sign = -1.0 if c.geom1 == cap else 1.0
            normal = sign * c.frame[:3]
            w.writerow([k, *pose, d.ncon] + [f"{x:.12g}" for x in [*c.pos, *normal, c.dist]])
    print(f"wrote {args.poses} poses ({touching} touching) to {args.out} with mujoco {mujoco.__version__}")


if __name__ == "__main__":
    main()
