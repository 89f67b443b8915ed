"""The console's HTTP API against a fake job that speaks the channel spec: status, rows, commands, security, logs, PlotJuggler."""
import json
import socket
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from console_helpers import REPO, TOKEN, FakeJob, InProcessConsole, http, sim_config, start_console_process, wait_for  # noqa: E402

from controller.console_stream import PlotJugglerStream, parse_address  # noqa: E402
from controller.telemetry import endpoint_dir  # noqa: E402
from rig.errors import UserError  # noqa: E402
from runlog.schema import COLUMN_INDEX  # noqa: E402

BEARER = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def runtime(monkeypatch):
    """A short private XDG_RUNTIME_DIR (unix socket paths are limited to 108 bytes)."""
    with tempfile.TemporaryDirectory(prefix="c16-", dir="/tmp") as directory:
        monkeypatch.setenv("XDG_RUNTIME_DIR", directory)
        yield Path(directory)


@pytest.fixture
def config(tmp_path, runtime):
    return sim_config(tmp_path, trajectory_s=10.0)


def _attached_job(console, config):
    job = FakeJob(endpoint_dir(config), str(config))
    job.send_status({"tick": 0, "state": "RUNNING", "link": {"1": {"misses": 0}}, "dropped_rows": 0,
                     "transitions": [{"tick": 0, "from": "READY", "to": "RUNNING", "cause": "reference started"}],
                     "faults": []})
    wait_for(lambda: console.status()["state"] != "NO_JOB", 5, "the console to attach to the fake job")
    return job


def test_no_job_then_attach_rows_status_and_detach(config):
    with InProcessConsole(config) as console:
        status = console.status()
        assert status["state"] == "NO_JOB" and status["tick"] is None and status["faults"] == [] and status["link"] == {}
        job = _attached_job(console, config)
        for tick in range(1, 40):
            job.send_row(job.row(tick, pos_1=0.15 + 0.001 * tick))
        wait_for(lambda: console.status()["tick"] == 39, 5, "row 39 in the status")
        status = console.status()
        assert status["state"] == "RUNNING" and status["link"] == {"1": {"misses": 0}}
        assert status["transitions"][0]["to"] == "RUNNING"
        code, rows = http(console.base + "/api/rows?since=0&gen=-1")
        assert code == 200 and rows["seq"] == 39 and rows["stride"] > 1  # 39 rows waiting > 25 per batch: decimated
        assert rows["rows"][-1][COLUMN_INDEX["pos_1"]] == pytest.approx(0.15 + 0.039)
        assert rows["drawing"]["pose_measured"] is not None and len(rows["drawing"]["top_measured"]) == 6
        job.send_status({"tick": 40, "state": "FAULT", "transitions": [{"tick": 40, "from": "RUNNING", "to": "FAULT",
                         "cause": "link 2 missed 3 replies"}], "faults": [{"tick": 40, "fault": "COMMS", "cause": "link 2"}]})
        job.send_row(job.row(40, state=5))
        wait_for(lambda: console.status()["state"] == "FAULT", 5, "the FAULT state")
        job.close()  # job.json gone: NO_JOB, the last job's end stays readable
        status = wait_for(lambda: (s := console.status())["state"] == "NO_JOB" and s, 5, "NO_JOB after the job ended")
        assert status["last_job"]["final_state"] == "FAULT"
        assert [f["fault"] for f in status["faults"]] == ["COMMS"]
        assert [t["to"] for t in status["transitions"]] == ["RUNNING", "FAULT"]


def test_commands_need_token_and_same_origin(config):
    with InProcessConsole(config) as console:
        code, answer = http(console.base + "/api/stop", "POST", BEARER)
        assert code == 409 and answer["state"] == "NO_JOB"  # nothing to stop
        job = _attached_job(console, config)
        try:
            assert http(console.base + "/api/stop", "POST")[0] == 401
            assert http(console.base + "/api/stop-now", "POST", {"Authorization": "Bearer wrong-token-xxxxx"})[0] == 401
            foreign = {**BEARER, "Origin": "http://evil.example"}
            assert http(console.base + "/api/stop", "POST", foreign)[0] == 403
            assert http(console.base + "/api/stop-now", "POST", foreign)[0] == 403
            assert http(console.base + "/api/start", "POST", foreign, {"confirm": "start"})[0] == 403
            assert http(console.base + "/api/stop", "POST", {"Host": "rebind.example:80", **BEARER})[0] == 403
            same = {**BEARER, "Origin": console.base}
            assert http(console.base + "/api/stop", "POST", same) == (202, {"sent": "stop"})
            assert job.next_command() == {"command": "stop", "source": "console"}
            assert http(console.base + "/api/stop-now", "POST", BEARER) == (202, {"sent": "stop_now"})
            assert job.next_command()["command"] == "stop_now"
            code, answer = http(console.base + "/api/start", "POST", BEARER, {"confirm": "start"})
            assert code == 409  # a job runs already
        finally:
            job.close()


def test_start_needs_the_confirmation(config):
    with InProcessConsole(config) as console:
        code, answer = http(console.base + "/api/start", "POST", BEARER, {})
        assert code == 400 and "confirm" in answer["error"]
        assert console.runner.process is None


