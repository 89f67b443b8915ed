"""Emulated board firmware: identify, configure, watchdog trips and latches, clear-fault, e-stop, reset, ADC rails."""
import pytest

from hal.backend import BoardStatus, DioIn, DioOut
from hal.protocol import FaultCode, Message, MsgType
from rig.config import parse_config
from sim_backend.emulator import BoardEmulator, BoardFirmware, EmulatedRig
from sim_backend.emulator_plant import IntegratorPlant


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def board():
    cfg = parse_config("[boards.emulator]\nplant = 'integrator'\n")
    clock = FakeClock()
    plant = IntegratorPlant(cfg)
    rig = EmulatedRig(cfg, plant, clock)
    fw = BoardFirmware(1, 0, (1, 2), rig, cfg, clock())
    assert fw.status == BoardStatus.FAULT_LATCHED  # power-on: outputs off until the host clears
    only(fw.handle(Message(1, MsgType.CLEAR_FAULT, {"seq": 0}), clock()), MsgType.CLEAR_FAULT_ACK)
    return fw, rig, plant, clock


def command(seq, dac0=3000, dac1=1000, dio=DioOut.VALVE_ENABLE):
    return Message(1, MsgType.COMMAND, {"seq": seq, "dac0": dac0, "dac1": dac1, "dio_out": int(dio)})


def only(replies, mtype):
    assert [r[0] for r in replies] == [mtype], replies
    return replies[0][1]


def test_identify_reports_version_channels_and_converter_bits(board):
    fw, *_ = board
    reply = only(fw.handle(Message(1, MsgType.IDENTIFY, {"seq": 4}), 0.0), MsgType.IDENTIFY_REPLY)
    assert reply == {"seq": 4, "fw_major": 1, "fw_minor": 0, "board_id": 1, "channels": 2, "adc_bits": 12, "dac_bits": 12}


def test_command_applies_dacs_and_answers_with_sampled_feedback(board):
    fw, rig, plant, clock = board
    before = plant.adc_counts()[:2].tolist()
    reply = only(fw.handle(command(5), clock()), MsgType.FEEDBACK)
    assert reply["seq"] == 5 and [reply["adc0"], reply["adc1"]] == before  # sampled as applied
    assert reply["dio_in"] & DioIn.VALVE_POWER_OK and reply["status"] == 0
    assert rig.dac_counts[:2].tolist() == [3000, 1000]


def test_valve_enable_off_keeps_the_valves_at_zero(board):
    fw, rig, *_ = board
    fw.handle(command(1, dio=0), 0.0)
    assert rig.dac_counts[:2].tolist() == [rig.cal.zero_volt_counts] * 2


def test_watchdog_trips_after_the_configured_timeout_and_latches(board):
    fw, rig, _plant, clock = board
    only(fw.handle(Message(1, MsgType.CONFIGURE, {"seq": 1, "watchdog_ms": 20}), clock()), MsgType.CONFIGURE_ACK)
    fw.handle(command(2), clock())
    clock.t += 0.019
    assert fw.poll(clock()) == []
    clock.t += 0.002
    report = only(fw.poll(clock()), MsgType.FAULT_REPORT)
    assert report["fault_code"] == FaultCode.WATCHDOG and report["seq"] == 2
    assert rig.dac_counts[:2].tolist() == [rig.cal.zero_volt_counts] * 2
    # latched: commands are answered but not applied, until an explicit clear
    reply = only(fw.handle(command(3), clock()), MsgType.FEEDBACK)
    assert reply["status"] & BoardStatus.FAULT_LATCHED and reply["status"] & BoardStatus.WATCHDOG_TRIPPED
    assert rig.dac_counts[:2].tolist() == [rig.cal.zero_volt_counts] * 2
    assert fw.poll(clock.t + 1.0) == []  # reported once
    ack = only(fw.handle(Message(1, MsgType.CLEAR_FAULT, {"seq": 4}), clock()), MsgType.CLEAR_FAULT_ACK)
    assert ack["status"] == 0
    reply = only(fw.handle(command(5), clock()), MsgType.FEEDBACK)
    assert reply["status"] == 0 and rig.dac_counts[:2].tolist() == [3000, 1000]


