"""Benchmark: inverse and forward kinematics time per call (goals: IK <= 20 us, FK <= 200 us)."""
import json
import statistics
import time

import numpy as np

from rig import kinematics as kin
from rig.config import parse_config


def per_call_us(fn, calls: int, repeats: int = 7) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - start) / calls * 1e6)
    return statistics.median(samples)


def main() -> None:
    geom = kin.Geometry.from_config(parse_config(""))
    pose = np.array([0.01, -0.02, 0.03, 0.05, -0.04, 0.1])
    lengths = kin.inverse(geom, pose)
    guess = pose + 0.002  # the previous tick's pose, as the loop would pass it
    batch = np.tile(pose, (1000, 1))
    ik_us = per_call_us(lambda: kin.inverse(geom, pose), 5000)
    fk_us = per_call_us(lambda: kin.forward(geom, lengths, guess), 500)
    batch_us = per_call_us(lambda: kin.inverse(geom, batch), 50) / 1000
    motion_us = per_call_us(lambda: kin.leg_motion(geom, batch, batch, batch), 20) / 1000
    print(f"{'figure':<34}{'median':>10}  goal")
    print(f"{'IK one pose (us)':<34}{ik_us:>10.2f}  <= 20")
    print(f"{'FK from previous pose (us)':<34}{fk_us:>10.2f}  <= 200")
    print(f"{'IK batched, per pose (us)':<34}{batch_us:>10.3f}")
    print(f"{'l, ldot, lddot batched, per pose':<34}{motion_us:>10.3f}")
    print(json.dumps({"ik_us": round(ik_us, 2), "fk_us": round(fk_us, 2), "ik_batched_us_per_pose": round(batch_us, 3),
                      "leg_motion_batched_us_per_pose": round(motion_us, 3), "ik_goal_met": ik_us <= 20, "fk_goal_met": fk_us <= 200}))


if __name__ == "__main__":
    main()
