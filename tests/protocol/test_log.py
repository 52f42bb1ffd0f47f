"""Log service codecs: hand-built vectors (struct, from the facts-doc layouts), cflib's own
TOC parser / block builder / data unpacker as independent references, round trips, fuzz."""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import pytest
from cflib.crazyflie.log import LogConfig, LogTocElement
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import log
from protocol.crtp import CrtpPacket
from protocol.errors import DecodeError, LengthError, RangeError, TruncatedError

# ---- TOC ----


def test_toc_requests_vectors() -> None:
    assert log.LogTocInfoRequest().encode() == b"\x03"
    assert log.LogTocItemRequest(0x0102).encode() == b"\x02\x02\x01"
    assert log.decode_toc_request(bytes.fromhex("03")) == log.LogTocInfoRequest()
    assert log.decode_toc_request(bytes.fromhex("020500")) == log.LogTocItemRequest(5)
    # what cflib sends for item 300: header 5C, data 02 2C 01
    pkt = CrtpPacket.decode(bytes.fromhex("5c022c01"))
    assert log.decode_request(pkt) == log.LogTocItemRequest(300)


def test_toc_info_reply_vector() -> None:
    raw = bytes.fromhex("032a00785634121080")  # 42 vars, crc, 16 blocks, 128 ops
    info = log.decode_toc_reply(raw)
    assert info == log.LogTocInfo(count=42, crc=0x12345678, max_blocks=16, max_ops=128)
    assert info.encode() == raw
    # cflib parses info as '<HI' from payload[1:7]
    assert struct.unpack("<HI", raw[1:7]) == (42, 0x12345678)


def test_toc_item_reply_real_vector() -> None:
    # firmware reply to GET_ITEM_V2 for id 7 = float stateEstimate.x
    raw = b"\x02\x07\x00\x07stateEstimate\x00x\x00"
    assert len(raw) == 6 + len("stateEstimate") + len("x")
    item = log.decode_toc_reply(raw)
    assert item == log.LogTocItem(7, log.LogType.FLOAT, "stateEstimate", "x")
    assert item.encode() == raw
    # cflib's element parser (given payload after cmd and id) reads the same thing
    el = LogTocElement(7, raw[3:])
    assert (el.group, el.name, el.ctype) == ("stateEstimate", "x", "float")


def test_toc_out_of_range_is_one_byte() -> None:
    assert log.decode_toc_reply(b"\x02") == log.LogTocOutOfRange()
    assert log.LogTocOutOfRange().encode() == b"\x02"


@pytest.mark.parametrize(
    "raw, err, field",
    [
        (b"", TruncatedError, "command"),
        (b"\x09", RangeError, "command"),
        (b"\x03\x01\x00", TruncatedError, "toc_info"),
        (b"\x02\x07\x00\x09g\x00n\x00", RangeError, "type"),  # type 9 unknown
        (b"\x02\x07\x00\x07g\x00n", TruncatedError, "name"),
        (b"\x02\x07\x00\x07g", TruncatedError, "group"),
        (b"\x02\x07\x00\x07g\x00n\x00x", LengthError, "name"),
        (b"\x02\x07\x00\x07\x00n\x00", RangeError, "group"),
        (b"\x02\x07\x00\x07g\x00\xff\x00", RangeError, "name"),
    ],
)
def test_toc_reply_errors(raw: bytes, err: type, field: str) -> None:
    with pytest.raises(err) as e:
        log.decode_toc_reply(raw)
    assert e.value.field == field


def test_toc_item_encoder_refuses() -> None:
    with pytest.raises(ValueError):
        log.LogTocItem(1, 7, "g" * 20, "n" * 10).encode()  # 36 bytes
    with pytest.raises(ValueError):
        log.LogTocItem(1, 9, "g", "n").encode()
    with pytest.raises(ValueError):
        log.LogTocItem(1, 7, "g\x00", "n").encode()
    with pytest.raises(ValueError):
        log.LogTocItem(70000, 7, "g", "n").encode()


# ---- control ----


class _FakeToc:
    def __init__(self, ids: dict[str, int]) -> None:
        self.ids = ids

    def get_element_id(self, name: str) -> int:
        return self.ids[name]


