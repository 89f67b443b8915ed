"""The exports read back with each format's own reader (mcap, scipy.io.loadmat, pyarrow, polars, duckdb), not ours."""
import json
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from controller.safety import FaultFlag, State
from hal.backend import BoardStatus, LinkError
from rig.config import load_config
from runlog.metadata import from_config
from runlog.schema import COLUMN_INDEX, SEGMENTS, TICK_COLUMNS, UNITS
from runlog.writer import RunLogWriter

ROOT = Path(__file__).resolve().parents[2]
SIM_DEMO = ROOT / "tests" / "logs" / "sim-demo.arrows"  # written before the value tables were recorded
N_TICKS, FAULT_TICK = 300, 200


def faulted_rows() -> np.ndarray:
    """A run INIT -> READY -> RUNNING (approach, then main) -> FAULT (COMMS: board 2 missed, board 3 latched)."""
    rows = np.zeros((N_TICKS, len(TICK_COLUMNS)))
    k = np.arange(N_TICKS)
    col = COLUMN_INDEX
    rows[:, col["t"]], rows[:, col["tick"]] = k / 100.0, k
    rows[:, col["state"]] = np.select([k < 5, k < 10, k < FAULT_TICK], [State.INIT, State.READY, State.RUNNING], State.FAULT)
    rows[:, col["segment"]] = np.select([k < 10, k < 50, k < FAULT_TICK], [0, SEGMENTS["approach"], SEGMENTS["main"]], 0)
    rows[FAULT_TICK:, col["fault_flags"]] = FaultFlag.COMMS
    rows[FAULT_TICK, col["link_2"]] = LinkError.MISS
    rows[FAULT_TICK:, col["status_3"]] = BoardStatus.FAULT_LATCHED
    for c in range(1, 7):
        rows[:, col[f"ref_{c}"]] = 0.15 + 0.01 * np.sin(2 * np.pi * k / 100.0 + c)
        rows[:, col[f"pos_{c}"]] = rows[:, col[f"ref_{c}"]] - 0.001 * c
        rows[:, col[f"u_{c}"]] = 0.5 * np.cos(2 * np.pi * k / 100.0 + c)
    rows[:, col["pose_d_w"]] = 0.005 * np.sin(2 * np.pi * k / 100.0)
    return rows


@pytest.fixture(scope="module")
def faulted(tmp_path_factory):
    """(path, rows) of a run log written by the real writer with a real config's metadata."""
    directory = tmp_path_factory.mktemp("runs")
    rows = faulted_rows()
    writer = RunLogWriter(directory, from_config(load_config(ROOT / "config" / "sim.toml"), controller="p"))
    for row in rows:
        writer.append(row)
    return writer.close(), rows


def export(log, tmp_path, option, name) -> Path:
    out = tmp_path / name
    assert main(["export", str(log), f"--{option}", str(out)]) == 0
    return out


# --- the run log itself ---------------------------------------------------------------------------

def test_new_log_carries_value_tables_of_its_coded_columns(faulted):
    import pyarrow as pa

    with pa.OSFile(str(faulted[0]), "rb") as f:  # a closed log is an IPC file (runlog.ipc_file)
        meta = json.loads(pa.ipc.open_file(f).schema.metadata[b"platformd"])
    tables = meta["value_tables"]
    assert tables["state"] == {"kind": "enum", "columns": ["state"], "values": {str(s.value): s.name for s in State}}
    assert tables["fault_flags"]["kind"] == "bits" and tables["fault_flags"]["values"]["2"] == "COMMS"
    assert {str(f.value): f.name for f in FaultFlag} == tables["fault_flags"]["values"]
    assert tables["segment"]["values"] == {"0": "none", "1": "approach", "2": "main", "3": "home"}
    assert tables["link"]["columns"] == ["link_1", "link_2", "link_3"] and tables["link"]["values"]["1"] == "MISS"
    assert tables["status"]["values"]["2"] == "FAULT_LATCHED" and tables["dio_in"]["values"]["1"] == "ESTOP"