def test_default_watchdog_is_30_ms_and_unarmed_until_the_first_command(board):
    fw, _rig, _plant, clock = board
    assert fw.poll(clock.t + 10.0) == []
    fw.handle(command(1), clock())
    assert fw.poll(clock.t + 0.029) == []
    assert [r[0] for r in fw.poll(clock.t + 0.031)] == [MsgType.FAULT_REPORT]


def test_estop_latches_until_released_and_cleared(board):
    fw, rig, plant, clock = board
    fw.handle(command(1), clock())
    plant.estop = True
    clock.t += 0.001
    rig.sync(clock())  # inputs are read once per plant step
    report = only(fw.poll(clock()), MsgType.FAULT_REPORT)
    assert report["fault_code"] == FaultCode.ESTOP
    ack = only(fw.handle(Message(1, MsgType.CLEAR_FAULT, {"seq": 2}), clock()), MsgType.CLEAR_FAULT_ACK)
    assert ack["status"] & BoardStatus.ESTOP_LATCHED  # cause still present: clear refused
    plant.estop = False
    clock.t += 0.001
    rig.sync(clock())
    ack = only(fw.handle(Message(1, MsgType.CLEAR_FAULT, {"seq": 3}), clock()), MsgType.CLEAR_FAULT_ACK)
    assert ack["status"] == 0


def test_reset_mid_run_restores_defaults_and_latches(board):
    fw, rig, _plant, clock = board
    fw.handle(Message(1, MsgType.CONFIGURE, {"seq": 1, "watchdog_ms": 100}), clock())
    fw.handle(command(2), clock())
    report = only(fw.boot(clock()), MsgType.FAULT_REPORT)
    assert report["fault_code"] == FaultCode.BOARD_RESET
    assert fw.watchdog_s == pytest.approx(0.030)
    assert rig.dac_counts[:2].tolist() == [rig.cal.zero_volt_counts] * 2


def test_adc_rail_is_flagged(board):
    fw, _rig, plant, clock = board
    plant.position_m[0] = 0.5  # beyond the LVDT range
    reply = only(fw.handle(command(1), clock()), MsgType.FEEDBACK)
    assert reply["adc0"] == 4095 and reply["status"] & BoardStatus.ADC_RAIL


def test_plant_advances_in_whole_steps_with_the_wall_clock(board):
    _fw, rig, plant, clock = board
    clock.t += 0.0105
    rig.sync(clock())
    assert plant.t_s == pytest.approx(0.010)
    clock.t += 0.0006
    rig.sync(clock())
    assert plant.t_s == pytest.approx(0.011)


class ListTransport:
    """In-memory transport: messages queued by the test, replies collected."""

    def __init__(self):
        self.inbox, self.sent, self.disconnected = [], [], []

    def receive(self, wait_s):
        out, self.inbox = self.inbox, []
        return out

    def send(self, board_id, mtype, values, action="ok"):
        self.sent.append((board_id, mtype, values, action))

    def disconnect(self, board_id):
        self.disconnected.append(board_id)

    def close(self):
        pass


def test_injected_faults_drop_and_delay_replies_and_fire_timed_events():
    cfg = parse_config(
        "[boards.emulator]\nplant = 'integrator'\n[boards.emulator.faults]\n"
        "drop_rate = 0.5\nseed = 3\nreset_board = 2\nreset_at_s = 0.5\ndisconnect_board = 3\ndisconnect_at_s = 0.2\n"
    )
    clock = FakeClock()
    transport = ListTransport()
    emu = BoardEmulator(cfg, IntegratorPlant(cfg), transport, clock)
    replies = 0
    for k in range(100):
        transport.inbox = [(1, Message(1, MsgType.COMMAND, {"seq": k % 256, "dac0": 2048, "dac1": 2048, "dio_out": 1}))]
        emu.step()
        clock.t += 0.01
    replies = sum(1 for s in transport.sent if s[0] == 1 and s[1] == MsgType.FEEDBACK)
    assert 25 < replies < 75  # about half dropped
    assert transport.disconnected == [3]
    assert any(s[0] == 2 and s[1] == MsgType.FAULT_REPORT and s[2]["fault_code"] == FaultCode.BOARD_RESET for s in transport.sent)
