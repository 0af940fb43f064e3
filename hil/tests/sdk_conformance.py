"""ROBOTIS's official DynamixelSDK against `hil serve --robot servos --ids 1-3`.

Usage: python3 sdk_conformance.py PORT
Each scenario asserts the values the virtual XH430-V350 servos must return.
"""
import sys
import time

from dynamixel_sdk import (COMM_SUCCESS, GroupBulkRead, GroupBulkWrite, GroupSyncRead, GroupSyncWrite, PacketHandler,
                           PortHandler)

IDS = [1, 2, 3]
port = PortHandler(sys.argv[1])
assert port.openPort(), "open port"
assert port.setBaudRate(1_000_000), "set baud"
ph = PacketHandler(2.0)
results = []


def check(name, cond, detail=""):
    results.append((name, bool(cond)))
    print(("ok   " if cond else "FAIL ") + name + (f"  ({detail})" if detail and not cond else ""), flush=True)


def ok(res, err):
    return res == COMM_SUCCESS and err == 0


# Ping, one and broadcast.
model, res, err = ph.ping(port, 1)
check("ping", ok(res, err) and model == 1040, (model, res, err))
found, res = ph.broadcastPing(port)
check("broadcast ping", res == COMM_SUCCESS and sorted(found) == IDS and all(v[0] == 1040 for v in found.values()),
      (found, res))

# Reads of 1, 2 and 4 bytes: factory defaults of the XH430-V350.
v, res, err = ph.read1ByteTxRx(port, 1, 11)
check("read 1 byte (operating mode = 3)", ok(res, err) and v == 3, (v, res, err))
v, res, err = ph.read2ByteTxRx(port, 1, 38)
check("read 2 bytes (current limit = 689)", ok(res, err) and v == 689, (v, res, err))
v, res, err = ph.read4ByteTxRx(port, 1, 48)
check("read 4 bytes (max position limit = 4095)", ok(res, err) and v == 4095, (v, res, err))

# Writes of 1, 2 and 4 bytes, read back.
res, err = ph.write1ByteTxRx(port, 2, 65, 1)
v, _, _ = ph.read1ByteTxRx(port, 2, 65)
check("write 1 byte (LED)", ok(res, err) and v == 1, (v, res, err))
res, err = ph.write2ByteTxRx(port, 2, 84, 640)
v, _, _ = ph.read2ByteTxRx(port, 2, 84)
check("write 2 bytes (position P gain)", ok(res, err) and v == 640, (v, res, err))
res, err = ph.write4ByteTxRx(port, 2, 116, 2500)
v, _, _ = ph.read4ByteTxRx(port, 2, 116)
check("write 4 bytes (goal position)", ok(res, err) and v == 2500, (v, res, err))

# Error replies: out of range, read-only, EEPROM with torque on.
res, err = ph.write1ByteTxRx(port, 1, 65, 2)
check("out-of-range write -> data range error", res == COMM_SUCCESS and err == 4, (res, err))
res, err = ph.write4ByteTxRx(port, 1, 132, 5)
check("read-only write -> access error", res == COMM_SUCCESS and err == 7, (res, err))
ph.write1ByteTxRx(port, 3, 64, 1)
res, err = ph.write1ByteTxRx(port, 3, 11, 4)
check("EEPROM write with torque on -> access error", res == COMM_SUCCESS and err == 7, (res, err))
ph.write1ByteTxRx(port, 3, 64, 0)

# Sync write of goal positions, sync read back.
gsw = GroupSyncWrite(port, ph, 116, 4)
goals = {1: 1000, 2: 2000, 3: 3000}
for i, g in goals.items():
    gsw.addParam(i, list(g.to_bytes(4, "little")))
check("sync write", gsw.txPacket() == COMM_SUCCESS)
gsr = GroupSyncRead(port, ph, 116, 4)
for i in IDS:
    gsr.addParam(i)
res = gsr.txRxPacket()
got = {i: gsr.getData(i, 116, 4) for i in IDS}
check("sync read", res == COMM_SUCCESS and got == goals, (res, got))

# Fast sync read of the same registers.
res = gsr.fastSyncRead()
got = {i: gsr.getData(i, 116, 4) for i in IDS}
check("fast sync read", res == COMM_SUCCESS and got == goals, (res, got))

# Bulk write: LED on servo 1, P gain on servo 3. Bulk read them back with servo 2's goal.
gbw = GroupBulkWrite(port, ph)
gbw.addParam(1, 65, 1, [1])
gbw.addParam(3, 84, 2, list((700).to_bytes(2, "little")))
check("bulk write", gbw.txPacket() == COMM_SUCCESS)
gbr = GroupBulkRead(port, ph)
gbr.addParam(1, 65, 1)
gbr.addParam(2, 116, 4)
gbr.addParam(3, 84, 2)
res = gbr.txRxPacket()
got = (gbr.getData(1, 65, 1), gbr.getData(2, 116, 4), gbr.getData(3, 84, 2))
check("bulk read", res == COMM_SUCCESS and got == (1, 2000, 700), (res, got))

res = gbr.fastBulkRead()
got = (gbr.getData(1, 65, 1), gbr.getData(2, 116, 4), gbr.getData(3, 84, 2))
check("fast bulk read", res == COMM_SUCCESS and got == (1, 2000, 700), (res, got))

# Reboot clears RAM: the LED goes back off.
res, err = ph.reboot(port, 1)
v, _, _ = ph.read1ByteTxRx(port, 1, 65)
check("reboot", ok(res, err) and v == 0, (v, res, err))

# The servo moves: torque on, goal 2048 + 512, Present Position follows.
ph.write4ByteTxRx(port, 1, 116, 2048)
ph.write1ByteTxRx(port, 1, 64, 1)
ph.write4ByteTxRx(port, 1, 116, 2560)
time.sleep(0.6)
v, res, err = ph.read4ByteTxRx(port, 1, 132)
check("position servo tracks its goal", ok(res, err) and abs(v - 2560) < 40, (v, res, err))

port.closePort()
passed = sum(1 for _, c in results if c)
failed = len(results) - passed
print(f"{passed} passed, {failed} failed")
sys.exit(0 if failed == 0 else 1)