def test_finished_log_scans_through_duckdb_without_a_full_read(faulted):
    """DuckDB scans the IPC file as a pyarrow dataset, batch by batch with the filter pushed down (never read whole)."""
    import duckdb
    import pyarrow.dataset as ds

    batches = ds.dataset(faulted[0], format="ipc")  # noqa: F841 - DuckDB finds it by name
    running, last_pos = duckdb.sql("SELECT count(*), max(pos_1) FROM batches WHERE state = 2").fetchall()[0]
    rows = faulted[1]
    assert running == FAULT_TICK - 10
    assert last_pos == rows[10:FAULT_TICK, COLUMN_INDEX["pos_1"]].max()


# --- Parquet: polars and DuckDB scan it lazily ---------------------------------------------------

def test_parquet_scans_lazily_in_polars_and_duckdb_with_units_and_tables(faulted, tmp_path):
    import duckdb
    import polars as pl
    import pyarrow.parquet as pq

    log, rows = faulted
    out = export(log, tmp_path, "parquet", "run.parquet")
    lazy = pl.scan_parquet(out).filter(pl.col("state") == State.FAULT).select(pl.len(), pl.col("fault_flags").max())
    assert isinstance(lazy, pl.LazyFrame)
    assert lazy.collect().row(0) == (N_TICKS - FAULT_TICK, float(FaultFlag.COMMS))
    assert pl.scan_parquet(out).select(pl.len()).collect().item() == N_TICKS
    main_rows, mean_u3 = duckdb.sql(f"SELECT count(*), avg(u_3) FROM read_parquet('{out}') WHERE segment = 2").fetchall()[0]
    assert main_rows == FAULT_TICK - 50
    assert mean_u3 == pytest.approx(rows[50:FAULT_TICK, COLUMN_INDEX["u_3"]].mean(), abs=1e-12)
    schema = pq.read_schema(out)
    assert schema.names == TICK_COLUMNS
    assert schema.field("pos_4").metadata[b"unit"] == b"m" and schema.field("u_1").metadata[b"unit"] == b"V"
    assert all(schema.field(n).metadata[b"unit"].decode() == UNITS[n] for n in TICK_COLUMNS)
    state = schema.field("state").metadata
    assert state[b"kind"] == b"enum" and json.loads(state[b"values"])["5"] == "FAULT"
    assert json.loads(schema.field("fault_flags").metadata[b"values"])["512"] == "LIMIT_SWITCH"
    assert b"values" not in schema.field("pos_1").metadata


# --- MCAP: the mcap package's reader -------------------------------------------------------------

def read_mcap(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(channel.topic, schema, message.log_time, json.loads(message.data))
                    for schema, channel, message in reader.iter_messages(log_time_order=True)]
        metadata = {record.name: record.metadata for record in reader.iter_metadata()}
    return summary, messages, metadata


def on(messages, topic):
    return [(log_time, data) for t, _, log_time, data in messages if t == topic]


def test_mcap_topics_schemas_times_and_values(faulted, tmp_path):
    log, rows = faulted
    summary, messages, metadata = read_mcap(export(log, tmp_path, "mcap", "run.mcap"))
    topics = {channel.topic: channel for channel in summary.channels.values()}
    assert {"/strokes", "/commands", "/pose", "/state", "/faults", "/log"} <= set(topics)
    for channel in topics.values():
        assert channel.message_encoding == "json"
        assert summary.schemas[channel.schema_id].encoding == "jsonschema"
    for _, schema, _, data in messages:  # every message has exactly the properties its schema names
        assert set(data) == set(json.loads(schema.data)["properties"]), schema.name
    strokes = on(messages, "/strokes")
    assert len(strokes) == len(on(messages, "/commands")) == len(on(messages, "/state")) == N_TICKS
    meta = json.loads(metadata["platformd"]["run_metadata"])
    start_ns = int(round(datetime.fromisoformat(meta["start_time_utc"]).timestamp() * 1e6)) * 1000
    assert [t for t, _ in strokes] == [start_ns + round(k * 1e7) for k in range(N_TICKS)]
    k = 123
    assert strokes[k][1]["pos_m"] == rows[k, [COLUMN_INDEX[f"pos_{c}"] for c in range(1, 7)]].tolist()
    assert strokes[k][1]["ref_m"][2] == rows[k, COLUMN_INDEX["ref_3"]]
    assert on(messages, "/commands")[k][1]["u_v"][5] == rows[k, COLUMN_INDEX["u_6"]]
    assert on(messages, "/pose")[k][1]["desired"]["w_m"] == rows[k, COLUMN_INDEX["pose_d_w"]]
    assert json.loads(metadata["platformd"]["value_tables"])["state"]["values"]["2"] == "RUNNING"


