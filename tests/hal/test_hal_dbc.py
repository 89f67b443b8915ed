"""The DBC file matches the serial message set: same ids, same layouts, byte-identical encodings."""
from hypothesis import given
from hypothesis import strategies as st

from hal.dbc import BOARD_IDS, DBC_PATH, dbc_text, load_dbc, message_name
from hal.protocol import MESSAGES, MsgType, can_id, pack_body, split_can_id


def test_committed_dbc_is_the_generated_one():
    assert DBC_PATH.read_bytes().decode("utf-8") == dbc_text(), "run `python -m hal.dbc` and commit hal/boards.dbc"


def test_every_message_of_every_board_is_in_the_dbc_with_the_serial_layout():
    db = load_dbc()
    for board in BOARD_IDS:
        for mtype, spec in MESSAGES.items():
            msg = db.get_message_by_frame_id(can_id(board, mtype))
            assert msg.name == message_name(board, mtype)
            assert msg.length == spec.length
            layout = [(s.name, s.start, s.length, s.byte_order, s.is_signed) for s in msg.signals]
            assert layout == [(s.name, s.start, s.bits, "little_endian", False) for s in spec.signals]
            assert split_can_id(msg.frame_id) == (board, int(mtype))
    assert len(db.messages) == len(BOARD_IDS) * len(MESSAGES)


@given(st.sampled_from(list(MsgType)).flatmap(
    lambda t: st.tuples(st.just(t), st.fixed_dictionaries({s.name: st.integers(0, (1 << s.bits) - 1) for s in MESSAGES[t].signals}))
), st.sampled_from(list(BOARD_IDS)))
def test_cantools_encoding_equals_the_serial_body(msg, board):
    mtype, values = msg
    dbc_msg = load_dbc().get_message_by_frame_id(can_id(board, mtype))
    assert dbc_msg.encode(values, scaling=False) == pack_body(mtype, values)
    assert dbc_msg.decode(pack_body(mtype, values), scaling=False) == values


def test_can_ids_are_standard_and_one_range_per_board():
    ids = {board: {can_id(board, t) for t in MsgType} for board in BOARD_IDS}
    assert all(i < 0x800 for s in ids.values() for i in s)
    for board, own in ids.items():
        assert all((i >> 4) == (0x100 >> 4) + board for i in own)
