"""Helpers shared by the HAL backend and fault tests: an enabled command and a paced exchange loop."""
import time

from hal.backend import Command, DioOut


def enabled(volts):
    cmd = Command()
    cmd.valve_v[:] = volts
    cmd.dio_out[:] = int(DioOut.VALVE_ENABLE)
    return cmd


def run_ticks(backend, cmd, ticks, period=0.01):
    t0 = time.perf_counter()
    out = []
    for k in range(ticks):
        out.append(backend.exchange(cmd))
        time.sleep(max(0.0, t0 + (k + 1) * period - time.perf_counter()))
    return out
