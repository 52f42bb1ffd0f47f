"""The NINA-like CPX/TCP server with plain socket clients and the protocol decoders."""

from __future__ import annotations

import socket
import time

import pytest

from groundstation.mock.cpx_server import CpxServer
from groundstation.mock.faults import LinkFaults
from protocol import streamer
from protocol.cpx import CpxFunction, CpxPacket, CpxStreamDecoder, CpxTarget
from tests.mock.conftest import wait_for


class StreamClient:
    """A plain TCP client that decodes CPX frames and streamer buffers as they arrive."""

    def __init__(self, address: tuple[str, int], strict: bool = True) -> None:
        self.strict = strict
        self.errors: list[Exception] = []
        self.sock = socket.create_connection(address, timeout=2.0)
        self.sock.settimeout(0.05)
        self.decoder = CpxStreamDecoder()
        self.reassembler = streamer.StreamerReassembler()
        self.packets: list[CpxPacket] = []
        self.messages: list[object] = []
        self.closed = False

    def pump(self, duration: float) -> None:
        end = time.monotonic() + duration
        while time.monotonic() < end and not self.closed:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                self.closed = True
                break
            if not data:
                self.closed = True
                break
            for item in self.decoder.feed(data):
                assert isinstance(item, CpxPacket), item
                self.packets.append(item)
                if item.function == CpxFunction.STREAMER:
                    for buf in self.reassembler.push(item):
                        if not isinstance(buf, streamer.StreamerBuffer):
                            assert not self.strict, buf
                            self.errors.append(buf)
                            continue
                        self.messages.append(streamer.decode_buffer(buf))

    def close(self) -> None:
        self.sock.close()


def _image(frame_id: int) -> streamer.ImageBuffer:
    pixels = bytes((frame_id + i) & 0xFF for i in range(64 * 48 * 2))
    return streamer.ImageBuffer(64, 48, 2, streamer.ImageFormat.RAW_BAYER_BGGR, frame_id, 1000 * frame_id,
                                frame_id, 990 * frame_id, pixels)  # fmt: skip


@pytest.fixture
def server():
    faults = LinkFaults("cpx", seed=3)
    srv = CpxServer(faults=faults).start()
    yield srv
    srv.stop()


def test_streamer_image_and_time_sync_reach_a_plain_client(server):
    client = StreamClient(server.address)
    try:
        assert server.wait_for_client(2.0)
        sent = [_image(1), streamer.TimeSyncBuffer(1234, 5_000_000), _image(2)]
        for message in sent:
            assert server.send_packets(streamer.encode_message(message))
        client.pump(0.5)
        assert client.messages == sent
        assert all(
            p.source == CpxTarget.GAP and p.destination == CpxTarget.HOST for p in client.packets
        )
        assert max(len(p.data) for p in client.packets) <= 1020
    finally:
        client.close()


def test_one_client_at_a_time_like_the_nina(server):
    first = StreamClient(server.address)
    assert server.wait_for_client(2.0)
    second = StreamClient(server.address)  # TCP connects (backlog) but is not served
    try:
        server.send_packets(streamer.encode_message(_image(7)))
        first.pump(0.3)
        second.pump(0.3)
        assert len(first.messages) == 1 and second.messages == []
        first.close()
        assert wait_for(lambda: server.stats.connections == 2, timeout=3)
        assert wait_for(lambda: server.client_connected)
        server.send_packets(streamer.encode_message(_image(8)))
        second.pump(0.3)
        assert [m.frame_id for m in second.messages] == [8]
    finally:
        second.close()


def test_nothing_is_queued_without_a_client(server):
    assert not server.send_packets(streamer.encode_message(_image(1)))


def test_stalled_peer_stops_then_resumes_and_drops_whole_messages(server):
    server.max_queued_bytes = 3 * 7000
    client = StreamClient(server.address)
    try:
        assert server.wait_for_client(2.0)
        server.faults.stall_for(0.6, server.elapsed())
        results = [server.send_packets(streamer.encode_message(_image(i))) for i in range(6)]
        client.pump(0.3)
        assert client.packets == []  # stalled: not a byte
        assert results.count(False) == 3 and server.stats.messages_dropped == 3
        client.pump(0.8)
        assert [m.frame_id for m in client.messages] == [0, 1, 2]  # whole, in order
    finally:
        client.close()


def test_drop_closes_the_connection_and_refuses_for_a_while(server):
    client = StreamClient(server.address)
    assert server.wait_for_client(2.0)
    server.faults.drop_for(0.8, server.elapsed())
    client.pump(0.5)
    assert client.closed
    client.close()
    early = StreamClient(server.address)
    early.pump(0.2)
    assert early.closed and server.stats.refused >= 1
    early.close()
    assert wait_for(lambda: not server.faults.is_down(server.elapsed()), timeout=2)
    late = StreamClient(server.address)
    try:
        assert wait_for(lambda: server.client_connected, timeout=2)
        server.send_packets(streamer.encode_message(_image(3)))
        late.pump(0.3)
        assert [m.frame_id for m in late.messages] == [3]
    finally:
        late.close()


def test_loss_duplication_and_corruption_per_packet(server):
    client = StreamClient(server.address)
    try:
        assert server.wait_for_client(2.0)
        sync = streamer.encode_message(streamer.TimeSyncBuffer(1, 2))
        server.faults.set_rate("loss", 1.0)
        server.send_packets(sync)
        client.pump(0.2)
        assert client.packets == [] and server.faults.counters.lost == 1
        server.faults.set_rate("loss", 0.0)
        server.faults.set_rate("dup", 1.0)
        server.send_packets(sync)
        client.pump(0.2)
        assert len(client.packets) == 2 and client.packets[0] == client.packets[1]
        server.faults.set_rate("dup", 0.0)
        server.faults.set_rate("corrupt", 1.0)
        server.send_packets(sync)
        client.pump(0.2)
        server.faults.set_rate("corrupt", 0.0)
        # one flipped bit: a different packet (or a decode error) but never the same bytes
        assert server.faults.counters.corrupted == 1
        assert len(client.packets) <= 3 and (
            len(client.packets) == 2 or client.packets[2] != client.packets[0]
        )
    finally:
        client.close()


def test_reordering_delivers_every_packet_in_another_order(server):
    client = StreamClient(server.address, strict=False)
    try:
        assert server.wait_for_client(2.0)
        packets = streamer.encode_message(_image(5))  # 7 CPX packets
        server.faults.set_rate("reorder", 0.5)
        server.send_packets(packets)
        client.pump(0.4)  # held packets are released within 50 ms
        server.faults.set_rate("reorder", 0.0)
    finally:
        client.close()
    assert server.faults.counters.reordered >= 1
    assert sorted(p.data for p in client.packets) == sorted(p.data for p in packets)
    assert [p.data for p in client.packets] != [p.data for p in packets]
    assert client.errors  # out of order, the buffer cannot be rebuilt: the decoder says so
