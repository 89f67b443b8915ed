"""The loop <-> console channel: endpoint directory and job.json, row and status datagrams, stop / stop_now commands."""
import hashlib
import json
import os
import shutil
import socket
import stat
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from mock_backend import Inject  # noqa: E402

from controller import telemetry as tm  # noqa: E402
from controller.job import execute  # noqa: E402
from controller.loop import run_ticks  # noqa: E402
from controller.realtime import FreeRunClock  # noqa: E402
from controller.safety import FaultFlag, State  # noqa: E402
from controller.tick import COL, SPAN, ControlCore  # noqa: E402
from controller.trajectory import configured_reference  # noqa: E402
from rig.config import load_config, parse_config  # noqa: E402
from runlog.schema import TICK_COLUMNS  # noqa: E402


@pytest.fixture
def runtime(monkeypatch):
    """A short private $XDG_RUNTIME_DIR (unix socket paths are limited to 107 bytes)."""
    root = tempfile.mkdtemp(prefix="pdt", dir="/tmp")
    monkeypatch.setenv("XDG_RUNTIME_DIR", root)
    yield Path(root)
    shutil.rmtree(root, ignore_errors=True)


@pytest.fixture
def config_file(runtime):
    path = runtime / "rig.toml"
    # 30 s of trajectory: the free-running job must not finish it before the console thread, which gets the GIL
    # only between the loop's switch intervals, has sent its command (2 s did on a fresh, loaded CI clone)
    path.write_text('name = "t"\n[boards]\ntransport = "sim"\n[trajectory]\nduration_s = 30.0\n[logging]\nlevel = "warning"\n')
    return path


def test_endpoint_directory_is_keyed_by_the_config_path_and_private(runtime, config_file):
    key = hashlib.sha1(str(config_file.resolve()).encode()).hexdigest()[:12]
    assert tm.endpoint_dir(config_file) == runtime / f"platformd-{os.getuid()}" / key
    directory = tm.ensure_endpoint_dir(config_file)
    for path in (directory, directory.parent):
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o700


def test_job_json_is_written_at_open_and_removed_at_close(runtime, config_file):
    endpoint = tm.JobEndpoint.open(config_file, 0.01, [{"board": 1}])
    link = tm.ConsoleLink.attach(config_file)
    job = link.job
    assert link.alive() and link.read_job() == job
    assert job["pid"] == os.getpid() and job["config"] == str(config_file.resolve()) and job["dt_s"] == 0.01
    assert job["columns"] == TICK_COLUMNS and job["boards"] == [{"board": 1}]
    assert job["value_tables"]["state"]["4"] == "SAFE" and job["value_tables"]["fault_flags"]["1024"] == "OPERATOR_STOP"
    assert job["value_tables"]["segment"]["3"] == "home" and job["started_utc"].endswith("Z")
    endpoint.close()
    assert link.read_job() is None and not link.alive()
    link.close()
    assert tm.ConsoleLink.attach(config_file) is None
    assert not (endpoint.directory / tm.JOB_FILE).exists() and not (endpoint.directory / tm.COMMAND_SOCK).exists()


def test_a_stale_job_json_means_no_job_and_a_live_one_keeps_a_second_job_off(runtime, config_file):
    directory = tm.ensure_endpoint_dir(config_file)
    (directory / tm.JOB_FILE).write_text(json.dumps({"pid": 2**22 + 12345}))  # above pid_max: never alive
    assert tm.ConsoleLink(config_file).read_job() is None and tm.ConsoleLink.attach(config_file) is None
    (directory / tm.JOB_FILE).write_text(json.dumps({"pid": os.getppid()}))  # alive, not us
    assert tm.JobEndpoint.open(config_file, 0.01, []) is None


def test_rows_arrive_bit_exact_through_the_ring_and_a_reader_a_ring_behind_counts_what_it_lost(runtime, config_file):
    endpoint = tm.JobEndpoint.open(config_file, 0.01, [])
    tap = endpoint.tap
    capacity = tap.rows.capacity
    assert capacity == 1000 and stat.S_IMODE(os.stat(endpoint.directory / tm.ROWS_FILE).st_mode) == 0o600
    row = np.arange(len(TICK_COLUMNS), dtype=float) * 0.1
    for k in range(3):  # no console yet: the rows go into the ring all the same, none is lost
        row[0] = k
        tap.send_row(row)
    assert tap.sent_rows == 3
    tap.send_status({"tick": 2, "state": "RUNNING"})  # nobody bound console.sock: counted as dropped
    assert tap.dropped_status == 1
    link = tm.ConsoleLink.attach(config_file)
    try:
        items = link.receive()  # a console that attaches late sees what the ring holds
        assert [kind for kind, _ in items] == ["R"] * 3 and [r[0] for _, r in items] == [0, 1, 2]
        assert np.array_equal(items[-1][1], row)
        for k in range(3, 8):
            row[0] = k
            tap.send_row(row)
        tap.send_status({"tick": 7, "state": "RUNNING"})
        items = link.receive()
        assert [kind for kind, _ in items] == ["S"] + ["R"] * 5  # the status datagrams first, then the ring's rows
        assert items[0][1] == {"tick": 7, "state": "RUNNING"} and [r[0] for _, r in items[1:]] == [3, 4, 5, 6, 7]
        assert link.receive() == [] and link.missed_rows == 0  # never blocks
        for k in range(8, 8 + capacity + 50):  # the console sleeps over a whole ring: the oldest rows are gone
            row[0] = k
            tap.send_row(row)
        rows = [payload for kind, payload in link.receive() if kind == "R"]
        assert link.missed_rows == 51  # 50 overwritten, and the slot the next row will take is not trusted
        assert [r[0] for r in rows] == list(range(8 + 51, 8 + capacity + 50)) and tap.sent_rows == 8 + capacity + 50
    finally:
        link.close()
        endpoint.close()
    assert not (endpoint.directory / tm.ROWS_FILE).exists()


