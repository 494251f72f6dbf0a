"""Replaying a recording against the host program or the virtual devices, frame by frame.

``hil replay FILE [--against host|devices] [--timing original|fast]`` reads an
MCAP recording (:mod:`hil.recording.recorder`) or a python-can log (candump ``.log``,
Vector ``.asc`` and ``.blf``, and the other formats ``can.LogReader`` reads)
and re-runs one side of it:

- ``--against devices`` (default): the scenario's cell is rebuilt (same devices,
  same world seed) and the recorded host-to-device (``rx``) frames are fed to
  its device side one at a time. The dispatcher runs each frame to completion,
  so every frame the devices send in answer is emitted before the next is fed;
  each is compared with the next recorded device-to-host (``tx``) frame.
- ``--against host``: the scenario's host program (drivers and controllers)
  runs on an in-process bus whose other end is a replay peer. Each frame the
  host sends is compared with the next recorded ``rx`` frame; then the peer
  delivers the recorded ``tx`` frames that followed it, up to the next ``rx``
  frame (synchronously: the host loop's barrier finds its TPDOs). The boot-up
  frames recorded before the host's first frame are delivered first. The
  host loop runs until the recording has no more host frames.

Comparison. A stepped-time recording (the device clock is a multiple of the
cycle period at every frame) is compared exactly: same frames (CAN ID and
data), same order, same virtual time (the device clock; the host peer keeps it
like the devices do, one period per SYNC). A real-time recording is compared
by content and order within a tolerance window ``W`` (default 20 ms or two
cycle periods, whichever is longer, see :func:`default_window_us`;
``--window-us``; printed): a frame matches the earliest unmatched
expected frame with the same CAN ID and data whose recorded time is within
``W`` of the replay's position in the recording, so frames of one ID keep
their order and frames of different IDs may swap within ``W``. Against
devices, the replay clock follows the recorded times (it is set to each
recorded frame's time before that frame is processed), and where the recording
shows a device frame that nothing fed so far explains (a heartbeat, a timer,
an event) the devices are advanced to that time, as the real-time ticker did,
so heartbeats and timers fire where they did. The recorded time
of a frame is when the device side saw it, not the instant a device read its
clock, and ticks that sent nothing leave no trace: axes moving in a real-time
recording can come out a step apart in replay, which is reported as the
divergence it is. Record stepped runs for regression tests; real-time replays
suit set-up and protocol traffic, and the host side (which sees the recorded
device frames and so behaves the same).

The first divergence is reported (exit code 1) with the recorded frame's index
(0-based, counting the CAN frames of the recording), its time, its cycle (the
number of SYNCs recorded up to it), the CAN ID with its meaning (decoded by
:mod:`hil.protocols.canopen_decode` from the nodes' EDS), and the expected and
received bytes. A clean replay prints how many frames were compared (exit 0).
A signal (SIGINT, SIGTERM, SIGKILL) cuts a recording wherever the run is, so
the last cycle (from the last recorded SYNC on) is compared only as far as it
goes unless the recording's ``hil.recording.end`` says ``complete``
(:mod:`hil.recording.compare`): a divergence there ends the replay with "recording ends
mid-cycle N (...); compared up to the last complete cycle N-1" (exit 0);
one before it still fails.

The scenario comes from the recording's metadata (``scenario``: a path
relative to the repository; seed and time mode too), but only when it
resolves inside the checkout (symlinks followed) and its SHA-256 is the
recorded ``source_sha256``: the metadata is untrusted, so any other path, or a
file changed since the recording, is refused (exit 2) with a message asking
for ``--scenario FILE``, which overrides it; python-can logs, which carry no
metadata, need it.

Modules: :mod:`~hil.recording.sources` reads the recording (untrusted input: limits,
offsets, checked metadata), :mod:`~hil.recording.replay_devices` and
:mod:`~hil.recording.replay_host` run the two sides, :mod:`~hil.recording.compare` matches
frames and finds the first divergence, :mod:`~hil.recording.report` prints it. This module
resolves the scenario and runs the whole replay as ``hil replay`` does.
"""

from __future__ import annotations

from pathlib import Path

from hil.recording.compare import ReplayResult, is_stepped
from hil.recording.mcap_reader import ReadLimits
from hil.recording.metadata import REPO_ROOT
from hil.recording.replay_devices import replay_devices
from hil.recording.replay_host import replay_host
from hil.recording.report import format_result
from hil.recording.sources import Recording, ReplayUsageError, open_recording


