#!/usr/bin/env python3
# Usage: python3 scripts/mujoco_speed.py [MODEL_XML]  (pip install mujoco). The peer for bench-sim.
import sys
# MuJoCo's env steps/s on one core: ROBEL model, Python loop around mj_step, random actions,
# ROBEL's action transform, 40 substeps per env step, resets every 40 env steps.
import mujoco, numpy as np, time, os
M=sys.argv[1] if len(sys.argv)>1 else '../shared/reference/robel-dclaw/dclaw/assets/dclaw3xh_valve3_v0.xml'
m=mujoco.MjModel.from_xml_path(M); d=mujoco.MjData(m)
vq=m.jnt_qposadr[m.joint("valve_OBJRx").id]
RESET=np.array([0,-np.pi/3,np.pi/3]*3); HALF=np.array([0.48,np.pi/3,np.pi/2]*3)
rng=np.random.default_rng(0)
def reset():
    mujoco.mj_resetData(m,d); d.qpos[:9]=RESET; d.ctrl[:]=RESET; d.qpos[vq]=rng.uniform(-np.pi,np.pi); mujoco.mj_forward(m,d)
n=0; t0=time.perf_counter(); reset()
while time.perf_counter()-t0<5:
    act=rng.uniform(-1,1,9); tgt=act*HALF; cur=d.qpos[:9].copy()
    d.ctrl[:]=cur+np.clip((tgt-cur)/0.1,-2*np.pi/3,2*np.pi/3)*0.1
    for _ in range(40): mujoco.mj_step(m,d)
    n+=1
    if n%40==0: reset()
dt=time.perf_counter()-t0
print('mujoco %s: %.0f env steps/s on one core (%.1f us per physics step)'%(mujoco.__version__, n/dt, dt/n/40*1e6))
