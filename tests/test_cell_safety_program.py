"""The cell_safety program's per-cycle test for "operation enabled" (the statusword's
bits under ``State.OPERATION_ENABLED``'s mask) is ``State.from_statusword``'s answer for
every statusword that decodes; a word that decodes to no state still raises there, as it
did (the program asks ``from_statusword`` whenever the bits say "not enabled")."""

from __future__ import annotations

from hil.host.programs.cell_safety import _ENABLED_BITS, _ENABLED_MASK
from hil.protocols.cia402 import State


def test_the_enabled_bits_are_the_decoded_state():
    decoded = 0
    for word in range(1 << 16):
        try:
            state = State.from_statusword(word)
        except ValueError:
            assert word & _ENABLED_MASK != _ENABLED_BITS  # the program asks, and it raises
            continue
        decoded += 1
        assert (word & _ENABLED_MASK == _ENABLED_BITS) == (state is State.OPERATION_ENABLED)
    assert decoded > 1 << 13  # (12288 of the 65536 words name a state)
