"""SessionDecoder and CoreLoop on synthetic raw streams built from the documented layouts."""

from __future__ import annotations

import struct

from groundstation.core import CoreLoop
from groundstation.decoding import SessionDecoder
from groundstation.messages import ConsoleLine, Decoded, StreamRestart
from groundstation.packets import Direction, Link, RawPacket
from protocol import appchannel, cpx, spi, streamer
from protocol.log import LogData

MS = 1_000_000


def crtp(port: int, channel: int, payload: bytes) -> bytes:
    return bytes([port << 4 | channel]) + payload


def rx(t_ms: float, data: bytes, link: Link = Link.CRTP) -> RawPacket:
    return RawPacket(int(t_ms * MS), link, Direction.RX, data)


def tx(t_ms: float, data: bytes) -> RawPacket:
    return RawPacket(int(t_ms * MS), Link.CRTP, Direction.TX, data)


def toc_item(index: int, type_id: int, group: str, name: str) -> bytes:
    body = struct.pack("<BHB", 2, index, type_id) + group.encode() + b"\0" + name.encode() + b"\0"
    return crtp(5, 0, body)


def log_session() -> list[RawPacket]:
    """TOC items, a CREATE_BLOCK_V2 with two floats and a u8, its OK reply, two data packets
    straddling the 24-bit timestamp wrap."""
    pk = [
        rx(0, toc_item(0, 7, "stateEstimate", "x")),
        rx(1, toc_item(1, 7, "stateEstimate", "y")),
        rx(2, toc_item(2, 1, "radio", "rssi")),
        tx(3, crtp(5, 1, bytes([6, 1]) + struct.pack("<BHBHBH", 7, 0, 7, 1, 1, 2))),
        rx(4, crtp(5, 1, bytes([6, 1, 0]))),
    ]
    for i, ts in enumerate((0xFFFFFE, 0x000008)):
        body = bytes([1]) + ts.to_bytes(3, "little") + struct.pack("<ffB", 1.5 + i, -2.0, 40)
        pk.append(rx(10 + i * 10, crtp(5, 2, body)))
    return pk


def test_log_data_decoded_from_toc_and_create_block_seen_in_the_stream():
    dec = SessionDecoder()
    out = [m for p in log_session() for m in dec.decode(p)]
    data = [m for m in out if isinstance(m, Decoded) and isinstance(m.payload, LogData)]
    assert len(data) == 2
    assert data[0].payload.as_dict() == {
        "stateEstimate.x": 1.5,
        "stateEstimate.y": -2.0,
        "radio.rssi": 40,
    }
    # the 24-bit stamp is unwrapped: 0xFFFFFE then 0x000008 is 10 ms later
    assert data[1].tick_ms - data[0].tick_ms == 10


def test_log_data_without_a_layout_is_a_counted_decode_error():
    loop = CoreLoop()
    body = bytes([9]) + (5).to_bytes(3, "little") + b"\0\0\0\0"
    loop.process(rx(0, crtp(5, 2, body)))
    assert sum(loop.decode_errors.values()) == 1
    assert next(iter(loop.decode_errors)).startswith("crtp/port5/RangeError")


def tof_frame(tick: int) -> bytes:
    body = bytearray(210)
    body[0], body[1] = ord("S"), 1
    struct.pack_into("<I", body, 2, tick)
    struct.pack_into("<6f", body, 6, 0.1, 0.2, 0.9, 0.0, 0.0, 30.0)
    struct.pack_into("<88H", body, 30, *range(1000, 1088))
    struct.pack_into("<H", body, 206, sum(body[2:206]) & 0xFFFF)
    body[209] = ord("E")
    return bytes(body)


def test_app_channel_frames_reassembled_in_any_fragment_order_and_loss_counted():
    frame = tof_frame(1234)
    frags = [frame[i : i + 28] for i in range(0, 210, 28)]
    payloads = [bytes([7, i << 4 | 7]) + f for i, f in enumerate(frags)]
    loop = CoreLoop()
    got = []
    for i, p in enumerate(reversed(payloads)):
        got += loop.process(rx(i, crtp(13, 2, p)))
    assert len(got) == 1 and isinstance(got[0].payload, spi.TofMeasurementFrame)
    assert got[0].payload.ranges_mm[:3] == (1000, 1001, 1002)
    assert got[0].tick_ms == 1234
    # a second frame loses a fragment: expired after 200 ms, counted, nothing delivered
    for p in payloads[1:]:
        loop.process(rx(100, crtp(13, 2, bytes([8]) + p[1:])))
    loop.process(rx(400, crtp(13, 2, appchannel.fragment_message(frame, 9)[0])))
    assert any("appchannel" in k for k in loop.decode_errors)


