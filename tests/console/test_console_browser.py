"""The console in headless Chromium: start a sim job from the page, watch it move, Stop, see SAFE; commands refused without token or from another origin."""
import json
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from console_helpers import REPO, TOKEN, http, sim_config, start_console_process, stop_console_process, wait_for  # noqa: E402

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
SCREENSHOT = REPO / "test-output" / "console.png"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--window-size=1600,1000")


def _browser_or_skip(profile: str):
    missing = REPO / "test-output" / "chromium-missing.txt"
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        reason = missing.read_text().strip() if missing.exists() else "no /usr/bin/chromium or chromedriver"
        pytest.skip(f"{reason} (scripts/ensure_chromium.sh installs them: `make test` runs it)")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e '.[test]')")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (*FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


def _text(driver, element_id: str) -> str:
    return driver.find_element("id", element_id).text


def _attr(driver, element_id: str, name: str) -> str:
    return driver.find_element("id", element_id).get_attribute(name) or ""


def test_console_page_drives_a_sim_job(tmp_path):
    profile = tempfile.mkdtemp(prefix="c16-chromium-")
    driver = _browser_or_skip(profile)
    config = sim_config(tmp_path, trajectory_s=40.0)
    console, base = start_console_process(config)
    try:
        driver.set_page_load_timeout(20)
        driver.get(f"{base}/?token={TOKEN}")
        wait_for(lambda: _text(driver, "state-name") == "NO JOB", 10, "the page to say NO JOB")

        driver.find_element("id", "btn-start").click()  # arms: motion needs a second click
        assert "Confirm" in _text(driver, "btn-start") and console.poll() is None
        assert http(base + "/api/status")[1]["runner"] is None  # nothing started by the first click
        driver.find_element("id", "btn-start").click()
        wait_for(lambda: _text(driver, "state-name") == "RUNNING", 120, "RUNNING on the page (a sim job starting; the first on a machine compiles the sim kernel)", 0.2)

        def strokes():
            return [_attr(driver, f"ro-cyl-{i}", "data-pos") for i in range(1, 7)]

        first = wait_for(lambda: all(strokes()) and strokes(), 10, "stroke readouts")
        first_plot = _attr(driver, "plot-stroke-1", "data-last")
        first_pose = _attr(driver, "platform-top", "data-pose")
        time.sleep(2.0)
        moved = strokes()
        assert moved != first, f"the stroke readouts did not change while the platform moves: {first}"
        assert _attr(driver, "plot-stroke-1", "data-last") != first_plot
        assert _attr(driver, "platform-top", "data-pose") not in ("", first_pose)
        SCREENSHOT.parent.mkdir(exist_ok=True)
        driver.save_screenshot(str(SCREENSHOT.with_name("console-running.png")))  # the page while the platform moves

        assert http(base + "/api/stop", "POST")[0] == 401
        assert http(base + "/api/stop", "POST", {"Authorization": "Bearer not-the-token-123"})[0] == 401
        foreign = {"Authorization": f"Bearer {TOKEN}", "Origin": "http://attacker.example"}
        assert http(base + "/api/stop", "POST", foreign)[0] == 403
        assert http(base + "/api/stop-now", "POST", foreign)[0] == 403
        assert http(base + "/api/status")[1]["state"] == "RUNNING"  # the refused requests changed nothing

        driver.find_element("id", "btn-stop").click()
        wait_for(lambda: _text(driver, "state-name") == "SAFE" and _attr(driver, "job-exit", "data-exit") == "0",
                 20, "SAFE and exit 0 on the page after Stop", 0.2)
        status = http(base + "/api/status")[1]
        assert status["state"] == "NO_JOB" and status["last_job"]["final_state"] == "SAFE"
        assert any(t["cause"] == "operator: stop (console)" for t in status["transitions"])
        assert "exit 0" in _text(driver, "state-sub")
        time.sleep(0.5)  # one more frame so the screenshot shows the final state
        driver.save_screenshot(str(SCREENSHOT))
        print(f"screenshot: {SCREENSHOT}")

        assert _attr(driver, "log-path", "value") == status["runner"]["log_path"]  # the finished run, offered to open
        driver.find_element("id", "btn-open-log").click()
        wait_for(lambda: _text(driver, "mode-tag") == "LOG", 10, "the run log open in the page")
        scrubbed = []
        for position in (150, 500, 850):  # scrub through the log: the cursor's readouts follow
            driver.execute_script("const s = document.getElementById('scroll'); s.value = arguments[0];"
                                  "s.dispatchEvent(new Event('input'));", position)
            time.sleep(0.3)
            scrubbed.append((_attr(driver, "ro-cyl-1", "data-pos"), _text(driver, "ro-tick")))
        assert len(set(scrubbed)) == 3, scrubbed
        assert "SAFE" in _text(driver, "transitions")  # the log's own transitions, from its state column
        errors = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        assert not errors, json.dumps(errors, indent=1)
    finally:
        driver.quit()
        stop_console_process(console, base)
        shutil.rmtree(profile, ignore_errors=True)


