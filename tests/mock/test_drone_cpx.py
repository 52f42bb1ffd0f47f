"""The mock drone's CPX/TCP stream read by a plain socket client with the protocol library."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.mock.drone import MockDrone
from groundstation.mock.sim.camera import CameraConfig
from protocol import aideck, streamer
from protocol.cpx import CpxFunction, CpxTarget
from tests.mock.conftest import fast_options
from tests.mock.test_cpx_server import StreamClient

SMALL_CAMERA = CameraConfig(width=160, height=120)


def test_streamer_images_time_sync_and_results_decode():
    options = fast_options(camera=SMALL_CAMERA)
    with MockDrone(udp_port=0, cpx_port=0, pattern="hover", sim_options=options) as drone:
        client = StreamClient(drone.cpx_address)
        try:
            assert drone.cpx.wait_for_client(2.0)
            client.pump(1.6)
        finally:
            client.close()
        clocks = drone.sim.clocks
    images = [m for m in client.messages if isinstance(m, streamer.ImageBuffer)]
    syncs = [m for m in client.messages if isinstance(m, streamer.TimeSyncBuffer)]
    results = [m for m in client.messages if isinstance(m, streamer.ResultsBuffer)]
    assert 6 <= len(images) <= 9  # 5 Hz
    assert 12 <= len(syncs) <= 18  # 10 Hz
    assert len(results) >= 5
    assert all(
        p.function == CpxFunction.STREAMER and p.source == CpxTarget.GAP for p in client.packets
    )
    ids = [m.frame_id for m in images]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    for image in images:
        assert (image.width, image.height, image.bpp) == (160, 120, 2)
        assert image.format == streamer.ImageFormat.RAW_BAYER_BGGR
        pixels = np.frombuffer(image.pixels, dtype="<u2")
        assert pixels.size == 160 * 120 and pixels.max() < 1024  # 10 bits in 16
        assert image.sync_tick_ms > 0 and image.sync_t_gap9_us > 0
    # a TIME_SYNC pair is one instant on both clocks: check it against the true clocks
    for sync in syncs:
        t_stm32 = clocks.stm32.true_time_of_tick(sync.tick_ms)
        t_gap9 = clocks.gap9.true_time_of_us(sync.t_gap9_us)
        assert t_gap9 == pytest.approx(t_stm32, abs=1.5e-3)
    # exposure stamps run on the GAP9 clock, 200 ms apart (5 Hz)
    gaps = np.diff([m.t_gap9_us for m in images])
    assert np.all(np.abs(gaps - 200_000) < 2_000)


def test_stock_aideck_stream_option():
    options = fast_options(camera=SMALL_CAMERA)
    kwargs = {"udp_port": 0, "cpx_port": 0, "stream": "aideck", "sim_options": options}
    with MockDrone(**kwargs) as drone:
        client = StreamClient(drone.cpx_address)
        try:
            assert drone.cpx.wait_for_client(2.0)
            client.pump(1.0)
        finally:
            client.close()
    reassembler = aideck.AideckReassembler()
    images = []
    for packet in client.packets:
        assert packet.function == CpxFunction.APP  # no streamer buffers in this mode
        for item in reassembler.push(packet):
            assert isinstance(item, aideck.AideckImage), item
            images.append(item)
    assert len(images) >= 4
    assert all((i.header.width, i.header.height) == (160, 120) for i in images)
    assert all(len(i.data) == i.header.size == 160 * 120 * 2 for i in images)


def test_cflib_over_tcp_runs_crtp_through_the_cpx_bridge():
    from cflib.crazyflie.log import LogConfig

    from tests.mock.conftest import close_cflib, open_cflib, wait_for

    # the stock stream (function APP) keeps cflib's CPX router quiet; it does not know the
    # streamer function 0x06 and prints an error for each such packet
    kwargs = {"udp_port": 0, "cpx_port": 0, "stream": "aideck", "sim_options": fast_options()}
    with MockDrone(**kwargs) as drone:
        host, port = drone.cpx_address
        scf = open_cflib(f"tcp://{host}:{port}")
        stamps: list[int] = []
        try:
            assert drone.crtp.client == "cpx"
            assert scf.cf.param.get_value("deck.bcAI") == "1"
            conf = LogConfig("z", period_in_ms=20)
            conf.add_variable("stateEstimate.z", "float")
            conf.data_received_cb.add_callback(lambda ts, _d, _c: stamps.append(ts))
            scf.cf.log.add_config(conf)
            conf.start()
            assert wait_for(lambda: len(stamps) >= 10, timeout=10)
            conf.stop()
        finally:
            close_cflib(scf)
        assert wait_for(lambda: drone.crtp.client is None, timeout=5)
    assert (np.diff(stamps) == 20).mean() > 0.8
