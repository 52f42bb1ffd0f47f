"""Working with the published Nano-SMCL firmware as it is (issue 8).

That firmware sends nothing on the app channel: the ground gets its log variables
(:mod:`.logplan`, :mod:`.rows`), its console text (:mod:`.console`) and, from older ETH-PBL
apps, the port-1 'C'/'D' stream (:mod:`protocol.nanosmcl`, :class:`.console.LegacyStreamTap`).
:mod:`.persona` lets the mock drone pretend to be that firmware. See
docs/nano-smcl-firmware.md.
"""
