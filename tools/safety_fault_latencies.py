"""How fast the safety consumers react to each fault of tests/test_safety_cell.py (stepped, 1 ms).

Prints, per fault, the device time from the fault (as that test defines it: the
faulty frame, the first pair that did not come, the GFC, the input change) to
the first EMCY of the reaction. The tests assert each is within one SCT
(25 ms; a frozen PLC scan: of its watchdog's expiry, tests/test_plc_watchdog.py);
this prints the values for notes and reviews.

    python tools/safety_fault_latencies.py
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import tests.test_safety_cell as T  # noqa: E402 - the test cell and its helpers
from hil.protocols import cia301 as c  # noqa: E402
from hil.protocols import safe_motion as sm  # noqa: E402
from hil.protocols import srdo as s  # noqa: E402


def first(cell, node: int, code: int, after_us: int = 0) -> int:
    return min(f.t_us for f in T.emcys(cell, node, code) if f.t_us >= after_us)


def drives_running():
    cell = T.make_cell((2, 4), factory=T._factory(False))
    T.start_and_enable(cell)
    T.keep_alive(cell, 30)
    return cell


def plc_running():
    cell = T.make_cell((1, 2, 4), factory=T._factory(True))
    T.plc_in_mode(cell, 3)
    T.start_enable_csv(cell)
    return cell


def consumer_faults(out: dict) -> None:
    normal, inverted = s.encode_pair(T.RUN.pack())
    cell = drives_running()
    t0 = cell.clock.now_us
    T.send_command(cell, T.RUN, inverted=bytes((inverted[0] ^ 0x10,)) + inverted[1:])
    out["inverse wrong by one bit"] = first(cell, 2, s.SrdoEmcy.INVERSE_MISMATCH) - t0
    cell.close()
    cell = drives_running()
    t0 = cell.clock.now_us
    cell.send(T.CMD_NORMAL, normal)
    cell.sync(sm.SRVT_MS + 2)
    cell.send(T.CMD_INVERTED, inverted)
    out["copy later than SRVT (from the normal frame)"] = (
        first(cell, 2, s.SrdoEmcy.SRVT_EXCEEDED) - t0
    )
    cell.close()
    cell = drives_running()
    last = max(f.t_us for f in cell.frames if f.can_id == T.CMD_INVERTED)
    cell.sync(40)
    out["no SRDO (from the first missing pair)"] = first(cell, 2, s.SrdoEmcy.SCT_EXPIRED) - (
        last + sm.REFRESH_MS * 1000
    )
    cell.close()
    cell = drives_running()
    t0 = cell.clock.now_us
    cell.send(T.CMD_NORMAL, normal[:5])
    out["short frame"] = first(cell, 2, s.SrdoEmcy.WRONG_LENGTH) - t0
    cell.close()
    cell = drives_running()
    t0 = cell.clock.now_us
    cell.send(s.GFC_ID, b"")
    out["GFC"] = first(cell, 4, s.SrdoEmcy.GFC) - t0
    cell.close()


def plc_faults(out: dict) -> None:
    cell = T.make_cell((1, 2, 4), factory=T._factory(True))
    cell.nodes[1].sdo[s.SIGNATURE_INDEX][1].raw ^= 1
    cell.nmt(c.NmtCommand.START)
    t0 = cell.clock.now_us
    cell.sync(40)
    out["signature mismatch at the PLC (from NMT start)"] = (
        first(cell, 2, s.SrdoEmcy.SCT_EXPIRED) - t0
    )
    cell.close()
    cell = plc_running()
    last = max(f.t_us for f in cell.frames if f.can_id == T.CMD_INVERTED)
    t0 = cell.clock.now_us
    cell.cards[1].inject("silence")
    T.run_plc(cell, 40, start=300)
    out["PLC silenced: SCT expiry (from the first missing pair)"] = first(
        cell, 2, s.SrdoEmcy.SCT_EXPIRED
    ) - (last + sm.REFRESH_MS * 1000)
    out["PLC silenced: heartbeat loss (from the silencing)"] = (
        first(cell, 2, c.EmcyCode.HEARTBEAT_ERROR) - t0
    )
    cell.close()
    cell = plc_running()
    t0 = cell.clock.now_us
    cell.cards[1].inputs.estop_pressed = True
    T.run_plc(cell, 3, start=100)
    out["e-stop press (GFC at the drives)"] = first(cell, 2, s.SrdoEmcy.GFC) - t0
    cell.close()
    cell = plc_running()
    t0 = cell.clock.now_us
    cell.cards[1].inputs.light_curtain_interrupted = True
    T.run_plc(cell, 30, start=200)
    out["light curtain in M3 (OS at the drives)"] = first(cell, 2, sm.SAFETY_STOP_EMCY, t0) - t0
    cell.close()
    cell = plc_running()  # tests/test_plc_watchdog.py: the e-stop is pressed during the freeze
    t0 = cell.clock.now_us
    cell.cards[1].inject("scan_freeze")
    cell.cards[1].inputs.estop_pressed = True
    T.run_plc(cell, 60, start=400)
    t_trip = first(cell, 1, c.EmcyCode.SOFTWARE_RESET_WATCHDOG)
    safe = first(cell, 2, s.SrdoEmcy.SCT_EXPIRED)
    out["PLC scan frozen: watchdog EMCY 0x6010 (from the freeze)"] = t_trip - t0
    out["PLC scan frozen: SCT expiry (from the watchdog)"] = safe - t_trip
    out["PLC scan frozen, e-stop pressed: SCT expiry (from both)"] = safe - t0
    cell.close()


def main() -> None:
    out: dict[str, int] = {}
    consumer_faults(out)
    plc_faults(out)
    for name, us in out.items():
        print(f"{name:55s} {us / 1000:5.1f} ms")


if __name__ == "__main__":
    main()
