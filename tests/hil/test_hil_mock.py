"""``groundstation hil`` against the live mock over real cflib/UDP.

A 10 s recording of a touring mock is injected into a fresh landed mock whose GAP9 boots
into HIL with the first injected frame (tests/hil/mockhil.py). With the same GAP9 config
every compared RESULTS pose equals the model's bit for bit; with another GAP9 seed the very
first RESULTS diverges; with one injected frame altered on its way to the GAP9 the first
divergence is the first RESULTS fused after that frame.
"""

from __future__ import annotations

import json
import struct

import pytest
from mcap.reader import make_reader

from groundstation import cli
from groundstation.hil import HilConfig, load_frames, run_hil
from groundstation.model_stage import ModelConfig
from tests.hil.mockhil import PARTICLES, SEED, gap9_config, hil_mock, make_recording

RECORD_S = 10.0
MODEL = ModelConfig(particle_num=PARTICLES, seed=SEED, profile="intended")


def _bits(v: float) -> int:
    return struct.unpack("<I", struct.pack("<f", v))[0]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("hil") / "tour.mcap"
    make_recording(path, RECORD_S)
    return path


def test_the_recording_has_the_frames_to_inject(recording):
    frames = load_frames(recording)
    assert frames.tof_frames >= 12 * RECORD_S  # 15 Hz
    assert frames.timestamp_frames >= RECORD_S - 2  # forwarded once a second
    assert frames.decode_errors == 0
    assert all(len(f.data) == 210 for f in frames.frames)
    ticks = [f.tick_ms for f in frames.frames if f.command == 1]
    assert ticks == sorted(ticks)


def test_unperturbed_mock_reproduces_every_results_bit_for_bit(recording):
    frames = load_frames(recording)
    drone, deck = hil_mock(gap9_config())
    with drone:
        summary, comparator = run_hil(HilConfig(drone.crtp_uri, recording, model=MODEL), frames)
        injected = drone.schedule.injected_frames
    assert summary.send_failures == 0
    assert summary.frames_sent == len(frames.frames) == injected
    assert summary.tof_sent == frames.tof_frames
    # 5 Hz of RESULTS for the 10 s of injection
    assert summary.compared >= 35, summary.as_dict()
    assert summary.equal == summary.compared
    assert summary.first_divergence is None
    assert summary.max_divergence_m == 0.0 and summary.max_divergence_rad == 0.0
    comps = comparator.comparisons
    assert all(c.bit_exact and c.dx == 0.0 and c.dy == 0.0 and c.dyaw == 0.0 for c in comps)
    assert all(c.pose_bits()[0] == c.pose_bits()[1] for c in comps)
    # every compared RESULTS is one the mock's GAP9 fused after its HIL boot, in order
    truth = [tuple(map(_bits, (r.pose.x, r.pose.y, r.pose.yaw))) for r in deck.results_after_boot]
    got = [c.pose_bits()[0] for c in comps]
    assert got == truth[: len(got)]
    # fuse points advance with the injected frames; each follows at least one of them
    points = [c.fused_after for c in comps]
    assert points == sorted(points)
    assert points[-1] >= frames.tof_frames - 10


def test_cli_exit_status_is_0_when_every_results_is_equal(recording, tmp_path, capsys):
    out_file = tmp_path / "hil.mcap"
    drone, _ = hil_mock(gap9_config())
    with drone:
        argv = ["hil", "--uri", drone.crtp_uri, "--recording", str(recording), "--rate", "4",
                "--particles", str(PARTICLES), "--seed", str(SEED), "-o", str(out_file)]  # fmt: skip
        status = cli.main(argv)
    out = capsys.readouterr().out
    assert status == 0, out
    assert "first diverging frame: none" in out
    assert "max divergence 0.000000 m, 0.000000 rad" in out
    assert "the drone's predictions match the intended profile" in out
    compared = int(out.split("compared ")[1].split(",")[0])
    assert compared >= 8 and f"equal {compared} " in out
    # the session recording alone gives the same verdict, with the recorded model config
    assert cli.main(["hil", "--check", str(out_file)]) == 0
    again = capsys.readouterr().out
    assert f"compared {compared}, equal {compared} " in again