def test_mcap_state_and_faults_by_name(faulted, tmp_path):
    summary, messages, _ = read_mcap(export(faulted[0], tmp_path, "mcap", "run.mcap"))
    states = [data for _, data in on(messages, "/state")]
    assert [states[k]["state_name"] for k in (0, 4, 5, 9, 10)] == ["INIT", "INIT", "READY", "READY", "RUNNING"]
    assert (states[20]["segment"], states[20]["segment_name"]) == (1, "approach")
    assert (states[FAULT_TICK]["state_name"], states[FAULT_TICK]["segment_name"]) == ("FAULT", "none")
    faults = on(messages, "/faults")
    assert len(faults) == 1
    fault = faults[0][1]
    assert (fault["tick"], fault["flags"], fault["new"], fault["fault_flags"]) == (FAULT_TICK, ["COMMS"], ["COMMS"], 2)
    assert "board 2: link MISS" in fault["cause"] and "board 3: status FAULT_LATCHED" in fault["cause"]
    lines = [data["message"] for _, data in on(messages, "/log")]
    assert lines[:3] == ["tick 0: start -> INIT", "tick 5: INIT -> READY", "tick 10: READY -> RUNNING"]
    assert any(line.startswith(f"tick {FAULT_TICK}: fault COMMS: board 2: link MISS") for line in lines)


def _without_value_tables(source: Path, out: Path) -> Path:
    """A copy of a run log whose metadata has no value tables, as logs written before 2026-12-18 have."""
    import pyarrow as pa

    reader = pa.ipc.open_stream(source)
    meta = json.loads(reader.schema.metadata[b"platformd"])
    del meta["value_tables"]
    schema = reader.schema.with_metadata({b"platformd": json.dumps(meta).encode()})
    with pa.OSFile(str(out), "wb") as sink, pa.ipc.new_stream(sink, schema) as writer:
        for batch in reader:
            writer.write_batch(batch)
    return out


def test_mcap_of_a_log_without_tables_measures_the_pose(tmp_path):
    """A log older than the value tables (today's are used) that carries its config (pose by FK)."""
    from runlog.reader import read_log

    old_log = _without_value_tables(SIM_DEMO, tmp_path / "old-demo.arrows")
    log = read_log(old_log)
    assert "value_tables" not in log.metadata
    _, messages, metadata = read_mcap(export(old_log, tmp_path, "mcap", "demo.mcap"))
    assert [d["state_name"] for _, d in on(messages, "/state")][-1] == "SAFE"
    assert "value_tables" in json.loads(metadata["platformd"]["run_metadata"])
    poses = [d for _, d in on(messages, "/pose")]
    assert len(poses) == log.n_ticks
    moving = [p for p in poses if p["desired"]["w_m"] is not None and abs(p["desired"]["w_m"]) > 0.01]
    assert moving, "the demo moves the platform in heave"
    for pose in moving:  # the measured pose follows the desired one within the tracking error
        assert abs(pose["measured"]["w_m"] - pose["desired"]["w_m"]) < 0.005
    frames = [d for _, d in on(messages, "/pose/desired")]
    assert len(frames) == int(np.isfinite(log.column("pose_d_alpha")).sum())
    turned = max(frames, key=lambda f: abs(f["pose"]["orientation"]["x"]))
    k = int(np.flatnonzero(np.isfinite(log.column("pose_d_alpha")))[frames.index(turned)])
    angles = [log.column(f"pose_d_{a}")[k] for a in ("alpha", "beta", "gamma")]
    q = turned["pose"]["orientation"]
    assert abs(angles[0]) > 0.01 and sum(v * v for v in q.values()) == pytest.approx(1.0)
    from scipy.spatial.transform import Rotation

    from rig.kinematics import rotation
    as_matrix = Rotation.from_quat([q["x"], q["y"], q["z"], q["w"]]).as_matrix()  # the quaternion Foxglove draws
    assert np.allclose(as_matrix, rotation(*angles), atol=1e-12)


