"""Frame encode/decode round trips, CRC, and resynchronisation after garbage (hypothesis)."""
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.protocol import (
    MESSAGES,
    SYNC,
    FrameDecoder,
    MsgType,
    ProtocolError,
    crc16,
    encode_frame,
    frame_length,
    pack_body,
    unpack_body,
)
import pytest


def message_values(mtype: MsgType):
    spec = MESSAGES[mtype]
    return st.fixed_dictionaries({s.name: st.integers(0, (1 << s.bits) - 1) for s in spec.signals})


any_message = st.sampled_from(list(MsgType)).flatmap(
    lambda t: st.tuples(st.integers(1, 15), st.just(t), message_values(t))
)


def test_crc_is_ccitt_false_check_value():
    assert crc16(b"123456789") == 0x29B1


def test_frame_layout_of_a_command():
    frame = encode_frame(2, MsgType.COMMAND, {"seq": 7, "dac0": 0x0800, "dac1": 0x0FFF, "dio_out": 3})
    assert frame[:4] == bytes((SYNC, 6, 2, 0x3))
    assert frame[4:10] == bytes((7, 0x00, 0x08, 0xFF, 0x0F, 3))
    assert int.from_bytes(frame[10:12], "little") == crc16(frame[1:10])
    assert len(frame) == frame_length(MsgType.COMMAND) == 12


@given(any_message)
def test_body_round_trip(msg):
    _board, mtype, values = msg
    assert unpack_body(mtype, pack_body(mtype, values)) == values


@given(any_message)
def test_frame_round_trip(msg):
    board, mtype, values = msg
    decoded = FrameDecoder().feed(encode_frame(board, mtype, values))
    assert [(m.board, m.type, m.values) for m in decoded] == [(board, mtype, values)]


def test_value_too_large_is_refused():
    with pytest.raises(ProtocolError):
        pack_body(MsgType.COMMAND, {"seq": 256, "dac0": 0, "dac1": 0, "dio_out": 0})


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.binary(max_size=24), any_message), min_size=1, max_size=8), st.binary(max_size=24), st.integers(1, 9))
def test_resync_after_random_garbage(chunks, tail, chunk_size):
    """Every frame after arbitrary garbage (SYNC bytes and false headers included) is recovered, in order."""
    stream = b"".join(garbage + encode_frame(*m) for garbage, m in chunks) + tail
    decoder = FrameDecoder()
    decoded = []
    for start in range(0, len(stream), chunk_size):  # arrives in pieces, as from a port
        decoded += decoder.feed(stream[start : start + chunk_size])
    assert [(m.board, m.type, m.values) for m in decoded] == [m for _g, m in chunks]


@given(any_message, st.integers(0, 1000), st.integers(0, 7))
def test_single_bit_error_is_caught_and_the_next_frame_survives(msg, where, bit):
    frame = bytearray(encode_frame(*msg))
    frame[1 + where % (len(frame) - 1)] ^= 1 << bit  # any byte after SYNC
    good = encode_frame(3, MsgType.CLEAR_FAULT, {"seq": 9})
    decoder = FrameDecoder()
    decoded = decoder.feed(bytes(frame) + good)
    assert [(m.board, m.type) for m in decoded] == [(3, MsgType.CLEAR_FAULT)]


def test_crc_errors_are_counted():
    frame = bytearray(encode_frame(1, MsgType.FEEDBACK, {"seq": 1, "adc0": 5, "adc1": 6, "dio_in": 4, "status": 0, "time_100us": 9}))
    frame[6] ^= 0x10
    decoder = FrameDecoder()
    assert decoder.feed(bytes(frame)) == []
    assert decoder.crc_errors == 1


def test_every_body_fits_a_classic_can_frame():
    assert all(1 <= spec.length <= 8 for spec in MESSAGES.values())


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=64), max_size=20))
def test_arbitrary_bytes_never_raise_and_only_yield_valid_messages(chunks):
    decoder = FrameDecoder()
    for chunk in chunks:
        for msg in decoder.feed(chunk):
            assert msg.type in MESSAGES and pack_body(msg.type, msg.values)  # a decodable, re-encodable body
    assert len(decoder.buffer) < frame_length(MsgType.FEEDBACK)  # never holds more than one frame's worth
