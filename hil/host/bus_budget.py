"""The bus budget of a host program's cyclic traffic, and the start-up warning when it overflows.

Each cycle carries one SYNC, the TPDOs the drivers configured and the host's
RPDOs; :func:`cycle_budget` adds their worst-case-stuffed lengths
(``hil.protocols.can_timing``) from each driver's ``cyclic_frame_sizes()``.
Heartbeats, EMCY and SDO traffic are asynchronous and not counted (a 100 ms
heartbeat is 0.06 % of 1 Mbit/s).
"""

from __future__ import annotations

import logging

from hil.protocols import can_timing

log = logging.getLogger("hil")


def cycle_budget(drivers, cycle_us: int, bitrate_bps: int = 1_000_000) -> can_timing.CycleBudget:
    dlcs = [0]  # SYNC
    for driver in drivers:
        dlcs += driver.cyclic_frame_sizes()
    return can_timing.cycle_budget(dlcs, cycle_us, bitrate_bps)


def budget_metrics(budget: can_timing.CycleBudget) -> dict:
    return {
        "bus_frames_per_cycle": budget.frames,
        "bus_bits_per_cycle": budget.bits,
        "bus_load_pct": round(budget.load * 100, 1),
    }


def warn_if_over_budget(budget: can_timing.CycleBudget, what: str, hint: str) -> None:
    """Say so at start-up when the cyclic traffic does not fit the cycle."""
    if not budget.fits:
        log.warning("%s: %s. %s", what, budget.describe(), hint)
