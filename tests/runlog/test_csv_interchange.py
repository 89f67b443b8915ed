"""CSV interchange: exact export/import round trip, and every bad-CSV case gives its line/column error (exit 2)."""
import numpy as np
import pytest

from controller.cli import main
from runlog.csvlog import read_csv, write_csv
from runlog.reader import LogError, read_log
from runlog.schema import COLUMN_INDEX, TICK_COLUMNS
from runlog.writer import RunLogWriter

GOOD = """# format: platform-log-csv/1
# rate_hz: 100
# controller: p
# kp_v_per_m: 25
# signal: scm
# scm_period_samples: 400
t,ref_1,pos_1,u_1,ref_3,pos_3,u_3,note
0.00,0.100,0.101,-0.025,0.2,0.2,0.0,a
0.01,0.110,0.105,0.125,0.2,0.2,0.0,b
0.02,0.120,0.112,0.2,0.2,0.2,0.0,c
0.03,0.130,0.121,0.225,0.2,0.2,0.0,d
"""


def write(tmp_path, text, name="log.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def edited(old, new, count=1):
    assert old in GOOD
    return GOOD.replace(old, new, count)


def test_good_csv_reads_with_subset_of_cylinders_and_extra_columns_ignored(tmp_path):
    log = read_log(write(tmp_path, GOOD))
    assert log.cylinders == [1, 3] and "note" not in log.columns
    assert (log.rate_hz, log.controller, log.kp_v_per_m, log.command_delay_ticks) == (100.0, "p", 25.0, 1)
    assert log.metadata["signal"] == "scm" and log.metadata["scm_period_samples"] == 400
    assert np.array_equal(log.pos(1), [0.101, 0.105, 0.112, 0.121])


def test_rate_is_inferred_when_not_stated(tmp_path):
    log = read_csv(write(tmp_path, edited("# rate_hz: 100\n", "")))
    assert log.rate_hz == pytest.approx(100.0) and log.metadata["rate_hz_inferred"]


def test_run_log_to_csv_and_back_is_bit_exact(tmp_path):
    rng = np.random.default_rng(7)
    n = 321
    rows = np.zeros((n, len(TICK_COLUMNS)))
    rows[:, 0] = np.arange(n) / 100.0
    for c in range(1, 7):
        rows[:, COLUMN_INDEX[f"ref_{c}"]] = rng.uniform(0, 0.3, n)
        rows[:, COLUMN_INDEX[f"pos_{c}"]] = rng.uniform(0, 0.3, n) * 10.0 ** rng.integers(-9, 1, n)
        rows[:, COLUMN_INDEX[f"u_{c}"]] = rng.uniform(-10, 10, n)
    writer = RunLogWriter(tmp_path / "runs", {"rate_hz": 100.0, "controller": "p", "kp_v_per_m": 25.0 / 3,
                                               "signal": "scm", "scm_period_samples": 400, "scm_lead_in_samples": 50})
    for row in rows:
        writer.append(row)
    log = read_log(writer.close())
    back = read_log(write_csv(log, tmp_path / "out.csv"))
    assert back.cylinders == log.cylinders
    for name in back.columns:
        assert np.array_equal(back.column(name), log.column(name)), name
    assert (back.rate_hz, back.controller, back.kp_v_per_m, back.command_delay_ticks) == (100.0, "p", 25.0 / 3, 1)
    assert (back.metadata["signal"], back.metadata["scm_period_samples"], back.metadata["scm_lead_in_samples"]) == ("scm", 400, 50)
    again = write_csv(back, tmp_path / "again.csv")
    assert again.read_text() == (tmp_path / "out.csv").read_text()


def test_export_command_writes_the_csv(tmp_path, capsys):
    source = write(tmp_path, GOOD)
    assert main(["export", str(source), "--csv", str(tmp_path / "out.csv")]) == 0
    assert np.array_equal(read_csv(tmp_path / "out.csv").u(1), read_csv(source).u(1))


BAD = {
    "missing pos column": (edited("t,ref_1,pos_1,u_1", "t,ref_1,pos_x,u_1"), 7, "pos_1", "missing column pos_1"),
    "missing t": (edited("t,ref_1", "time,ref_1"), 7, "t", "missing column t"),
    "no cylinder": (edited("t,ref_1,pos_1,u_1,ref_3,pos_3,u_3", "t,a,b,c,d,e,f"), 7, "ref_1", "no cylinder has"),
    "time backwards": (edited("0.02,0.120", "0.005,0.120"), 10, "t", "not increasing"),
    "time irregular": (edited("0.03,0.130", "0.04,0.130"), 11, "t", "irregular time"),
    "time in ms": (GOOD.replace("\n0.0", "\n").replace("\n1,", "\n10,").replace("\n2,", "\n20,").replace("\n3,", "\n30,")
                   .replace("\n.00,", "\n0,"), 9, "t", "milliseconds"),
    "NaN": (edited("0.112", "nan"), 10, "pos_1", "not a finite number"),
    "empty field": (edited("0.112", ""), 10, "pos_1", "not a number"),
    "text": (edited("0.225", "abc"), 11, "u_1", "not a number: 'abc'"),
    "mm in metre column": (edited("0.105", "105.0"), 9, "pos_1", "millimetres"),
    "mV in volt column": (edited("0.125", "125.0"), 9, "u_1", "millivolts"),
    "field count": (edited(",b\n", ",b,extra\n"), 9, None, "expected 8 fields"),
    "format": (edited("platform-log-csv/1", "platform-log-csv/9"), 1, None, "format is"),
    "p without kp": (edited("# kp_v_per_m: 25\n", ""), 3, None, "no '# kp_v_per_m"),
    "controller": (edited("# controller: p", "# controller: fuzzy"), 3, None, "controller must be"),
    "bad rate": (edited("# rate_hz: 100", "# rate_hz: fast"), 2, None, "rate_hz must be a positive number"),
    "one row": ("t,ref_1,pos_1,u_1\n0,0,0,0\n", 2, None, "at least 2 data rows"),
    "semicolons": ("t;ref_1;pos_1;u_1\n0;0,1;0,1;0\n0,01;0,1;0,1;0\n", 1, None, "separated by semicolons"),
    "tabs": ("t\tref_1\tpos_1\tu_1\n0\t0.1\t0.1\t0\n0.01\t0.1\t0.1\t0\n", 1, None, "separated by tabs"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_csv_names_line_and_column(tmp_path, case):
    text, line, column, message = BAD[case]
    with pytest.raises(LogError, match=message) as caught:
        read_log(write(tmp_path, text))
    assert (caught.value.line, caught.value.column) == (line, column)
    assert f"line {line}" in str(caught.value) and "log.csv" in str(caught.value)


def test_a_byte_order_mark_before_the_header_is_read_past(tmp_path):
    """Spreadsheets and Windows tools write a UTF-8 byte-order mark; before, it made the header's first name
    '\ufefft' and the file was refused for a missing column t."""
    bare = GOOD[GOOD.index("t,ref_1"):]
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + bare.replace("\n", "\r\n").encode())
    log = read_csv(path)
    assert log.cylinders == [1, 3] and np.allclose(log.pos(1), [0.101, 0.105, 0.112, 0.121])


def test_bad_csv_exits_2_without_traceback(tmp_path, capsys):
    bad = write(tmp_path, edited("0.112", "nan"))
    assert main(["export", str(bad), "--csv", str(tmp_path / "out.csv")]) == 2
    err = capsys.readouterr().err
    assert "line 10, column pos_1" in err and "Traceback" not in err
