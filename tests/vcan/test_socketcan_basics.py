"""Smoke tests of the vcan tier itself: python-can and can-utils on a real kernel's vcan0.

If these pass, the kernel's CAN stack (AF_CAN raw sockets, vcan, frame
ordering) and the third-party peers the tier uses (candump, cansend) work
wherever the tier runs, so failures in other vcan tests are the project's own.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import time

import can
import pytest

pytestmark = pytest.mark.vcan

FRAME_COUNT = 100
CANDUMP_LOG_LINE = re.compile(
    r"\((?P<time_s>\d+\.\d+)\) (?P<iface>\S+) (?P<can_id>[0-9A-F]+)#(?P<data>[0-9A-F]*)"
)


def numbered_frame(i: int) -> can.Message:
    """Frame i of a run: standard and extended IDs, 0..8 data bytes, contents derived from i."""
    extended = i % 3 == 0
    return can.Message(
        arbitration_id=(0x1ABC_D000 + i) if extended else (0x100 + i),
        is_extended_id=extended,
        data=bytes((i * 7 + k) & 0xFF for k in range(i % 9)),
    )


def identity(message: can.Message) -> tuple[int, bool, bytes]:
    return message.arbitration_id, message.is_extended_id, bytes(message.data)


def test_hundred_frames_from_one_bus_arrive_at_another_in_order_with_ids_and_data(
    open_socketcan_bus,
):
    receiver = open_socketcan_bus()
    sender = open_socketcan_bus()
    sent = [numbered_frame(i) for i in range(FRAME_COUNT)]

    for message in sent:
        sender.send(message)
    received = [receiver.recv(timeout=2.0) for _ in sent]

    assert None not in received, (
        f"only {sum(m is not None for m in received)} of {FRAME_COUNT} frames arrived"
    )
    assert [identity(m) for m in received] == [identity(m) for m in sent]
    assert receiver.recv(timeout=0.1) is None


@pytest.mark.skipif(
    not (shutil.which("candump") and shutil.which("cansend")),
    reason="can-utils not installed (apt-get install can-utils)",
)
def test_candump_logs_the_frame_cansend_puts_on_vcan(vcan_iface):
    candump = subprocess.Popen(
        ["candump", "-L", "-n", "1", vcan_iface], stdout=subprocess.PIPE, text=True
    )
    try:
        # candump binds its socket some time after it starts: send until it has logged one frame.
        deadline = time.monotonic() + 10.0
        while candump.poll() is None and time.monotonic() < deadline:
            subprocess.run(["cansend", vcan_iface, "123#DEADBEEF"], check=True)
            try:
                candump.wait(timeout=0.2)
            except subprocess.TimeoutExpired:
                pass
        assert candump.poll() == 0, "candump logged no frame within 10 s"
        log_line = candump.stdout.read().strip()
    finally:
        candump.kill()
        candump.wait()

    match = CANDUMP_LOG_LINE.fullmatch(log_line)
    assert match, f"unexpected candump -L line: {log_line!r}"
    assert match["iface"] == vcan_iface
    assert int(match["can_id"], 16) == 0x123
    assert bytes.fromhex(match["data"]) == b"\xde\xad\xbe\xef"
    assert abs(float(match["time_s"]) - time.time()) < 60.0