def _cflib_create_packets(variables: list[tuple[str, str]], ids: dict[str, int]) -> list[bytes]:
    """Let cflib's LogConfig build its CREATE/APPEND packets against a fake Crazyflie."""
    sent: list[bytes] = []
    cf = SimpleNamespace(
        log=SimpleNamespace(log_blocks=[], toc=_FakeToc(ids)),
        send_packet=lambda pk, expected_reply=None: sent.append(
            bytes((pk.header,)) + bytes(pk.data)
        ),
    )
    lc = LogConfig("test", 100)
    for name, fetch in variables:
        lc.add_variable(name, fetch)
    lc.cf = cf
    lc.id = 1
    lc.useV2 = True
    lc.create()
    return sent


def test_create_block_matches_cflib() -> None:
    sent = _cflib_create_packets(
        [("stateEstimate.x", "float"), ("pm.vbat", "FP16"), ("radio.rssi", "uint8_t")],
        {"stateEstimate.x": 0x0103, "pm.vbat": 7, "radio.rssi": 300},
    )
    assert len(sent) == 1
    pkt = CrtpPacket.decode(sent[0])
    assert (pkt.port, pkt.channel) == (5, 1)
    # hand-written: cmd 6, block 1, then [fetch|stored<<4][id u16] per variable
    assert pkt.data == bytes.fromhex("0601770301880700112c01")
    req = log.decode_request(pkt)
    assert req == log.LogCreateBlock(
        1,
        (
            log.LogBlockEntry(0x0103, 7, 7),
            log.LogBlockEntry(7, 8, 8),
            log.LogBlockEntry(300, 1, 1),
        ),
    )
    assert req.encode() == pkt.data


def test_cflib_splits_ten_vars_into_create_and_append() -> None:
    names = [(f"g.v{i}", "uint8_t") for i in range(10)]
    sent = _cflib_create_packets(names, {n: i for i, (n, _) in enumerate(names)})
    # cflib's full CREATE carries a dangling type byte for the 10th variable (30 bytes);
    # the firmware reads (30 - 2) // 3 = 9 entries, and so must we.
    assert len(CrtpPacket.decode(sent[0]).data) == 30
    decoded = [log.decode_control_request(CrtpPacket.decode(s).data) for s in sent]
    assert len(decoded[0].entries) == 9
    assert isinstance(decoded[0], log.LogCreateBlock)
    assert all(isinstance(d, log.LogAppendBlock) for d in decoded[1:])
    ids = [e.var_id for d in decoded for e in d.entries]
    assert sorted(set(ids)) == list(range(10))


@pytest.mark.parametrize(
    "raw, msg",
    [
        ("05", log.LogReset()),
        ("0201", log.LogDeleteBlock(1)),
        ("03010a", log.LogStartBlock(1, 10)),
        ("0401", log.LogStopBlock(1)),
        ("08026400", log.LogStartBlockV2(2, 100)),
        ("0603", log.LogCreateBlock(3, ())),
        ("0703770500", log.LogAppendBlock(3, (log.LogBlockEntry(5, 7, 7),))),
    ],
)
def test_control_request_vectors(raw: str, msg: object) -> None:
    data = bytes.fromhex(raw)
    assert log.decode_control_request(data) == msg
    assert msg.encode() == data


def test_start_block_period() -> None:
    assert log.LogStartBlock.from_period_ms(1, 105) == log.LogStartBlock(1, 10)
    assert log.LogStartBlock(1, 10).period_ms == 100
    for bad in (5, 2550, -10):
        with pytest.raises(ValueError):
            log.LogStartBlock.from_period_ms(1, bad)


@pytest.mark.parametrize(
    "raw, err, field, offset",
    [
        ("01", RangeError, "command", 0),  # V1 create: gone from the firmware
        ("0301", TruncatedError, "period", 2),
        ("03010a00", LengthError, "period", 3),
        ("06", TruncatedError, "block_id", 1),
        ("0601790100", RangeError, "log_type", 2),
        ("0601970100", RangeError, "log_type", 2),
        ("060177ffff", RangeError, "var_id", 3),
    ],
)
def test_control_request_errors(raw: str, err: type, field: str, offset: int) -> None:
    with pytest.raises(err) as e:
        log.decode_control_request(bytes.fromhex(raw))
    assert (e.value.field, e.value.offset) == (field, offset)