def test_cli_reports_divergence_of_a_gap9_with_another_seed(recording, tmp_path, capsys):
    out = tmp_path / "hil.mcap"
    drone, deck = hil_mock(gap9_config(perturbed=True))
    with drone:
        argv = ["hil", "--uri", drone.crtp_uri, "--recording", str(recording), "--rate", "2",
                "--particles", str(PARTICLES), "--seed", str(SEED), "-o", str(out), "--json"]  # fmt: skip
        status = cli.main(argv)
    text = capsys.readouterr().out
    assert status == 1, text
    summary = json.loads(text.strip().splitlines()[-2])
    assert summary["compared"] >= 10 and summary["equal"] == 0
    first = summary["first_divergence"]
    # the first affected frame: the first RESULTS the GAP9 fused in the run
    assert first["index"] == 0
    r0 = deck.results_after_boot[0]
    assert first["onboard_bits"] == [f"{_bits(v):08x}" for v in (r0.pose.x, r0.pose.y, r0.pose.yaw)]
    assert first["model_bits"] != first["onboard_bits"]
    assert "first diverging frame: RESULTS 0" in text
    assert "match neither profile" in text  # another seed: no profile explains it
    # the session recording carries the divergence messages, one per compared RESULTS
    with open(out, "rb") as f:
        msgs = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(["/hil/divergence"])]
    assert len(msgs) == summary["compared"]
    assert [m["frame_index"] for m in msgs] == list(range(len(msgs)))
    assert not any(m["bit_exact"] for m in msgs)
    assert all(m["first_divergent_frame"] == 0 for m in msgs)
    with open(out, "rb") as f:
        (recorded,) = [
            json.loads(m.data) for _, _, m in make_reader(f).iter_messages(["/hil/summary"])
        ]
    assert recorded == summary
    # offline, from the recorded frames alone: the same comparisons
    assert cli.main(["hil", "--check", str(out), "--json"]) == 1
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    keys = ("compared", "equal", "first_divergence", "max_divergence_m", "resolved")
    assert {k: again[k] for k in keys} == {k: summary[k] for k in keys}


def test_first_divergence_is_the_first_results_fused_after_an_altered_frame(recording):
    frames = load_frames(recording)
    tamper = 60  # 4 s into the recording (2 s at --rate 2)
    drone, deck = hil_mock(gap9_config(), tamper_tof=tamper)
    with drone:
        summary, comparator = run_hil(
            HilConfig(drone.crtp_uri, recording, rate=2.0, model=MODEL), frames
        )
    assert deck.t_tamper is not None
    # the truth from the mock: the RESULTS the GAP9 fused after the altered frame reached it
    affected = [i for i, t in enumerate(deck.fused_at) if t > deck.t_tamper]
    assert affected and affected[0] >= 8, deck.fused_at
    first_affected = deck.results_after_boot[affected[0]]
    comps = comparator.comparisons
    assert len(comps) >= affected[0] + 8, summary.as_dict()
    first = summary.first_divergence
    assert first is not None
    assert first.index == affected[0]
    assert all(c.bit_exact for c in comps[: first.index])
    pose = first_affected.pose
    assert first.onboard == (pose.x, pose.y, pose.yaw)
    assert first.model != first.onboard
    # it diverged: the model fused it after the latest frame sent (nominal), a later one
    # than the altered frame
    tof = [f for f in frames.frames if f.command == 1]
    assert first.frame_index >= tamper
    assert first.tick_ms == tof[first.frame_index].tick_ms
    assert summary.equal == first.index


def test_cli_names_the_profile_a_deployed_deck_runs(recording, capsys):
    drone, _ = hil_mock(gap9_config(profile="deployed"))
    with drone:
        argv = ["hil", "--uri", drone.crtp_uri, "--recording", str(recording), "--rate", "4",
                "--particles", str(PARTICLES), "--seed", str(SEED)]  # fmt: skip
        status = cli.main(argv)
    out = capsys.readouterr().out
    assert status == 1, out  # diverged from the profile asked for (intended)...
    # ...and the report says which one the drone runs
    assert "the drone's predictions match the deployed profile: run with --profile deployed" in out
