"""Pre-processing: the firmware's 2×2 Bayer binning and the stretch path for other images."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from onboard_model import imageprep
from onboard_model.imageprep import ImageError, bin_bayer_bggr

DATA = Path(__file__).resolve().parents[1] / "data"
SAMPLE = DATA / "sample_gap9_input_256x256_rgb.bin"


def firmware_binning_reference(words: np.ndarray) -> np.ndarray:
    """Byte-level replay of the firmware's loop: one byte buffer, read and written in place,
    640-word row stride, output pixel by pixel in the C's statement order."""
    assert words.shape == (512, 640)
    mem = bytearray(words.astype("<u2").tobytes())
    w2 = 640
    for j in range(256):
        for i in range(256):
            base = 2 * j * w2 + 2 * i
            out = 3 * (j * 256 + i)

            def word8(k: int) -> int:
                return (mem[2 * k + 1] << 6) | (mem[2 * k] >> 2)

            mem[out] = word8(base + w2 + 1) & 0xFF
            mem[out + 1] = ((word8(base + w2) + word8(base + 1)) >> 1) & 0xFF
            mem[out + 2] = word8(base) & 0xFF
    return np.frombuffer(bytes(mem[: 256 * 256 * 3]), dtype=np.uint8).reshape(256, 256, 3)


def bggr_frame(b: int, g_top: int, g_left: int, r: int, rows: int = 480) -> np.ndarray:
    """A 640-wide BGGR frame with the same four values in every 2×2 block."""
    frame = np.empty((rows, 640), dtype=np.uint16)
    frame[0::2, 0::2] = b
    frame[0::2, 1::2] = g_top
    frame[1::2, 0::2] = g_left
    frame[1::2, 1::2] = r
    return frame


def test_known_values_give_8_msbs_and_floor_of_g_mean():
    # 10-bit B 400 -> 100, G 401 -> 100 and 407 -> 101 (mean floors to 100), R 1023 -> 255.
    rgb = bin_bayer_bggr(bggr_frame(400, 401, 407, 1023, rows=512), firmware_aliasing=False)
    assert rgb.shape == (256, 256, 3) and rgb.dtype == np.uint8
    assert (rgb[..., 0] == 255).all()
    assert (rgb[..., 1] == 100).all()
    assert (rgb[..., 2] == 100).all()


def test_g_is_the_mean_of_truncated_values_not_the_truncated_mean():
    # G words 3 and 5: truncated to 0 and 1, floor mean 0; the 10-bit mean 4 would give 1.
    rgb = bin_bayer_bggr(bggr_frame(0, 3, 5, 0, rows=512))
    assert (rgb[1:, :, 1] == 0).all()
    # Truncation drops the two low bits: 1023 and 1020 -> 255, 1019 -> 254.
    rgb = bin_bayer_bggr(bggr_frame(1019, 1020, 1023, 1020, rows=512), firmware_aliasing=False)
    assert (rgb[..., 2] == 254).all() and (rgb[..., 1] == 255).all() and (rgb[..., 0] == 255).all()


def test_block_geometry_window_and_padding():
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 1024, size=(480, 640), dtype=np.uint16)
    rgb = bin_bayer_bggr(frame, firmware_aliasing=False)
    j, i = 37, 201
    block = frame[2 * j : 2 * j + 2, 2 * i : 2 * i + 2] >> 2
    assert rgb[j, i, 2] == block[0, 0]
    assert rgb[j, i, 1] == (int(block[0, 1]) + int(block[1, 0])) >> 1
    assert rgb[j, i, 0] == block[1, 1]
    # Columns 512..639 are never read.
    changed = frame.copy()
    changed[:, 512:] = 1023
    assert np.array_equal(bin_bayer_bggr(changed), bin_bayer_bggr(frame))
    # Rows 480..511 do not exist in a VGA frame: output rows 240..255 come from pad_word.
    assert (rgb[240:] == 0).all()
    padded = bin_bayer_bggr(frame, pad_word=0x3FC, firmware_aliasing=False)
    assert (padded[240:] == 0xFF).all()
    assert np.array_equal(padded[:240], rgb[:240])
    # A frame with 512 rows or more uses its own rows 480..511 and nothing below.
    tall = rng.integers(0, 1024, size=(600, 640), dtype=np.uint16)
    tall[:480] = frame
    out = bin_bayer_bggr(tall, firmware_aliasing=False)
    assert np.array_equal(out[:240], rgb[:240])
    assert out[250, 10, 2] == tall[500, 20] >> 2