def test_control_reply_vectors_and_result_codes() -> None:
    assert log.decode_control_reply(bytes.fromhex("050000")) == log.LogControlReply(5, 0, 0)
    r = log.decode_control_reply(bytes.fromhex("060111"))
    assert (r.command, r.block_id, r.result) == (6, 1, log.LogResult.EEXIST)
    assert not r.ok
    assert [int(x) for x in log.LogResult] == [0, 2, 7, 8, 12, 17]
    with pytest.raises(TruncatedError):
        log.decode_control_reply(b"\x05")  # the 1-byte reply that hangs cflib


def test_create_encoder_refuses_overfull_and_bad_entries() -> None:
    ten = tuple(log.LogBlockEntry(i, 1) for i in range(10))
    with pytest.raises(ValueError):
        log.LogCreateBlock(1, ten).encode()
    assert len(log.LogCreateBlock(1, ten[:9]).encode()) == 29
    with pytest.raises(ValueError):
        log.LogBlockEntry(1, 9).encode()
    with pytest.raises(ValueError):
        log.LogBlockEntry(0xFFFF, 7).encode()  # raw memory: not supported
    assert log.decode_control_request(bytes.fromhex("060177010077")).entries == (
        log.LogBlockEntry(1, 7, 7),
    )


# ---- data ----

POSE = log.BlockLayout(
    [(f"stateEstimate.{n}", log.LogType.FLOAT) for n in ("x", "y", "z", "roll", "pitch", "yaw")]
)
ALL_TYPES = log.BlockLayout([(f"v{t}", t) for t in range(1, 9)])  # 1+2+4+1+2+4+4+2 = 20


def test_data_vector_pose() -> None:
    vals = (1.5, -2.25, 0.75, 1.0, -1.0, 90.0)
    raw = struct.pack("<B", 4) + (0x123456).to_bytes(3, "little") + struct.pack("<6f", *vals)
    d = POSE.decode(raw)
    assert (d.block_id, d.timestamp_ms, d.values) == (4, 0x123456, vals)
    assert d.as_dict()["stateEstimate.yaw"] == 90.0
    assert POSE.encode(4, 0x123456, vals) == raw
    assert log.decode_data(raw, {4: POSE}) == d
    assert log.decode_reply(CrtpPacket(5, 2, raw), {4: POSE}) == d


def test_data_all_types_against_cflib_unpacker() -> None:
    vals = (255, 65535, 4294967295, -128, -32768, -(2**31), 3.5, -0.5)
    raw = bytes((9,)) + (0xFFFFFF).to_bytes(3, "little")
    raw += struct.pack("<BHIbhife", *vals)
    assert len(raw) == 4 + 20
    d = ALL_TYPES.decode(raw)
    assert d.values == vals and d.timestamp_ms == 0xFFFFFF
    got: list = []
    lc = LogConfig("all", 100)
    for t in range(1, 9):
        lc.add_variable(f"v{t}", LogTocElement.get_cstring_from_id(t))
    lc.data_received_cb.add_callback(lambda ts, data, conf: got.append((ts, data)))
    lc.unpack_log_data(raw[4:], d.timestamp_ms)
    assert got == [(d.timestamp_ms, d.as_dict())]


def test_mixed_26_byte_block() -> None:
    layout = log.BlockLayout(
        [("a", 7), ("b", 7), ("c", 7), ("d", 7), ("e", 6), ("f", 5), ("g", 8), ("h", 1), ("i", 4)]
    )
    assert layout.packet_size == 30
    raw = layout.encode(1, 7, [1.0, 2.0, 3.0, 4.0, -5, -6, 0.5, 200, -1])
    assert len(raw) == 30
    assert layout.decode(raw).values == (1.0, 2.0, 3.0, 4.0, -5, -6, 0.5, 200, -1)


def test_payload_limit() -> None:
    assert log.fits_payload([7] * 6 + [2]) and log.payload_size([7] * 6 + [2]) == 26
    assert not log.fits_payload([7] * 6 + [3])
    with pytest.raises(ValueError):
        log.BlockLayout([(f"v{i}", 7) for i in range(7)])  # 28 bytes
    with pytest.raises(ValueError):
        log.BlockLayout([("a", 0)])
    with pytest.raises(ValueError):
        log.BlockLayout([("a", 7), ("a", 7)])