def test_cpx_stream_split_anywhere_yields_the_same_messages_and_restart_resets():
    image = streamer.ImageBuffer(
        8, 4, 1, streamer.ImageFormat.RAW_BAYER_BGGR, 7, 5_000_000, 100, 4_900_000, bytes(range(32))
    )
    sync = streamer.TimeSyncBuffer(200, 5_100_000)
    wire = b"".join(cpx.encode_tcp(p) for m in (image, sync) for p in streamer.encode_message(m))
    for step in (1, 3, 7, 1000):
        dec = SessionDecoder()
        out = dec.decode(rx(0, b"", Link.CPX))
        for i in range(0, len(wire), step):
            out += dec.decode(rx(1 + i, wire[i : i + step], Link.CPX))
        payloads = [m.payload for m in out]
        assert isinstance(payloads[0], StreamRestart)
        assert payloads[1:] == [image, sync], step
    # half a frame then a reconnect: the half is dropped, the next stream decodes cleanly
    dec = SessionDecoder()
    dec.decode(rx(0, wire[:10], Link.CPX))
    out = dec.decode(rx(1, b"", Link.CPX)) + dec.decode(rx(2, wire, Link.CPX))
    assert [type(m.payload) for m in out if isinstance(m, Decoded)] == [
        StreamRestart,
        streamer.ImageBuffer,
        streamer.TimeSyncBuffer,
    ]


def test_console_lines_from_crtp_chunks_and_serial():
    dec = SessionDecoder()
    out = dec.decode(rx(0, crtp(0, 0, b"prediction x: 1.0")))
    out += dec.decode(rx(1, crtp(0, 0, b"0 y: 2.00\nconf")))
    out += dec.decode(RawPacket(2, Link.SERIAL, Direction.RX, b"class: chair\r\n"))
    lines = [m.payload for m in out]
    assert lines == [
        ConsoleLine("crtp", "prediction x: 1.00 y: 2.00"),
        ConsoleLine("serial", "class: chair"),
    ]


class Recorder:
    def __init__(self):
        self.raw, self.msgs, self.closed = [], [], False

    def on_raw(self, pkt):
        self.raw.append(pkt)

    def on_message(self, msg):
        self.msgs.append(msg)

    def close(self):
        self.closed = True


class Broken(Recorder):
    def on_message(self, msg):
        raise RuntimeError("sink bug")


def test_core_loop_thread_keeps_order_survives_garbage_and_a_broken_sink():
    good, bad = Recorder(), Broken()
    loop = CoreLoop([bad, good])
    loop.start()
    stream = log_session()
    garbage = [rx(5, b""), rx(5, crtp(5, 2, b"\x01")), rx(6, b"\xff" * 40)]
    for p in stream[:5] + garbage + stream[5:]:
        loop.push(p)
    loop.stop()
    assert good.closed and bad.closed
    assert good.raw == stream[:5] + garbage + stream[5:]
    assert [type(m.payload) for m in good.msgs] == [LogData, LogData]
    assert sum(loop.decode_errors.values()) == 3
    assert loop.sink_errors["Broken.on_message"] == 2
    status = loop.status()
    assert status["packets"]["crtp/rx"] == 9 and status["packets"]["crtp/tx"] == 1


def test_create_and_append_sent_back_to_back_give_the_whole_layout():
    # cflib sends CREATE (9 entries) and APPEND (the rest) before the first reply arrives
    toc = [rx(i, toc_item(i, 2, "ToF_f_Data", f"ToF_{i}")) for i in range(12)]
    create = bytes([6, 4]) + b"".join(struct.pack("<BH", 2, i) for i in range(9))
    append = bytes([7, 4]) + b"".join(struct.pack("<BH", 2, i) for i in range(9, 12))
    stream = toc + [
        tx(20, crtp(5, 1, create)),
        tx(21, crtp(5, 1, append)),
        rx(22, crtp(5, 1, bytes([6, 4, 0]))),
        rx(23, crtp(5, 1, bytes([7, 4, 0]))),
        rx(
            30,
            crtp(5, 2, bytes([4]) + (99).to_bytes(3, "little") + struct.pack("<12H", *range(12))),
        ),
    ]
    dec = SessionDecoder()
    out = [m for p in stream for m in dec.decode(p)]
    assert len(out) == 1 and isinstance(out[0].payload, LogData)
    assert out[0].payload.as_dict()["ToF_f_Data.ToF_11"] == 11
    assert len(dec.layouts[4].names) == 12


def test_a_reply_captured_before_its_request_still_gives_the_layout():
    # cflib reports a sent packet after the link sent it: on loopback the reply can be
    # stamped first (CREATE's reply before CREATE, APPEND's before APPEND)
    toc = [rx(i, toc_item(i, 2, "ToF_f_Data", f"ToF_{i}")) for i in range(12)]
    create = bytes([6, 4]) + b"".join(struct.pack("<BH", 2, i) for i in range(9))
    append = bytes([7, 4]) + b"".join(struct.pack("<BH", 2, i) for i in range(9, 12))
    data = bytes([4]) + (99).to_bytes(3, "little") + struct.pack("<12H", *range(12))
    stream = toc + [
        rx(20, crtp(5, 1, bytes([6, 4, 0]))),
        tx(20.1, crtp(5, 1, create)),
        rx(21, crtp(5, 1, bytes([7, 4, 0]))),
        tx(21.1, crtp(5, 1, append)),
        rx(30, crtp(5, 2, data)),
    ]
    dec = SessionDecoder()
    out = [m for p in stream for m in dec.decode(p)]
    assert len(out) == 1 and out[0].payload.as_dict()["ToF_f_Data.ToF_11"] == 11
    # an early refusal is applied too: block 5's CREATE came back ENOMEM first
    dec.decode(rx(40, crtp(5, 1, bytes([6, 5, 12]))))
    dec.decode(tx(40.1, crtp(5, 1, bytes([6, 5]) + struct.pack("<BH", 2, 0))))
    assert 5 not in dec.layouts and 4 in dec.layouts