def test_a_stray_or_foreign_ring_file_is_not_read(runtime, config_file):
    directory = tm.ensure_endpoint_dir(config_file)
    (directory / tm.ROWS_FILE).write_bytes(b"not a ring" * 100)
    assert tm.SharedRows.open(directory) is None
    rows = tm.SharedRows.create(directory, 4, 10)
    rows.close()
    with open(directory / tm.ROWS_FILE, "r+b") as f:  # a header that claims more than the file holds
        f.seek(16)
        f.write((10**6).to_bytes(8, "little"))
    assert tm.SharedRows.open(directory) is None


def test_the_loop_looks_at_the_command_socket_when_the_doorbell_rings_or_every_few_ticks(runtime, config_file):
    endpoint = tm.JobEndpoint.open(config_file, 0.01, [])
    inbox = endpoint.inbox
    try:
        for _ in range(3 * tm.COMMAND_CHECK_TICKS):
            assert inbox.poll() is None
        polls = []
        real_poll = inbox.poller
        inbox.poller = type("Counting", (), {"poll": lambda self, t: polls.append(t) or real_poll.poll(t)})()
        for _ in range(2 * tm.COMMAND_CHECK_TICKS):
            assert inbox.poll() is None
        assert len(polls) == 2  # no doorbell: the socket once every COMMAND_CHECK_TICKS ticks
        assert tm.ConsoleLink(config_file).send_command("stop_now")  # rings the doorbell after sending
        assert inbox.poll() == "stop_now"  # in the very next tick
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as raw:  # a sender that does not ring
            raw.sendto(json.dumps({"command": "stop"}).encode(), str(inbox.path))
        found = [inbox.poll() for _ in range(tm.COMMAND_CHECK_TICKS)]
        assert found.count("stop") == 1
    finally:
        endpoint.close()


def test_commands_reach_the_inbox_and_unknown_datagrams_are_counted(runtime, config_file):
    endpoint = tm.JobEndpoint.open(config_file, 0.01, [])
    link = tm.ConsoleLink(config_file)
    try:
        assert endpoint.inbox.poll() is None
        assert link.send_command("stop")
        assert endpoint.inbox.poll() == "stop" and endpoint.cause("stop") == "operator: stop (console)"
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as raw:
            raw.sendto(b"not json", str(endpoint.inbox.path))
            raw.sendto(b'{"command": "launch"}', str(endpoint.inbox.path))
        link.send_command("stop")
        link.send_command("stop_now")
        assert endpoint.inbox.poll() == "stop_now"  # the most urgent of what waited
        assert endpoint.inbox.unknown == 2
        assert endpoint.cause("stop_now") == "operator: stop now (console)"
        with pytest.raises(ValueError):
            link.send_command("start")
    finally:
        endpoint.close()
    assert not link.send("stop")  # no job any more


def _sort(items, rows, statuses):
    for kind, payload in items:
        (rows if kind == "R" else statuses).append(payload)


def _mock_run(config_file, command_at=None, command="stop"):
    """The normal loop on the mock backend with an endpoint; a console sends `command` at tick command_at."""
    cfg = parse_config("[trajectory]\nduration_s = 3.0\n")
    endpoint = tm.JobEndpoint.open(config_file, cfg.period_s, [])
    link = tm.ConsoleLink(config_file)
    link.bind()
    link.job = link.read_job()  # attached: its rows come from the job's ring
    rows_u, rows, statuses = {}, [], []

    def hook(tick, backend):  # the console reads as it goes (the kernel queues only max_dgram_qlen datagrams of status)
        _sort(link.receive(), rows, statuses)
        if tick == command_at:
            link.send_command(command)

    core = ControlCore(cfg, configured_reference(cfg))
    backend = Inject(cfg, hook)
    original = endpoint.tap.send_row

    def keep(row):
        rows_u[int(row[COL["tick"]])] = row[SPAN["u"]].copy()
        original(row)

    endpoint.tap.send_row = keep
    try:
        run_ticks(backend, core, None, FreeRunClock(), 2000, endpoint=endpoint)
        _sort(link.receive(), rows, statuses)
    finally:
        link.close()
        endpoint.close()
    return core, backend, rows, statuses, rows_u