@pytest.mark.parametrize("bits", [10, 16])
def test_matches_a_byte_level_replay_of_the_firmware_loop(bits: int):
    # 16-bit words exercise the firmware's handling of bits above the 10th, too.
    rng = np.random.default_rng(bits)
    words = rng.integers(0, 1 << bits, size=(512, 640), dtype=np.uint16)
    assert np.array_equal(bin_bayer_bggr(words), firmware_binning_reference(words))


def test_in_place_aliasing_touches_only_two_blue_values():
    rng = np.random.default_rng(7)
    words = rng.integers(0, 1024, size=(512, 640), dtype=np.uint16)
    exact = bin_bayer_bggr(words)
    clean = bin_bayer_bggr(words, firmware_aliasing=False)
    differs = np.argwhere(exact != clean)
    assert set(map(tuple, differs)) <= {(0, 0, 2), (0, 1, 2)}
    assert clean[0, 0, 2] == words[0, 0] >> 2
    r00, g00 = int(exact[0, 0, 0]), int(exact[0, 0, 1])
    assert exact[0, 0, 2] == ((g00 << 6) | (r00 >> 2)) & 0xFF


def test_bytes_are_little_endian_words():
    frame = np.arange(480 * 640, dtype=np.uint32).reshape(480, 640) % 1024
    data = frame.astype("<u2").tobytes()
    words = imageprep.bayer10_from_bytes(data, 640, 480)
    assert words.dtype == np.uint16 and np.array_equal(words, frame)
    assert data[2:4] == bytes([1, 0])
    with pytest.raises(ImageError):
        imageprep.bayer10_from_bytes(data[:-1], 640, 480)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(640 * 480, dtype=np.uint16),  # not 2-D
        np.zeros((480, 320), dtype=np.uint16),  # narrower than the firmware's window
        np.full((480, 640), 70000, dtype=np.int64),  # not 16-bit words
        np.zeros((480, 640), dtype=np.float32),
    ],
)
def test_bad_bayer_arrays_are_rejected(bad: np.ndarray):
    with pytest.raises(ImageError):
        bin_bayer_bggr(bad)