# --- MATLAB: scipy.io.loadmat ---------------------------------------------------------------------

def test_mat_structs_units_enums_and_values(faulted, tmp_path):
    import scipy.io

    log, rows = faulted
    mat = scipy.io.loadmat(export(log, tmp_path, "mat", "run.mat"), simplify_cells=True)
    pos = mat["strokes"]["pos_m"]
    assert pos.shape == (N_TICKS, 6)
    assert np.array_equal(pos[:, 3], rows[:, COLUMN_INDEX["pos_4"]])
    assert np.array_equal(mat["commands"]["u_V"][:, 0], rows[:, COLUMN_INDEX["u_1"]])
    assert np.array_equal(mat["time"]["t_s"], rows[:, COLUMN_INDEX["t"]])
    assert np.array_equal(mat["state"]["state"], rows[:, COLUMN_INDEX["state"]])
    assert mat["boards"]["link"].shape == (N_TICKS, 3) and mat["boards"]["link"][FAULT_TICK, 1] == LinkError.MISS
    comms = mat["state"]["faults"]["COMMS"].astype(bool)
    assert not comms[:FAULT_TICK].any() and comms[FAULT_TICK:].all() and not mat["state"]["faults"]["ESTOP"].any()
    assert mat["units"]["strokes"]["pos_m"] == "m" and mat["units"]["commands"]["u_V"] == "V"
    assert mat["units"]["time"]["t_s"] == "s"
    state = mat["enums"]["state"]
    assert state["kind"] == "enum" and list(state["name"]) == [s.name for s in State]
    assert list(state["value"]) == [float(s.value) for s in State]
    flags = mat["enums"]["fault_flags"]
    assert flags["kind"] == "bits" and dict(zip(flags["value"], flags["name"]))[2.0] == "COMMS"
    assert mat["meta"]["rate_hz"] == 100.0 and mat["meta"]["controller"] == "p"
    assert json.loads(mat["meta"]["metadata_json"])["rig_name"] == mat["meta"]["rig_name"]


# --- CSV: polars reads it; the units line --------------------------------------------------------

def test_csv_has_units_line_and_coded_columns(faulted, tmp_path):
    import polars as pl

    log, rows = faulted
    out = export(log, tmp_path, "csv", "run.csv")
    lines = out.read_text().splitlines()
    header_index = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    header = lines[header_index].split(",")
    units_line = next(line for line in lines[:header_index] if line.startswith("# units: "))
    units = units_line[len("# units: "):].split(",")
    assert len(units) == len(header)
    assert dict(zip(header, units)) == {**{"t": "s", "state": "enum", "fault_flags": "bits", "segment": "enum"},
                                        **{f"{p}_{c}": u for p, u in (("ref", "m"), ("pos", "m"), ("u", "V"))
                                           for c in range(1, 7)}}
    assert "# values_state: 0=INIT 1=READY 2=RUNNING 3=STOPPING 4=SAFE 5=FAULT" in lines
    assert any(line.startswith("# bits_fault_flags: 1=ESTOP 2=COMMS ") for line in lines)
    frame = pl.read_csv(out, comment_prefix="#")
    assert frame.columns == header and frame.height == N_TICKS
    assert frame["fault_flags"].to_list() == rows[:, COLUMN_INDEX["fault_flags"]].tolist()
    assert frame["pos_2"].to_list() == rows[:, COLUMN_INDEX["pos_2"]].tolist()