def test_a_stop_datagram_ends_safe_through_the_move_home(runtime, config_file):
    core, backend, rows, statuses, _ = _mock_run(config_file, command_at=100, command="stop")
    stops = [(t, a.name, b.name, c) for t, a, b, c in core.supervisor.transitions if b == State.STOPPING]
    assert stops == [(100, "RUNNING", "STOPPING", "operator: stop (console)")]
    assert core.state == State.SAFE and backend.stopped_now == 0
    sent = [t for s in statuses for t in s["transitions"]]
    assert [t["to"] for t in sent] == ["READY", "RUNNING", "STOPPING", "SAFE"]  # each one, out of band
    assert statuses[-1]["state"] == "SAFE"
    assert len(rows) == statuses[-1]["sent_rows"] == int(rows[-1][COL["tick"]]) + 1


def test_stop_now_zeroes_the_valves_in_the_same_tick_through_the_supervisor(runtime, config_file):
    core, backend, rows, statuses, rows_u = _mock_run(config_file, command_at=100, command="stop_now")
    assert core.state == State.FAULT and backend.stopped_now == 1
    fault = core.supervisor.faults[0]
    assert (fault.tick, fault.flag, fault.cause) == (100, FaultFlag.OPERATOR_STOP, "operator: stop now (console)")
    assert np.any(rows_u[99] != 0) and np.all(rows_u[100] == 0)  # moving until then, zero in that tick
    assert int(rows[-1][COL["tick"]]) == 100 and rows[-1][COL["state"]] == State.FAULT
    assert statuses[-1]["faults"] == [fault.as_dict()]


def _sim_job(config_file, command, write_log=False):
    """A live sim job published for config_file; a console thread sends `command` once RUNNING."""
    link = tm.ConsoleLink(config_file)
    link.bind()
    seen = {"states": set()}

    def console():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if link.job is None:  # attach once the job's job.json is there: its rows come from its ring
                link.job = link.read_job()
            rows = [payload for kind, payload in link.receive() if kind == "R"]
            seen["states"].update(int(r[COL["state"]]) for r in rows)
            if rows and rows[-1][COL["tick"]] > 50 and link.read_job() is not None:
                link.send_command(command)
                return
            time.sleep(0.002)

    thread = threading.Thread(target=console, daemon=True)
    thread.start()
    cfg = load_config(config_file)
    try:
        # live (100 Hz), as a console meets a job: a free-running job outran a thread that gets the GIL only between
        # switch intervals, now that the loop makes no system call per tick (rows through shared memory)
        result = execute(cfg, configured_reference(cfg), realtime=True, status=False, write_log=write_log, publish=True)
    finally:
        thread.join(5)
        link.close()
    return result


def test_sim_job_stop_datagram_ends_safe(runtime, config_file):
    result = _sim_job(config_file, "stop")
    s = result.summary
    assert s["final_state"] == "SAFE" and result.exit_code == 0
    assert any(t["to"] == "STOPPING" and t["cause"] == "operator: stop (console)" for t in s["transitions"])
    assert not (tm.endpoint_dir(config_file) / tm.JOB_FILE).exists()


def test_sim_job_stop_now_ends_in_fault_with_the_operator_cause_and_zero_valves_in_that_tick(runtime, config_file):
    from runlog.reader import read_log

    config_file.write_text(config_file.read_text().replace("[logging]\n", f"[logging]\ndir = '{runtime / 'runs'}'\n"))
    result = _sim_job(config_file, "stop_now", write_log=True)
    s = result.summary
    assert s["final_state"] == "FAULT" and result.exit_code == 1
    fault = s["faults"][0]
    assert fault["fault"] == "OPERATOR_STOP" and fault["cause"] == "operator: stop now (console)"
    assert s["telemetry"]["commands"] == ["stop_now"]
    log = read_log(result.log_path)
    ticks = log.column("tick")
    u = np.stack([log.column(f"u_{i}") for i in range(1, 7)], axis=1)
    at = int(np.flatnonzero(ticks == fault["tick"])[0])
    assert np.any(u[at - 1] != 0) and np.all(u[at] == 0)  # driven until the command, zero in the tick it was read
    assert ticks[-1] == fault["tick"] and log.column("state")[-1] == State.FAULT


def test_offline_runs_do_not_publish(runtime, config_file):
    cfg = load_config(config_file)
    execute(cfg, configured_reference(cfg), realtime=False, status=False, write_log=False, duration_s=0.2)
    assert not tm.endpoint_dir(config_file).exists()


def test_status_with_numpy_values_from_a_backend_is_still_sent(runtime, config_file):
    endpoint = tm.JobEndpoint.open(config_file, 0.01, [])
    link = tm.ConsoleLink.attach(config_file)
    try:
        assert endpoint.tap.send_status({"link": {"board1": {"misses": np.int64(3), "rtt_us": np.array([1.5, 2.0])}},
                                         "last_fault": object()})
        (kind, status), = link.receive()
        assert kind == "S" and status["link"]["board1"] == {"misses": 3, "rtt_us": [1.5, 2.0]}
    finally:
        link.close()
        endpoint.close()
