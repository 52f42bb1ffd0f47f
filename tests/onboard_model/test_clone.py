"""OnboardMcl.clone / state_digest: a branch of the filter is independent of its origin and
two filters in the same state produce the same future (what HIL's fuse-point search needs)."""

from __future__ import annotations

import numpy as np

from onboard_model.map import SemanticMap
from onboard_model.mcl import OnboardMcl

ODOM = (0.5, 0.5, 0.4, 0.0, 0.0, 0.3)


def _ranges(k: int) -> np.ndarray:
    return (np.full(88, 1500) + 37 * k % 400).astype(np.uint16)


def test_clone_is_independent_and_reproduces_the_future():
    mcl = OnboardMcl(SemanticMap.lab(), 256, 7, "intended")
    for k in range(3):
        mcl.on_tof(1000 + 67 * k, (ODOM[0] + 0.05 * k, *ODOM[1:]), _ranges(k))
    twin = mcl.clone()
    assert twin.state_digest() == mcl.state_digest()
    before = mcl.state_digest()
    particles = np.array(mcl.particles)
    for k in range(3, 8):  # only the twin moves on
        twin.on_tof(1000 + 67 * k, (ODOM[0] + 0.05 * k, *ODOM[1:]), _ranges(k))
    assert mcl.state_digest() == before
    assert (np.array(mcl.particles) == particles).all()
    assert twin.state_digest() != before
    for k in range(3, 8):  # the same inputs bring the original to the same state
        mcl.on_tof(1000 + 67 * k, (ODOM[0] + 0.05 * k, *ODOM[1:]), _ranges(k))
    assert mcl.state_digest() == twin.state_digest()
    assert mcl.prediction == twin.prediction
