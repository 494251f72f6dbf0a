"""The safety PLC's scan I/O (``SafetyPlc``: the monitored speeds and 0x2201/0x2202 with
keys built once) against ``ReferenceSafetyPlc`` (the dictionary of ``drive_speeds_mm_s``
and the (sub, value) tables it had before). Both get the same random stream: the inputs
(e-stop, enabling switch, mode selector, light curtain, mats, a person walking in and out),
mode requests by SDO, and the five drives' safe-speed SRDO pairs, now and then late (SCT:
that consumer's safe state, the speed monitoring missing) or stopped. After every scan the
dictionary, the frames sent and the monitor's state must be the same."""

from __future__ import annotations

import random

import pytest

from devices.safety_plc.plc import ReferenceSafetyPlc, SafetyPlc
from hil.clock import SteppedClock
from hil.protocols import cia301 as c
from hil.protocols import jr3_can
from hil.protocols import safe_motion as sm
from hil.protocols import safety_plc_od as od
from hil.protocols import srdo

NODES = (2, 3, 4, 5, 6)
CYCLE_US = 4000


class _Port:
    """Loops frames to the subscribers and keeps what the PLC sent."""

    def __init__(self):
        self.handlers: dict[int, list] = {}
        self.sent: list[tuple[int, bytes]] = []

    def send(self, can_id, data):
        self.sent.append((can_id, bytes(data)))
        for handler in list(self.handlers.get(can_id, ())):
            handler(can_id, data)

    def deliver(self, can_id, data):
        for handler in list(self.handlers.get(can_id, ())):
            handler(can_id, data)

    def subscribe(self, can_id, handler):
        self.handlers.setdefault(can_id, []).append(handler)

    def unsubscribe(self, can_id, handler):
        self.handlers.get(can_id, []).remove(handler)


def plc_of(cls):
    clock = SteppedClock(CYCLE_US)
    plc = cls(1, clock, monitored_nodes=list(NODES), force_sensor_node=32)
    port = _Port()
    plc.attach(port)
    plc.start()
    plc._on_nmt(c.NMT_ID, bytes((c.NmtCommand.START, 0)))
    return plc, clock, port


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fast_scan_gives_the_reference_bits(seed):
    plcs = [plc_of(SafetyPlc), plc_of(ReferenceSafetyPlc)]
    rng = random.Random(seed)
    distance, silent = 3.0, set()
    seen_states, seen_modes = set(), set()
    for k in range(3000):
        distance = min(3.5, max(0.1, distance + rng.uniform(-0.02, 0.02)))
        inputs = {
            "estop_pressed": rng.random() < 0.002,
            "enabling_held": rng.random() < 0.9,
            "mode_selector": rng.choice((1, 2, 3)) if rng.random() < 0.01 else 0,
            "light_curtain_interrupted": rng.random() < 0.01,
            "safety_mat_occupied": distance < 1.1 and rng.random() < 0.9,
            "scanner_distance_m": distance,
        }
        request = rng.choice((1, 2, 3)) if rng.random() < 0.05 else None
        if k > 2000 and rng.random() < 0.01:
            silent ^= {rng.choice(NODES)}  # a drive's SRDO stops (latched: until NMT start)
        force = None
        if k < 2500 or k % 3:  # the JR3's force stream (then it goes stale now and then)
            counts = [rng.randrange(-400, 400) if rng.random() < 0.3 else 0 for _ in range(3)]
            force = jr3_can.encode_data(counts, k & 0xFFFF)
        pairs = []
        if k % 2 == 0:  # every 8 ms
            for node in NODES:
                if node not in silent:
                    speed = rng.choice((0,) * 12 + (3, 120, 140, 160, 260, 700))
                    state = rng.randrange(16)
                    normal = sm.SafeSpeed(speed, rng.choice((140, 250, 650)), state).pack()
                    pairs.append((srdo.default_cob_ids(1, node), srdo.encode_pair(normal)))
        results = []
        for plc, clock, port in plcs:
            for name, value in inputs.items():
                setattr(plc.inputs, name, value)
            if request is not None:
                plc.store.write_value(od.MODE_REQUEST, 0, request)
            clock.step()
            if force is not None:
                port.deliver(jr3_can.cob_id(jr3_can.Op.FORCES, 32), force)
            for (cob_normal, cob_inverted), (normal, inverted) in pairs:
                port.deliver(cob_normal, normal)
                port.deliver(cob_inverted, inverted)
            plc.advance_to(clock.now_us)
            results.append(
                (
                    sorted((key, repr(v)) for key, v in plc.store.values.items()),
                    list(port.sent),
                    (plc.monitor.mode, plc.monitor.stop, plc.monitor.pending),
                )
            )
            port.sent.clear()
            seen_states.update(plc.srdo.consumer_state(n) for n in range(2, 7))
            seen_modes.add((plc.monitor.mode, plc.monitor.stop))
        assert results[0] == results[1], k
    assert {2, 3} <= seen_states  # valid and safe-state consumers
    assert len(seen_modes) >= 6, seen_modes  # modes M1..M3, running and stopped