def test_data_length_errors() -> None:
    raw = POSE.encode(4, 1, [0.0] * 6)
    with pytest.raises(TruncatedError):
        POSE.decode(raw[:-1])
    with pytest.raises(TruncatedError) as e:
        POSE.decode(raw[:3])
    assert e.value.field == "timestamp"
    with pytest.raises(LengthError) as e2:
        POSE.decode(raw + b"\x00")
    assert e2.value.offset == 28
    with pytest.raises(RangeError) as e3:
        log.decode_data(raw, {5: POSE})
    assert e3.value.field == "block_id"


def test_data_encoder_refuses() -> None:
    with pytest.raises(ValueError):
        ALL_TYPES.encode(1, 0, [256, 0, 0, 0, 0, 0, 0.0, 0.0])
    with pytest.raises(ValueError):
        ALL_TYPES.encode(1, 0, [0, 0, 0, 0, 0, 0, 1e39, 0.0])  # beyond float32
    with pytest.raises(ValueError):
        ALL_TYPES.encode(1, 0, [0, 0, 0, 0, 0, 0, 0.0, 70000.0])  # beyond FP16
    with pytest.raises(ValueError):
        ALL_TYPES.encode(1, 0, [0.5, 0, 0, 0, 0, 0, 0.0, 0.0])  # float for an int type
    with pytest.raises(ValueError):
        POSE.encode(1, 1 << 24, [0.0] * 6)
    with pytest.raises(ValueError):
        POSE.encode(1, 0, [0.0] * 5)
    by_name = dict.fromkeys(POSE.names, 1.0)
    assert POSE.decode(POSE.encode(1, 0, by_name)).values == (1.0,) * 6


layouts = st.lists(
    st.tuples(st.text("abcxyz.", min_size=1, max_size=8), st.integers(1, 8)),
    min_size=0,
    max_size=12,
    unique_by=lambda v: v[0],
).filter(lambda vs: log.fits_payload([t for _, t in vs]))

_INT_RANGES = {
    1: (0, 255),
    2: (0, 65535),
    3: (0, 2**32 - 1),
    4: (-128, 127),
    5: (-(2**15), 2**15 - 1),
    6: (-(2**31), 2**31 - 1),
}


def _value(t: int) -> st.SearchStrategy:
    if t == 7:
        return st.floats(width=32, allow_nan=False)
    if t == 8:
        return st.floats(width=16, allow_nan=False)
    lo, hi = _INT_RANGES[t]
    return st.integers(lo, hi)


@settings(max_examples=200, deadline=None)
@given(st.data(), layouts, st.integers(0, 255), st.integers(0, 2**24 - 1))
def test_data_round_trip(data: st.DataObject, variables: list, block_id: int, ts: int) -> None:
    layout = log.BlockLayout(variables)
    values = tuple(data.draw(_value(t)) for _, t in variables)
    raw = layout.encode(block_id, ts, values)
    assert len(raw) == layout.packet_size <= 30
    d = layout.decode(raw)
    assert (d.block_id, d.timestamp_ms, d.values) == (block_id, ts, values)


entries = st.builds(log.LogBlockEntry, st.integers(0, 0xFFFE), st.integers(1, 8), st.integers(0, 8))
control_messages = st.one_of(
    st.builds(log.LogDeleteBlock, st.integers(0, 255)),
    st.builds(log.LogStartBlock, st.integers(0, 255), st.integers(0, 255)),
    st.builds(log.LogStopBlock, st.integers(0, 255)),
    st.just(log.LogReset()),
    st.builds(log.LogStartBlockV2, st.integers(0, 255), st.integers(0, 65535)),
    st.builds(log.LogCreateBlock, st.integers(0, 255), st.lists(entries, max_size=9).map(tuple)),
    st.builds(log.LogAppendBlock, st.integers(0, 255), st.lists(entries, max_size=9).map(tuple)),
)
names = st.text("abcdefghijklmnopqrstuvwxyz_0123456789", min_size=1, max_size=12)
toc_replies = st.one_of(
    st.builds(
        log.LogTocInfo,
        st.integers(0, 65535),
        st.integers(0, 2**32 - 1),
        st.integers(0, 255),
        st.integers(0, 255),
    ),
    st.builds(log.LogTocItem, st.integers(0, 65535), st.integers(1, 8), names, names),
    st.just(log.LogTocOutOfRange()),
)


