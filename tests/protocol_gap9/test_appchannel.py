"""App-channel fragmentation (DESIGN 2.2): vectors, loss, duplicates, reordering, wrap,
expiry, malformed fragments."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.appchannel import (
    EXPIRY_S,
    Fragment,
    Fragmenter,
    Reassembler,
    decode_fragment,
    fragment_message,
)
from protocol.errors import DecodeError, LengthError, RangeError, SequenceError, TruncatedError

FRAME = bytes(range(210))


def hand_fragments(message: bytes, seq: int) -> list[bytes]:
    """DESIGN 2.2 written out: [seq][index << 4 | count - 1] + up to 28 bytes."""
    chunks = [message[i : i + 28] for i in range(0, len(message), 28)] or [b""]
    return [bytes([seq, i << 4 | (len(chunks) - 1)]) + c for i, c in enumerate(chunks)]


def test_a_210_byte_frame_is_8_fragments_as_the_design_draws_them():
    frags = fragment_message(FRAME, 7)
    assert frags == hand_fragments(FRAME, 7)
    assert len(frags) == 8
    assert [f[1] for f in frags] == [0x07, 0x17, 0x27, 0x37, 0x47, 0x57, 0x67, 0x77]
    assert [len(f) for f in frags] == [30] * 7 + [2 + 14]


def test_decode_fragment_vector():
    assert decode_fragment(b"\x09\x35abc") == Fragment(seq=9, index=3, count=6, data=b"abc")
    assert Fragment(9, 3, 6, b"abc").encode() == b"\x09\x35abc"


@pytest.mark.parametrize(
    ("payload", "error", "field", "offset"),
    [
        (b"", TruncatedError, "header", 0),
        (b"\x01", TruncatedError, "header", 1),
        (b"\x01\x00" + bytes(29), LengthError, "data", 30),
        (b"\x01\x32", RangeError, "index", 1),
        (b"\x01\xf0", RangeError, "index", 1),
    ],
)
def test_malformed_fragments_are_counted_and_raised(payload, error, field, offset):
    with pytest.raises(error) as exc:
        decode_fragment(payload)
    assert (exc.value.field, exc.value.offset) == (field, offset)
    r = Reassembler()
    with pytest.raises(error):
        r.push(payload, 0.0)
    assert r.stats.bad_fragments == 1
    assert r.pending == 0


def test_fragmenter_numbers_messages_and_wraps():
    f = Fragmenter(start_seq=254)
    seqs = [f.fragment(b"x")[0][0] for _ in range(4)]
    assert seqs == [254, 255, 0, 1]
    assert f.next_seq == 2


def test_encoders_refuse_invalid_input():
    with pytest.raises(ValueError):
        fragment_message(bytes(449), 0)
    with pytest.raises(ValueError):
        fragment_message(b"", 256)
    with pytest.raises(ValueError):
        Fragment(0, 2, 2, b"").encode()
    with pytest.raises(ValueError):
        Fragment(0, 0, 1, bytes(29)).encode()
    with pytest.raises(ValueError):
        Fragmenter(300)


def test_in_order_reversed_and_shuffled_all_complete():
    for order in (list(range(8)), list(range(7, -1, -1)), [3, 0, 7, 1, 6, 2, 5, 4]):
        r = Reassembler()
        frags = fragment_message(FRAME, 42)
        out = []
        for i in order:
            out += r.push(frags[i], 0.01 * i)
        assert out == [FRAME]
        assert r.stats.completed == 1 and r.pending == 0


def test_single_fragment_and_empty_messages():
    r = Reassembler()
    assert r.push(fragment_message(b"hello", 3)[0], 0.0) == [b"hello"]
    assert r.push(fragment_message(b"", 4)[0], 0.0) == [b""]
    assert r.stats.completed == 2


def test_duplicates_are_dropped_before_and_after_completion():
    r = Reassembler()
    frags = fragment_message(FRAME, 1)
    out = []
    for i, f in enumerate(frags[:4] + frags[2:3] + frags[4:] + frags[5:6]):
        out += r.push(f, 0.001 * i)
    assert out == [FRAME]
    assert r.stats.duplicates == 2
    assert r.pending == 0  # the late duplicate did not start a new message


def test_a_lost_fragment_expires_after_200_ms():
    r = Reassembler()
    frags = fragment_message(FRAME, 5)
    for f in frags[:-1]:
        assert r.push(f, 1.0) == []
    assert r.expire(1.0 + EXPIRY_S / 2) == []
    errors = r.expire(1.0 + EXPIRY_S + 1e-9)
    assert len(errors) == 1 and isinstance(errors[0], SequenceError)
    assert "missing [7]" in errors[0].message
    assert r.stats.expired == 1 and r.pending == 0
    # The missing fragment arriving late does not resurrect the message.
    assert r.push(frags[-1], 1.5) == []
    assert r.pending == 1


def test_push_expires_old_messages_by_itself():
    r = Reassembler()
    frags = fragment_message(FRAME, 5)
    r.push(frags[0], 0.0)
    r.push(fragment_message(b"x" * 40, 6)[0], 0.5)
    assert r.stats.expired == 1
    assert r.pending == 1  # only seq 6 is waiting


def test_sequence_wrap_over_many_messages_with_reordering_inside_each():
    rng = random.Random(1)
    fragmenter = Fragmenter()
    r = Reassembler()
    messages = [rng.randbytes(210) for _ in range(600)]
    out = []
    for k, m in enumerate(messages):
        frags = fragmenter.fragment(m)
        rng.shuffle(frags)
        for f in frags:
            out += r.push(f, k * 0.066)
    assert out == messages
    assert r.stats.completed == 600 and r.stats.duplicates == 0 and r.stats.expired == 0


def test_a_new_message_with_a_reused_number_supersedes_a_stale_partial():
    r = Reassembler()
    old = fragment_message(b"A" * 210, 9)
    new = fragment_message(b"B" * 210, 9)
    r.push(old[0], 0.0)
    r.push(old[1], 0.0)
    out = []
    for f in new:
        out += r.push(f, 0.1)
    assert out == [b"B" * 210]
    assert r.stats.superseded == 1


def test_a_reused_number_right_after_completion_is_a_new_message_not_a_duplicate():
    # At high message rates the number comes round within the 200 ms window.
    r = Reassembler()
    out = []
    for payload in (b"A" * 60, b"B" * 60):
        for f in fragment_message(payload, 200):
            out += r.push(f, 0.0)
    assert out == [b"A" * 60, b"B" * 60]
    assert r.stats.duplicates == 0


def test_flush_reports_incomplete_messages():
    r = Reassembler()
    r.push(fragment_message(FRAME, 1)[0], 0.0)
    r.push(fragment_message(FRAME, 2)[3], 0.0)
    errors = r.flush()
    assert len(errors) == 2 and all(isinstance(e, SequenceError) for e in errors)
    assert r.stats.expired == 2 and r.pending == 0


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.binary(min_size=0, max_size=448), min_size=1, max_size=12),
    st.randoms(use_true_random=False),
    st.integers(0, 6),
)
def test_any_order_and_duplication_within_the_window_gives_the_same_messages(messages, rnd, n_dup):
    fragmenter = Fragmenter(start_seq=250)  # crosses the wrap
    frags = [f for m in messages for f in fragmenter.fragment(m)]
    dups = [rnd.choice(frags) for _ in range(n_dup)]
    stream = frags + dups
    rnd.shuffle(stream)
    r = Reassembler()
    out = []
    for i, f in enumerate(stream):
        out += r.push(f, i * 1e-4)
    assert sorted(out) == sorted(messages)
    assert r.stats.completed == len(messages)
    # A duplicate arriving before its message completed, or after, is counted either way.
    assert r.stats.duplicates == n_dup
    assert r.pending == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=40))
def test_arbitrary_payloads_raise_only_decode_errors(payloads):
    r = Reassembler()
    bad = 0
    for i, p in enumerate(payloads):
        try:
            out = r.push(p, i * 0.05)
        except DecodeError:
            bad += 1
        else:
            assert all(isinstance(m, bytes) for m in out)
    assert r.stats.bad_fragments == bad


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=448), st.integers(0, 255))
def test_fragment_round_trip(message, seq):
    frags = fragment_message(message, seq)
    assert frags == hand_fragments(message, seq)
    decoded = [decode_fragment(f) for f in frags]
    assert [d.encode() for d in decoded] == frags
    assert b"".join(d.data for d in decoded) == message
