"""Working with the published Nano-SMCL firmware as it is (issue 8).

That firmware sends nothing on the app channel: the ground gets its log variables
(:mod:`.logplan`, :mod:`.rows`), its console text (:mod:`.console`) and, from older ETH-PBL
apps, the port-1 'C'/'D' stream (:mod:`protocol.nanosmcl`, :class:`.console.LegacyStreamTap`).
:mod:`.persona` lets the mock drone pretend to be that firmware. See
docs/nano-smcl-firmware.md.

:func:`session_stages` is the one call ``record``/``run --firmware nano-smcl`` need.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class NanoSmclStages:
    """What a session adds for the unmodified firmware.

    ``log_blocks`` go to the RadioLink. In the core loop a processor's derived messages reach
    only the processors after it, so ``before_model`` (row assembler, row feeder, console
    processor) must come before the model stage and ``after_model`` (the console/model
    comparison) after it. ``sinks`` go beside the others.
    """

    log_blocks: tuple
    before_model: list
    after_model: list
    sinks: list


def session_stages(period_ms: int | None = None, *, confirm: bool = True,
                   legacy_buffer_size: int | None = None) -> NanoSmclStages:  # fmt: skip
    from groundstation.nanosmcl.console import (
        ConsoleModelComparison,
        ConsoleProcessor,
        LegacyStreamTap,
    )
    from groundstation.nanosmcl.logplan import log_plan, nano_smcl_log_blocks
    from groundstation.nanosmcl.rows import RowAssembler, RowFeeder

    return NanoSmclStages(
        log_blocks=nano_smcl_log_blocks(period_ms),
        before_model=[
            RowAssembler(log_plan(period_ms)),
            RowFeeder(confirm=confirm),
            ConsoleProcessor(),
        ],  # fmt: skip
        after_model=[ConsoleModelComparison()],
        sinks=[LegacyStreamTap(legacy_buffer_size)],
    )