@settings(max_examples=200, deadline=None)
@given(control_messages)
def test_control_round_trip(msg: object) -> None:
    raw = msg.encode()
    assert len(raw) <= 30
    assert log.decode_control_request(raw) == msg
    assert log.decode_request(msg.to_packet(link_bits=3)) == msg


@settings(max_examples=200, deadline=None)
@given(toc_replies)
def test_toc_reply_round_trip(msg: object) -> None:
    raw = msg.encode()
    assert log.decode_toc_reply(raw) == msg


@settings(max_examples=200, deadline=None)
@given(
    st.builds(log.LogControlReply, st.integers(0, 255), st.integers(0, 255), st.integers(0, 255))
)
def test_control_reply_round_trip(msg: log.LogControlReply) -> None:
    assert log.decode_control_reply(msg.encode()) == msg


_MIXED = log.BlockLayout([("a", 7), ("b", 3), ("c", 8), ("d", 5)])
DECODERS = [
    log.decode_toc_request,
    log.decode_toc_reply,
    log.decode_control_request,
    log.decode_control_reply,
    POSE.decode,
    _MIXED.decode,
    lambda b: log.decode_data(b, {1: POSE, 2: _MIXED}),
]


@pytest.mark.parametrize("decode", DECODERS)
@settings(max_examples=200, deadline=None)
@given(raw=st.binary(max_size=40))
def test_fuzz_only_decode_error(decode, raw: bytes) -> None:
    try:
        decode(raw)
    except DecodeError:
        pass


# ---- timestamps ----


def test_unwrapper_wrap_and_reorder() -> None:
    u = log.Timestamp24Unwrapper()
    top = (1 << 24) - 10
    assert u.feed(top) == top
    assert u.feed(5) == (1 << 24) + 5  # wrapped
    assert u.wraps == 1
    assert u.feed(top + 3) == top + 3  # a late packet from before the wrap: no second wrap
    assert u.feed(6) == (1 << 24) + 6
    assert u.newest == (1 << 24) + 6
    assert u.feed(6) == (1 << 24) + 6  # duplicate
    u.reset()
    assert u.newest is None and u.feed(100) == 100
    with pytest.raises(ValueError):
        u.feed(1 << 24)


def test_unwrapper_half_range_boundary() -> None:
    u = log.Timestamp24Unwrapper()
    u.feed(0)
    assert u.feed((1 << 23) - 1) == (1 << 23) - 1  # forward, just under half
    u2 = log.Timestamp24Unwrapper()
    u2.feed(0)
    assert u2.feed(1 << 23) == -(1 << 23)  # exactly half: treated as the past


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**40),
    st.lists(st.integers(0, 60_000), min_size=1, max_size=200),
    st.randoms(use_true_random=False),
)
def test_unwrapper_recovers_true_time(start: int, steps: list[int], rnd) -> None:
    true = [start]
    for s in steps:
        true.append(true[-1] + s)
    # local reordering: swap neighbours now and then (the first packet stays first)
    order = list(range(len(true)))
    for i in range(1, len(order) - 1):
        if rnd.random() < 0.2:
            order[i], order[i + 1] = order[i + 1], order[i]
    u = log.Timestamp24Unwrapper()
    base = true[0] - true[0] % (1 << 24)
    out = [u.feed(true[i] % (1 << 24)) + base for i in order]
    assert out == [true[i] for i in order]
    assert u.newest + base == max(true)


def test_fp16_decodes_like_ieee_half() -> None:
    layout = log.BlockLayout([("h", log.LogType.FP16)])
    raw = b"\x01\x00\x00\x00" + bytes.fromhex("003c")  # 0x3C00 = 1.0
    assert layout.decode(raw).values == (1.0,)
    raw_inf = b"\x01\x00\x00\x00" + bytes.fromhex("007c")
    assert math.isinf(layout.decode(raw_inf).values[0])


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 15), st.integers(0, 3), st.binary(max_size=30))
def test_fuzz_packet_dispatch(port: int, channel: int, data: bytes) -> None:
    pkt = CrtpPacket(port, channel, data)
    for decode in (log.decode_request, lambda p: log.decode_reply(p, {1: POSE, 2: _MIXED})):
        try:
            decode(pkt)
        except DecodeError:
            pass