def _trusted_scenario(rec: Recording, recorded: str) -> Path:
    """The scenario file the metadata names, if replay may open it: inside the checkout
    (symlinks resolved) and with the SHA-256 the recording gives; else ReplayUsageError."""
    import hashlib

    named = f"the scenario file named by the recording's metadata ({recorded[:200]!r})"
    path = (REPO_ROOT / recorded).resolve()
    if not path.is_relative_to(REPO_ROOT):
        raise ReplayUsageError(
            f"{rec.path}: {named} is outside the checkout ({REPO_ROOT}); "
            "replay opens only scenarios inside it whose SHA-256 matches "
            "the recording: pass --scenario FILE"
        )
    if not path.is_file():
        raise ReplayUsageError(
            f"{rec.path}: {named} not found (tried {path}); pass --scenario FILE"
        )
    recorded_sha = rec.metadata.get("source_sha256", "")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if digest != recorded_sha:
        why = (
            f"its SHA-256 is {digest[:16]}..., the recording's source_sha256 "
            f"{recorded_sha[:16] or '(none)'}..."
            if recorded_sha
            else "the recording gives no source_sha256 to check it against"
        )
        raise ReplayUsageError(
            f"{rec.path}: {named} is not the file the recording was made "
            f"from ({why}); pass --scenario FILE"
        )
    return path


def resolve_scenario(rec: Recording, override: str | Path | None, *, need_program: bool):
    """The scenario a recording came from: ``--scenario``, else its metadata (only a file
    inside the checkout whose SHA-256 matches: the metadata is untrusted)."""
    from hil.config import ConfigError
    from hil.scenario import load_scenario

    if override is not None:
        path = Path(override)
        if not path.exists():
            raise ReplayUsageError(f"scenario file named by --scenario not found (tried {path})")
    else:
        recorded = rec.metadata.get("scenario") or rec.metadata.get("cell_file")
        if not recorded and rec.metadata.get("cell") == "default" and not need_program:
            from types import SimpleNamespace

            from hil.cell import default_cell  # hil up without --cell: the default cell

            return SimpleNamespace(cell=default_cell(), seed=0, path=None), None
        if not recorded:
            raise ReplayUsageError(
                f"{rec.path}: the recording names no scenario ({rec.format} files carry no "
                "metadata); pass --scenario FILE"
            )
        path = _trusted_scenario(rec, recorded)
    try:
        scenario = load_scenario(path)
    except ConfigError as err:
        if not need_program:  # a plain cell file is enough to rebuild the devices
            from types import SimpleNamespace

            from hil.cell import parse_cell
            from hil.config import load_toml

            try:
                return SimpleNamespace(
                    cell=parse_cell(load_toml(path), path), seed=0, path=path
                ), path
            except ConfigError:
                pass
        hint = (
            " (replay --against host needs a scenario file: a cell plus its host program)"
            if need_program
            else ""
        )
        raise ReplayUsageError(f"{err}{hint}") from None
    return scenario, path


def detect_stepped(rec: Recording, cycle_us: int, sample: int = 5000) -> bool:
    """Stepped when the recording says so, else when every frame time is a multiple of the
    cycle period (python-can logs; checks the first ``sample`` frames)."""
    mode = rec.metadata.get("time_mode")
    if mode in ("stepped", "realtime"):
        return mode == "stepped"
    times = []
    for f in rec.frames():
        times.append(f.t_us)
        if len(times) >= sample:
            break
    return is_stepped(times, cycle_us)


def replay(
    path: str | Path,
    *,
    against: str = "devices",
    timing: str = "fast",
    scenario_file: str | Path | None = None,
    window_us: int | None = None,
    progress=None,
    patch_devices=None,
    patch_program=None,
    limits: ReadLimits | None = None,
) -> ReplayResult:
    rec = open_recording(path, limits)
    try:
        scenario, _path = resolve_scenario(rec, scenario_file, need_program=against == "host")
        stepped = detect_stepped(rec, scenario.cell.cycle_us)
    except BaseException:
        rec.close()
        raise
    if rec.format == "mcap":  # detect_stepped may have consumed the MCAP iterator: reopen
        rec.close()
        rec = open_recording(path, limits)
    seed = rec.metadata.get("seed")
    notes: list[str] = []
    if against == "devices":
        result = replay_devices(
            rec,
            scenario,
            stepped=stepped,
            timing=timing,
            window_us=window_us,
            seed=int(seed) if seed else None,
            progress=progress,
            patch_devices=patch_devices,
        )
    elif against == "host":
        result = replay_host(
            rec,
            scenario,
            stepped=stepped,
            timing=timing,
            window_us=window_us,
            progress=progress,
            patch_program=patch_program,
        )
    else:
        raise ReplayUsageError(f"--against {against!r}; accepted: host, devices")
    result.notes[:0] = notes
    if rec.truncated:
        result.notes.append(
            f"note: {path}: {rec.truncated}; replayed the frames of its complete chunks"
        )
    return result


def main_replay(args) -> int:
    """``hil replay`` (called by hil.cli)."""
    from hil.console import frame_progress

    progress = frame_progress(f"replay {Path(args.file).name}")
    result = replay(
        args.file,
        against=args.against,
        timing=args.timing,
        scenario_file=args.scenario,
        window_us=args.window_us,
        progress=progress,
        limits=getattr(args, "limits", None),
    )
    print(format_result(result))
    return 0 if result.ok else 1