def test_compressed_images_are_stretched_bilinear(tmp_path: Path):
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, size=(192, 256, 3), dtype=np.uint8)
    png = tmp_path / "frame.png"
    assert cv2.imwrite(str(png), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    net = imageprep.load_network_input(png)
    assert net.shape == (256, 256, 3) and net.dtype == np.uint8
    assert np.array_equal(net, cv2.resize(rgb, (256, 256), interpolation=cv2.INTER_LINEAR))
    # Already 256×256: passed through untouched.
    square = rng.integers(0, 256, size=(256, 256, 3), dtype=np.uint8)
    assert np.array_equal(imageprep.stretch_to_net(square), square)


def test_format_guessing(tmp_path: Path):
    sample = SAMPLE.read_bytes()
    assert imageprep.guess_format("x.bin", sample) == "gap9-rgb"
    assert imageprep.guess_format("x.raw", bytes(640 * 480 * 2)) == "bayer10"
    assert imageprep.guess_format("x", b"\xff\xd8\xff\xe0rest") == "jpeg"
    assert imageprep.guess_format("x", b"\x89PNG\r\n\x1a\nrest") == "png"
    with pytest.raises(ImageError):
        imageprep.guess_format("x.bin", b"12345")
    rgb = imageprep.load_network_input(SAMPLE)
    assert np.array_equal(rgb.reshape(-1), np.frombuffer(sample, dtype=np.uint8))


def test_unreadable_files_raise_image_error(tmp_path: Path):
    with pytest.raises(ImageError, match="No such file"):
        imageprep.load_network_input(tmp_path / "missing.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(ImageError, match="empty"):
        imageprep.load_network_input(tmp_path / "empty.png")
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(50))
    with pytest.raises(ImageError):
        imageprep.load_network_input(tmp_path / "broken.png")
    (tmp_path / "odd.raw").write_bytes(bytes(1001))
    with pytest.raises(ImageError):
        imageprep.load_network_input(tmp_path / "odd.raw", "bayer10")


def test_stream_buffers():
    rng = np.random.default_rng(5)
    frame = rng.integers(0, 1024, size=(480, 640), dtype=np.uint16)
    got = imageprep.network_input_from_stream(0, 640, 480, 2, frame.astype("<u2").tobytes())
    assert np.array_equal(got, bin_bayer_bggr(frame))
    bayer8 = rng.integers(0, 256, size=(480, 640), dtype=np.uint8)
    got8 = imageprep.network_input_from_stream(0, 640, 480, 1, bayer8.tobytes())
    assert np.array_equal(got8[:240, :, 0], bayer8[1:480:2, 1:512:2])  # R: 8 bits kept as is
    rgb = rng.integers(0, 256, size=(240, 320, 3), dtype=np.uint8)
    got_rgb = imageprep.network_input_from_stream(2, 320, 240, 3, rgb.tobytes())
    assert np.array_equal(got_rgb, cv2.resize(rgb, (256, 256), interpolation=cv2.INTER_LINEAR))
    with pytest.raises(ImageError):
        imageprep.network_input_from_stream(2, 320, 240, 3, rgb.tobytes()[:-3])
    with pytest.raises(ImageError):
        imageprep.network_input_from_stream(9, 320, 240, 3, b"")


def test_small_raw_frames_are_binned_whole_and_stretched():
    rng = np.random.default_rng(11)
    himax = rng.integers(0, 256, size=(244, 324), dtype=np.uint8)  # stock AI-deck size
    net = imageprep.network_input_from_stream(0, 324, 244, 1, himax.tobytes())
    whole = imageprep.bin_bayer_whole(himax.astype(np.uint16) << 2)
    assert whole.shape == (122, 162, 3)
    assert np.array_equal(whole[..., 0], himax[1::2, 1::2])  # R
    assert np.array_equal(whole[..., 2], himax[0::2, 0::2])  # B
    g = (himax[0::2, 1::2].astype(np.int32) + himax[1::2, 0::2]) >> 1
    assert np.array_equal(whole[..., 1], g)
    assert np.array_equal(net, imageprep.stretch_to_net(whole))


def test_decoded_protocol_images_are_accepted():
    streamer = pytest.importorskip("protocol.streamer")
    rng = np.random.default_rng(12)
    frame = rng.integers(0, 1024, size=(480, 640), dtype=np.uint16)
    buf = streamer.ImageBuffer(
        width=640,
        height=480,
        bpp=2,
        format=streamer.ImageFormat.RAW_BAYER_BGGR,
        frame_id=1,
        t_gap9_us=0,
        sync_tick_ms=0,
        sync_t_gap9_us=0,
        pixels=frame.astype("<u2").tobytes(),
    )
    assert np.array_equal(imageprep.network_input_from_image(buf), bin_bayer_bggr(frame))
    aideck = pytest.importorskip("protocol.aideck")
    ok, jpeg = cv2.imencode(".jpg", np.full((244, 324, 3), 90, dtype=np.uint8))
    assert ok
    header = aideck.AideckImageHeader(324, 244, 1, 1, len(jpeg))
    net = imageprep.network_input_from_image(aideck.AideckImage(header, jpeg.tobytes()))
    assert net.shape == (256, 256, 3) and abs(int(net.mean()) - 90) <= 2
    with pytest.raises(ImageError):
        imageprep.network_input_from_image(object())