def _plotjuggler_messages(receiver: socket.socket) -> list[dict]:
    """Every datagram waiting on the PlotJuggler receiver, parsed."""
    messages = []
    receiver.setblocking(False)
    while True:
        try:
            messages.append(json.loads(receiver.recv(65536)))
        except BlockingIOError:
            return messages


def test_stop_now_from_the_page_ends_in_fault_and_triggers_the_scope(tmp_path):
    profile = tempfile.mkdtemp(prefix="c16-chromium-")
    driver = _browser_or_skip(profile)
    config = sim_config(tmp_path, trajectory_s=40.0)
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # stands in for PlotJuggler's UDP server
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    receiver.bind(("127.0.0.1", 0))
    console, base = start_console_process(config, "--plotjuggler", f"127.0.0.1:{receiver.getsockname()[1]}")
    try:
        driver.set_page_load_timeout(20)
        driver.get(f"{base}/?token={TOKEN}")
        wait_for(lambda: _text(driver, "state-name") == "NO JOB", 10, "the page to say NO JOB")
        bearer = {"Authorization": f"Bearer {TOKEN}"}
        assert http(base + "/api/start", "POST", bearer, {"confirm": "start"})[0] == 202  # as a script would
        wait_for(lambda: _text(driver, "state-name") == "RUNNING", 120, "RUNNING on the page", 0.2)
        driver.find_element("id", "trig-fault").click()  # arm: the scope freezes on the fault
        time.sleep(1.0)
        streamed = [m for m in _plotjuggler_messages(receiver) if m.get("state_name") == "RUNNING"]
        assert len(streamed) > 20, f"{len(streamed)} PlotJuggler rows while RUNNING"
        ticks = [m["tick"] for m in streamed]
        assert ticks == sorted(ticks) and len({round(m["pos_1"], 5) for m in streamed}) > 5  # the platform moves
        driver.find_element("id", "btn-stop-now").click()
        wait_for(lambda: _text(driver, "mode-tag") == "FROZEN", 10, "the fault trigger to freeze the plots", 0.1)
        wait_for(lambda: _text(driver, "state-name") == "FAULT" and _attr(driver, "job-exit", "data-exit") == "1",
                 20, "FAULT and exit 1 after Stop now", 0.2)
        assert "operator: stop now (console)" in _text(driver, "faults")
        status = http(base + "/api/status")[1]
        assert [f["fault"] for f in status["faults"]] == ["OPERATOR_STOP"]
        driver.save_screenshot(str(SCREENSHOT.with_name("console-stop-now.png")))
    finally:
        receiver.close()
        driver.quit()
        stop_console_process(console, base)
        shutil.rmtree(profile, ignore_errors=True)
