#!/usr/bin/env python3
"""MuJoCo's contacts between two of the D'Claw's collision shapes at random poses, as fixtures
for `dclaw-sim`'s contact geometry (dclaw-sim/tests/contacts.rs), so the tests need no MuJoCo.

  pip install mujoco numpy
  python3 scripts/mujoco_contacts.py --pair capsule-box --seed 7 --out dclaw-sim/data/mujoco-capsule-box.csv
  python3 scripts/mujoco_contacts.py --pair box-box --seed 8 --out dclaw-sim/data/mujoco-box-box.csv
  python3 scripts/mujoco_contacts.py --pair capsule-capsule --seed 10 --out dclaw-sim/data/mujoco-capsule-capsule.csv

`capsule-box`: the fingertip capsule (radius 11 mm, half-length 20 mm) near the distal link's
plate (24.5 x 14 x 3 mm half-sizes). `box-box`: a link's servo box (17.5 x 15 x 24 mm) near a
bracket plate (21.4 x 12.5 x 3 mm). `capsule-capsule`: the fingertip capsule near a spoke-sized
capsule (radius 10 mm, half-length 40 mm). Each pose puts the second shape at a random position and
orientation near the first, rotated at random too, and records every contact MuJoCo 4 reports
with each geom's margin at 0.5 mm (so contacts up to 1 mm apart count, as in the ROBEL model):
one row per contact, or one row with `n = 0` where there is none. About half the poses touch.
"""
import argparse
import csv

import mujoco
import numpy as np

XML = """
<mujoco>
  <worldbody>
    <body name="box" mocap="true"><geom name="box" type="box" size="0.0245 0.014 0.003" margin="0.0005"/></body>
    <body name="cap"><freejoint/><geom name="cap" type="{other}" size="{size}" margin="0.0005"/></body>
  </worldbody>
</mujoco>
"""
MAX_BOX_DEPTH = 0.004
SHAPES = {"capsule-box": ("capsule", "0.011 0.02"), "box-box": ("box", "0.0175 0.015 0.024"),
          "capsule-capsule": ("capsule", "0.011 0.02")}


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pair", choices=sorted(SHAPES), required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--poses", type=int, default=1000)
    p.add_argument("--out", required=True)
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    other, size = SHAPES[args.pair]
    xml = XML.format(other=other, size=size)
    if args.pair == "box-box":
        xml = xml.replace('size="0.0245 0.014 0.003"', 'size="0.0214 0.0125 0.003"')
    if args.pair == "capsule-capsule":
        xml = xml.replace('type="box" size="0.0245 0.014 0.003"', 'type="capsule" size="0.01 0.04"')
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    cap = m.geom("cap").id
    w = csv.writer(open(args.out, "w", newline=""), lineterminator="\n")
    w.writerow(["pose", "box_x", "box_y", "box_z", "box_qw", "box_qx", "box_qy", "box_qz",
                "cap_x", "cap_y", "cap_z", "cap_qw", "cap_qx", "cap_qy", "cap_qz",
                "n", "pos_x", "pos_y", "pos_z", "normal_x", "normal_y", "normal_z", "dist"])
    touching = 0
    for k in range(args.poses):
        while True:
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
            reach = rng.uniform(0.01, 0.045) if args.pair == "box-box" else rng.uniform(0.008, 0.05)
            box_x = np.zeros(3)
            cap_x = direction * reach
            d.mocap_pos[0], d.mocap_quat[0] = box_x, box_q
            d.qpos[:3], d.qpos[3:7] = cap_x, cap_q
            mujoco.mj_forward(m, d)
            # Boxes as the simulators meet them: overlapping by at most the 4 mm that soft
            # contacts allow (deeper, the two boxes' centres are inside each other).
            if args.pair == "capsule-box" or all(c.dist > -MAX_BOX_DEPTH for c in d.contact[: d.ncon]):
                break
        pose = [f"{x:.12g}" for x in [*box_x, *box_q, *cap_x, *cap_q]]
        if d.ncon == 0:
            w.writerow([k, *pose, 0] + [""] * 7)
        touching += d.ncon > 0
        for c in d.contact[: d.ncon]:
            # MuJoCo's normal points from geom1 to geom2; report it from the first shape (the
            # box at the origin) to the second.
            sign = -1.0 if c.geom1 == cap else 1.0
            normal = sign * c.frame[:3]
            w.writerow([k, *pose, d.ncon] + [f"{x:.12g}" for x in [*c.pos, *normal, c.dist]])
    print(f"wrote {args.poses} poses ({touching} touching) to {args.out} with mujoco {mujoco.__version__}")


if __name__ == "__main__":
    main()
