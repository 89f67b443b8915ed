"""SimBackend: the Backend interface over the plant, with the tick/delay convention of docs/timing.md and faults."""
import numpy as np
import pytest

from hal.backend import BoardStatus, Command, DioIn, DioOut, LinkError
from controller.backends import make_backend
from rig.config import RigConfig, parse_config
from sim_backend.backend import SimBackend


def enabled(volts=0.0) -> Command:
    return Command(valve_v=np.full(6, float(volts)), dio_out=np.full(3, DioOut.VALVE_ENABLE, dtype=np.uint8))


def test_factory_builds_the_sim_backend_and_boards_identify():
    backend = make_backend(parse_config("[boards]\ntransport = 'sim'\n"))
    assert isinstance(backend, SimBackend)
    info = backend.open()
    assert [b["cylinders"] for b in info] == [[1, 2], [3, 4], [5, 6]]
    backend.close()
    backend.close()  # safe twice


def test_feedback_is_sampled_before_the_command_acts():
    backend = SimBackend(RigConfig())
    backend.open()
    feedback = [backend.exchange(enabled(0.0)) for _ in range(5)]
    step = backend.exchange(enabled(1.0))  # tick 5: sampled at t_5, then 1 V acts over [t_5, t_6)
    after = backend.exchange(enabled(1.0))
    rest = feedback[-1].position_m
    np.testing.assert_array_equal(step.position_m, rest)
    assert np.all(after.position_m - rest > 1e-4)
    assert step.board_time_us.tolist() == [50_000] * 3 and after.board_time_us.tolist() == [60_000] * 3
    assert after.seq_echo[0] == step.seq_echo[0] + 1
    assert step.all_ok
    np.testing.assert_array_equal(step.dac_counts, backend.cal.volts_to_counts(np.ones(6)))


def test_valves_get_zero_volts_without_valve_enable():
    backend = SimBackend(RigConfig())
    backend.open()
    cmd = enabled(2.0)
    cmd.dio_out[1] = 0  # board 2 (cylinders 3, 4) not enabled
    fb = backend.exchange(cmd)
    zero = backend.cal.zero_volt_counts
    assert fb.dac_counts.tolist() == [fb.dac_counts[0]] * 2 + [zero] * 2 + [fb.dac_counts[0]] * 2
    assert fb.dac_counts[0] != zero
    assert np.all(fb.dio_in & DioIn.VALVE_POWER_OK)


def test_estop_fault_latches_and_zeroes_the_valves():
    cfg = parse_config("[[sim.faults]]\nkind = 'estop'\nat_s = 0.05\nduration_s = 0.03\n")
    backend = SimBackend(cfg)
    backend.open()
    fbs = [backend.exchange(enabled(1.0)) for _ in range(12)]
    assert all(fb.link.tolist() == [LinkError.OK] * 3 for fb in fbs[:5])
    assert all(fb.dio_in[0] & DioIn.ESTOP for fb in fbs[5:8]) and not fbs[9].dio_in[0] & DioIn.ESTOP
    assert all(fb.status[0] & BoardStatus.ESTOP_LATCHED for fb in fbs[5:])  # latched after release
    assert all(fb.link.tolist() == [LinkError.FAULT] * 3 for fb in fbs[5:])
    assert all(fb.dac_counts.tolist() == [backend.cal.zero_volt_counts] * 6 for fb in fbs[5:])
    backend.clear_faults()
    assert backend.exchange(enabled(1.0)).all_ok


def test_wire_break_and_frozen_sensor():
    faults = [{"kind": "wire_break", "at_s": 0.02, "cylinder": 2}, {"kind": "frozen_sensor", "at_s": 0.02, "cylinder": 5}]
    backend = SimBackend(RigConfig(), faults=faults)
    backend.open()
    fbs = [backend.exchange(enabled(1.0)) for _ in range(10)]
    assert fbs[1].adc_counts[1] > 0 and all(fb.adc_counts[1] == 0 for fb in fbs[2:])
    assert all(fb.status[0] & BoardStatus.ADC_RAIL for fb in fbs[2:]) and not fbs[2].status[1] & BoardStatus.ADC_RAIL
    assert len({int(fb.adc_counts[4]) for fb in fbs[2:]}) == 1  # frozen while it moves
    assert len({int(fb.adc_counts[3]) for fb in fbs[2:]}) > 5


def run_noisy(seed):
    cfg = parse_config(f"[sim]\nseed = {seed}\n[sim.sensor]\nnoise_std_m = 2e-4\n[sim.effects.friction]\ncylinders = [1, 2, 3, 4, 5, 6]\n")
    backend = SimBackend(cfg)
    backend.open()
    return np.array([backend.exchange(enabled(0.5 * np.sin(k / 10))).adc_counts for k in range(60)])


def test_deterministic_for_a_seed():
    np.testing.assert_array_equal(run_noisy(4), run_noisy(4))
    assert np.any(run_noisy(4) != run_noisy(5))


def test_nominal_plant_behind_the_same_backend():
    backend = SimBackend(RigConfig(), nominal=True)
    backend.open()
    [backend.exchange(enabled(0.5)) for _ in range(3)]
    fb = backend.exchange(enabled(0.5))
    assert np.all(fb.position_m > 0.15)
    with pytest.raises(Exception):
        SimBackend(RigConfig(), faults=[{"kind": "meteor", "at_s": 1.0}])


def test_emulated_can_boards_ignore_extended_remote_and_error_frames():
    import can

    from hal.protocol import MsgType
    from sim_backend.emulator_transport import CanBusTransport

    board_side = can.Bus(interface="virtual", channel="emu-ext-test")
    host_side = can.Bus(interface="virtual", channel="emu-ext-test")
    try:
        transport = CanBusTransport(board_side, [1, 2, 3])
        identify_b1 = 0x100 + 16 * 1 + int(MsgType.IDENTIFY)
        host_side.send(can.Message(arbitration_id=identify_b1, is_extended_id=True, data=b"\x05"))
        host_side.send(can.Message(arbitration_id=identify_b1, is_extended_id=False, is_remote_frame=True, dlc=1))
        host_side.send(can.Message(arbitration_id=identify_b1, is_extended_id=False, data=b"\x06"))
        got = transport.receive(0.05)
        assert [(board, msg.type, msg.seq) for board, msg in got] == [(1, MsgType.IDENTIFY, 6)]
    finally:
        board_side.shutdown()
        host_side.shutdown()
