"""The verify CLI: exit 0 on the golden traces, a precise report on a corrupted one."""

import hashlib
from pathlib import Path

import numpy as np

from onboard_model import verify

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"


def run(capsys, *args):
    code = verify.main([str(a) for a in args] + ["--no-progress"])
    return code, capsys.readouterr()


def test_seq_a_and_seq_b_verify(capsys):
    for name, n in (("seq_a", 560), ("seq_b", 212)):
        code, out = run(capsys, GOLDEN / f"{name}.inputs.npz", GOLDEN / f"{name}.trace.npz")
        assert code == 0, out.out
        assert f"events bit-exact: {n}/{n}" in out.out
        assert "divergence" not in out.out


def _corrupt(tmp_path, rng_event=None, particle=None):
    with np.load(GOLDEN / "seq_b.trace.npz") as d:
        t = {k: np.array(d[k]) for k in d.files}
    if rng_event is not None:
        t["event_rng"][rng_event] ^= 1
    if particle is not None:
        event, index, field = particle
        k = list(t["checkpoint_event_idx"]).index(event)
        cp = t["checkpoint_particles"]
        cp[k, index, field] = np.nextafter(cp[k, index, field], np.float32(np.inf))
        t["event_sha256"][event] = hashlib.sha256(cp[k].tobytes()).hexdigest()
    path = tmp_path / "bad.trace.npz"
    np.savez(path, **t)
    return path


def test_corrupted_rng_is_reported_with_the_next_checkpoint(tmp_path, capsys):
    bad = _corrupt(tmp_path, rng_event=30, particle=(50, 7, 3))
    code, out = run(capsys, GOLDEN / "seq_b.inputs.npz", bad)
    assert code == 1
    text = out.out
    assert "first divergence at event 30 (resample, row 63)" in text
    assert "differs in: rng" in text
    assert "rng state:" in text and "[DIFFERENT]" in text
    assert "last matching checkpoint: event 25" in text
    assert "next checkpoint, event 50" in text
    assert "first differing particle 7, field w" in text
    assert "1 of 1024 particles differ" in text
    assert "events bit-exact: 210/212" in text


def test_corrupted_particle_at_a_checkpoint_is_pinpointed(tmp_path, capsys):
    bad = _corrupt(tmp_path, particle=(25, 100, 0))
    code, out = run(capsys, GOLDEN / "seq_b.inputs.npz", bad)
    assert code == 1
    text = out.out
    assert "first divergence at event 25" in text
    assert "differs in: sha256" in text
    assert "particles at the divergent event" in text
    assert "first differing particle 100, field x" in text
    # both bit patterns are printed, one ulp apart
    line = next(ln for ln in text.splitlines() if "first differing particle" in ln)
    hexes = [int(tok.strip("(),"), 16) for tok in line.split() if tok.startswith("(0x")]
    assert len(hexes) == 2 and abs(hexes[0] - hexes[1]) == 1
    assert "events bit-exact: 211/212" in text


def test_missing_file_is_a_usage_error(tmp_path, capsys):
    code, out = run(capsys, tmp_path / "nope.npz", GOLDEN / "seq_b.trace.npz")
    assert code == 2
    assert "no such file" in out.err


def test_row_diagnostics_point_at_the_first_differing_row(tmp_path, capsys):
    with np.load(GOLDEN / "seq_b.trace.npz") as d:
        t = {k: np.array(d[k]) for k in d.files}
    t["event_kind"][40] = 3  # claim a fuse where the model (rightly) has a resample
    t["row_trigger"][70] ^= 1
    path = tmp_path / "kind.trace.npz"
    np.savez(path, **t)
    code, out = run(capsys, GOLDEN / "seq_b.inputs.npz", path)
    assert code == 1
    assert "first divergence at event 40 (fuse, row 73)" in out.out
    assert "model event is resample, row 73" in out.out
    assert "differs in: kind" in out.out
    assert "row 70: trigger model 0, trace 1" in out.out
    assert "events bit-exact: 211/212" in out.out