def test_status_needs_the_token_off_loopback(config):
    with InProcessConsole(config, listen="0.0.0.0") as console:
        assert http(console.base + "/api/status")[0] == 401
        assert http(console.base + f"/api/status?token={TOKEN}")[1]["state"] == "NO_JOB"
        assert http(console.base + "/api/status", headers=BEARER)[0] == 200


def test_log_endpoint_reads_a_finished_run_log(config):
    with InProcessConsole(config) as console:
        log = REPO / "tests" / "logs" / "sim-demo.arrows"
        assert http(console.base + f"/api/log?path={log}")[0] == 401  # the token is needed even on loopback
        code, payload = http(console.base + f"/api/log?path={log}&token={TOKEN}")
        assert code == 200 and payload["columns"][:3] == ["t", "tick", "state"]
        assert payload["n_ticks"] > 100 and len(payload["rows"]) * payload["stride"] >= payload["n_ticks"]
        assert payload["drawings"] and payload["drawings"][0]["pose_desired"] is not None
        code, payload = http(console.base + f"/api/log?path=/nonexistent.arrows&token={TOKEN}")
        assert code == 400 and "/nonexistent.arrows" in payload["error"]


def test_page_is_served_without_external_resources(config):
    with InProcessConsole(config) as console:
        import urllib.request

        html = urllib.request.urlopen(console.base + "/").read().decode()
        assert 'id="state-badge"' in html and 'id="btn-stop-now"' in html
        for name in ("console.js", "console.css"):
            body = urllib.request.urlopen(console.base + f"/static/{name}").read().decode()
            assert "//cdn" not in body and "https://" not in body
        assert "https://" not in html and "//cdn" not in html
        assert http(console.base + "/static/..%2fconsole_server.py")[0] == 404


def test_plotjuggler_stream_sends_rows_as_json(config):
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(3.0)
    stream = PlotJugglerStream(("127.0.0.1", receiver.getsockname()[1]))
    try:
        with InProcessConsole(config, on_row=stream) as console:
            job = _attached_job(console, config)
            job.send_row(job.row(7, pos_3=0.1234, u_2=-0.5))
            message = json.loads(receiver.recv(65536))
            job.close()
        assert message["tick"] == 7 and message["t"] == pytest.approx(0.07)
        assert message["pos_3"] == pytest.approx(0.1234) and message["u_2"] == -0.5 and message["state_name"] == "RUNNING"
    finally:
        stream.close()
        receiver.close()


def test_plotjuggler_address_is_checked():
    assert parse_address("127.0.0.1:9870") == ("127.0.0.1", 9870)
    for bad in ("9870", "host:", "host:99999", ":9870"):
        with pytest.raises(UserError, match="--plotjuggler"):
            parse_address(bad)


def test_cli_first_line_and_bad_token(tmp_path, runtime):
    from controller.cli import main

    config = sim_config(tmp_path)
    assert main(["console", "--config", str(config), "--token", "short"]) == 2
    with socket.socket() as busy:  # a port another program holds: a usage error naming it, no traceback
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        assert main(["console", "--config", str(config), "--port", str(busy.getsockname()[1])]) == 2
    assert main(["console", "--config", str(config), "--plotjuggler", "nohost"]) == 2
    process, url = start_console_process(config)
    try:
        code, status = http(url + "/api/status")
        assert code == 200 and status["state"] == "NO_JOB" and status["config"] == str(config.resolve())
    finally:
        process.terminate()
        process.wait(timeout=10)


def test_rows_are_json_safe():
    from controller.console_view import rows_json

    assert rows_json(np.array([[1.0, np.nan, np.inf, 0.123456789]])) == [[1.0, None, None, 0.1234568]]


def test_job_runner_reports_a_job_that_fails_to_start(config):
    from controller.console_job import JobRunner

    runner = JobRunner(str(config), extra_args=("--duration", "not-a-number"))
    try:
        pid = runner.start()
        described = wait_for(lambda: (d := runner.describe())["exit_code"] is not None and d, 30, "the job to exit")
        assert described["pid"] == pid and described["exit_code"] == 2 and not described["running"]
        assert "--duration" in described["output_tail"]
    finally:
        runner.close()


def test_the_rows_of_a_job_that_just_ended_still_reach_a_page(config):
    """A job's last rows (its FAULT, which the scope triggers on) land in the ring just before the feed detaches it; a
    page whose cursor is behind them still gets them, with no job attached."""
    with InProcessConsole(config) as console:
        job = _attached_job(console, config)
        for tick in range(1, 11):
            job.send_row(job.row(tick))
        wait_for(lambda: console.status()["tick"] == 10, 5, "row 10 in the status")
        gen = http(console.base + "/api/rows?since=0&gen=-1")[1]["gen"]
        job.send_row(job.row(11, state=5))
        job.close()
        wait_for(lambda: console.status()["state"] == "NO_JOB", 5, "NO_JOB after the job ended")
        rows = http(console.base + f"/api/rows?since=10&gen={gen}")[1]
        assert rows["gen"] == gen and [r[COLUMN_INDEX["state"]] for r in rows["rows"]] == [5]
