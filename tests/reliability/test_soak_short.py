"""The soak bench shortened to 30 s (the CI version of bench/soak.py): no exception, no unexplained fault, noise counted."""
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SECONDS = 30


def test_thirty_second_soak(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "soak.py"), "--seconds", str(SECONDS), "--figure", ""],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=SECONDS + 150)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    context = proc.stdout[-3000:] + "\n--- stderr:\n" + proc.stderr[-3000:]
    assert result["exceptions"] == [], context
    assert result["unexplained_faults"] == [], context
    assert result["ok"] and proc.returncode == 0, context
    assert result["ticks"] >= 0.9 * SECONDS * 100 - 10 * len(result["explained_faults"]), context  # it really ran for the time
    assert isinstance(result["overruns"], int)
    sent = sum(b["frames_sent"] for b in result["link"].values())
    crc = sum(b["crc_errors"] for b in result["link"].values())
    misses = sum(b["misses"] for b in result["link"].values())
    assert 0.004 * sent < crc < 0.03 * sent, (crc, sent)  # about 1 % of the replies, each counted
    assert misses > crc  # drops on top of the damaged replies
    assert result["rss_start_kb"] > 0 and result["rss_end_kb"] > 0
    assert abs(result["rss_growth_after_warmup_kb"]) < 32 * 1024, "host memory grew by more than 32 MB in 30 s"