def test_csv_units_line_is_checked_and_old_files_still_load(tmp_path):
    from runlog.reader import LogError, read_log

    body = "t,ref_1,pos_1,u_1,state\n0.0,0.1,0.1,0.0,2\n0.01,0.1,0.1,0.0,2\n"
    old = tmp_path / "old.csv"
    old.write_text("# rate_hz: 100\n" + body)
    assert read_log(old).columns == ["t", "ref_1", "pos_1", "u_1"]  # without a units line: as before
    new = tmp_path / "new.csv"
    new.write_text("# rate_hz: 100\n# values_state: 2=RUNNING\n# units: s,m,m,V,enum\n" + body)
    log = read_log(new)
    assert log.column("state").tolist() == [2.0, 2.0] and log.metadata["units"]["pos_1"] == "m"
    assert log.metadata["value_tables"]["state"]["values"] == {"2": "RUNNING"}
    bad = tmp_path / "mm.csv"
    bad.write_text("# rate_hz: 100\n# units: s,m,mm,V,enum\n" + body)
    with pytest.raises(LogError, match="takes pos_1 in m") as caught:
        read_log(bad)
    assert (caught.value.line, caught.value.column) == (2, "pos_1")
    short = tmp_path / "short.csv"
    short.write_text("# units: s,m\n" + body)
    with pytest.raises(LogError, match="2 entries for the 5 columns") as caught:
        read_log(short)
    assert caught.value.line == 1


def test_export_refuses_wrong_suffix_and_existing_output_before_writing(faulted, tmp_path, capsys):
    mcap, mat = tmp_path / "a.mcap", tmp_path / "a.txt"
    assert main(["export", str(faulted[0]), "--mcap", str(mcap), "--mat", str(mat)]) == 2
    assert "unknown file type '.txt'" in capsys.readouterr().err and not mcap.exists()
    mcap.write_text("keep")
    assert main(["export", str(faulted[0]), "--mcap", str(mcap)]) == 2
    assert "--force" in capsys.readouterr().err and mcap.read_text() == "keep"
    assert main(["export", str(faulted[0]), "--mcap", str(mcap), "--force"]) == 0 and mcap.read_bytes()[:8] != b"keep"


def test_batch_forward_kinematics_matches_the_one_pose_solver():
    from rig.kinematics import Geometry, forward, inverse
    from runlog.export_mcap import batch_forward

    geom = Geometry.from_config(load_config(ROOT / "config" / "sim.toml"))
    rng = np.random.default_rng(3)
    poses = rng.uniform(-1, 1, (50, 6)) * [0.05, 0.05, 0.05, 0.05, 0.05, 0.05]
    lengths = inverse(geom, poses)
    lengths[7] = 100.0  # unreachable: no pose
    solved = batch_forward(geom, lengths)
    assert np.isnan(solved[7]).all() and np.isfinite(np.delete(solved, 7, axis=0)).all()
    for k in (0, 13, 49):
        assert np.allclose(solved[k], forward(geom, lengths[k]).pose, atol=1e-8)
        assert np.allclose(solved[k], poses[k], atol=1e-8)


@pytest.mark.parametrize("name", ["sim-demo", "hil-serial", "hil-can", "identify-tsp"])
def test_every_committed_log_exports_to_all_four_formats(name, tmp_path, capsys):
    """The sim, HIL serial and HIL CAN runs (and the identification run) in one export call, read back."""
    import polars as pl
    import scipy.io

    from runlog.reader import read_log

    source = ROOT / "tests" / "logs" / f"{name}.arrows"
    log = read_log(source)
    outs = {fmt: tmp_path / f"out.{fmt}" for fmt in ("csv", "parquet", "mcap", "mat")}
    assert main(["export", str(source), *[a for fmt, out in outs.items() for a in (f"--{fmt}", str(out))]]) == 0
    assert capsys.readouterr().out.splitlines() == [f"{fmt}: {out}" for fmt, out in outs.items()]
    _, messages, _ = read_mcap(outs["mcap"])
    states = [d["state_name"] for _, d in on(messages, "/state")]
    assert states == [State(int(s)).name for s in log.column("state")]
    assert [d["pos_m"][0] for _, d in on(messages, "/strokes")] == log.pos(1).tolist()
    assert np.array_equal(scipy.io.loadmat(outs["mat"], simplify_cells=True)["commands"]["u_V"][:, 5], log.u(6))
    assert pl.scan_parquet(outs["parquet"]).select(pl.col("u_6")).collect()["u_6"].to_list() == log.u(6).tolist()
    assert pl.read_csv(outs["csv"], comment_prefix="#")["state"].to_list() == log.column("state").tolist()
