"""The gripper race behind the hangs of whole runs (docs/results/franka/README.md):

    MUJOCO_GL=egl PYTHONPATH=$PWD python scripts/franka_gripper_race.py SEED TRIES

franky-sim 1.0.4 + franky 2.0.0, called as the adapter before 0843812 called them: a slow gripper move A, then a
second command B while A runs. A watcher thread reports when B reaches the server while A is pending
(franky-sim then forgets A without a reply) and, if A's call has not returned 20 s (wall) after, dumps
every thread's stack: franky's move_async for B is waiting for A's call, which never returns.
Since 0843812 the backend's gripper server answers a replaced command (kAborted): no hang.
"""

from __future__ import annotations

import faulthandler
import os
import random
import sys
import threading
import time

from hw import registry

os.environ.setdefault("MUJOCO_GL", "egl")
SIM = {"type": "franka", "robot": "fr3", "realtime": "ignore", "ft": "mujoco", "camera": {"source": "mujoco"},
       "sim": {"enabled": True}}
s = registry.create(dict(SIM), "t")
s.configure()
s.activate()
g = s.gripper._g
gs = s.server.server.gripper_server
rng = random.Random(int(sys.argv[1]))
cur = {}

def watch():
    while True:
        time.sleep(0.2)
        A, a_id = cur.get("A"), cur.get("a_id")
        if A is None or a_id is None or A.wait(0.0):
            continue
        p = gs._pending_command_id
        if p is not None and p != a_id:
            print(f"  B (id {p}) reached the server while A (id {a_id}) ran: A replaced, no reply sent", flush=True)
            t0 = time.monotonic()
            while not A.wait(0.0) and time.monotonic() - t0 < 20:
                time.sleep(0.2)
            if not A.wait(0.0):
                print(f"HANG: A's call has not returned {time.monotonic() - t0:.0f} s after; hand width "
                      f"{gs._robot.hand_width:.4f}, server state {gs._motion_state}; stacks:", flush=True)
                faulthandler.dump_traceback(all_threads=True)
                os._exit(3)
            cur["a_id"] = None
threading.Thread(target=watch, daemon=True).start()
for i in range(int(sys.argv[2])):
    A = g.move_async(0.08 if i % 2 == 0 else 0.01, 0.02)
    t = time.monotonic()
    while gs._pending_command_id is None and time.monotonic() - t < 5:
        time.sleep(0.005)
    cur.update(A=A, a_id=gs._pending_command_id)
    time.sleep(rng.uniform(0.05, 0.5))
    t0 = time.monotonic()
    B = g.move_async(0.045, 0.1)
    print(i, "B's move_async returned after", round(time.monotonic() - t0, 2), "s", flush=True)
    B.wait(30.0)
s.shutdown()
print("no hang")
