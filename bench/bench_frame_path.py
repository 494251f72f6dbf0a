"""CPU per frame through the whole stepped frame path: device send, bus, host decode.

Three stepper cards (the tentacle's cell) on the in-process bus with their host
drivers configured as the tentacle program does (three synchronous TPDOs per
card), started and enabled. The cards' firmware (``step``, ``on_sync_latched``)
is replaced by no-ops, so what is timed is the stack only:

    cycle   one host-loop cycle: SYNC from the host, the dispatcher's fan-out,
            each card's CANopen base and PDO engine sampling and sending its
            TPDOs, the host's receive path and barrier, every driver's ``read``;
            reported per frame (SYNC + nine TPDOs = ten frames a cycle);
    tpdo    one device TPDO through the dispatcher and the bus into the host's
            receive path (as the barrier and the drivers see it);
    sync    one host frame sent as the loop sends SYNC (``send_cyclic``), into the
            device side, to a CAN-ID no device subscribes to.

Against the floor measured in the same run: building a ``can.Message``, and a
dict dispatch plus ``struct.unpack`` (what a frame costs at the least in Python).
Process CPU, best of three; read the ratios.

    python bench/bench_frame_path.py [--cycles N]

Against a baseline (the old form, measured in the same run): ``--baseline REV`` (a git
revision, extracted with ``git archive`` into a temporary directory) or ``--baseline
DIR`` (a source tree). Each round runs this bench in a fresh process on the baseline
tree and on this one, in alternating order (ABBA), and the medians of the rounds are
compared; ``--scenarios NAME ...`` adds those scenarios stepped (process CPU per cycle
of a plain run, and the frame-path layers of a ``--profile`` run, ``hil.profile``):

    python bench/bench_frame_path.py --baseline f8d5d16 --rounds 5 \\
        --scenarios tentacle current_step --duration 1 [--calls]

``--calls`` counts the function calls per cycle of each scenario as well (cProfile, in
the first round): deterministic, so a comparison that CPU time on a loaded machine blurs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from benchlib import export_revision

# As the `hil` command does, before numpy loads: single-threaded BLAS (process CPU would
# count OpenBLAS's idle workers otherwise).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import can  # noqa: E402

NODES = (4, 5, 6)
CYCLE_US = 2000
FRAMES_PER_CYCLE = 1 + 3 * len(NODES)
ROOT = Path(__file__).resolve().parents[1]
#: the layers of hil.profile that are the frame path (both sides)
FRAME_LAYERS = ("dispatch", "pdo", "device base", "bus", "host canopen", "host loop")


def best_us(fn, calls: int, repeat: int = 3) -> float:
    """Best of ``repeat`` runs of ``calls`` calls of ``fn``, process CPU µs per call."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        best = min(best, time.process_time() - t0)
    return best / calls * 1e6


def build(channel: str):
    from devices.stepper.card import StepperCard
    from drivers.canopen_master import start_all_nodes
    from drivers.stepper_card import StepperCardDriver
    from hil.bus import open_bus, open_network
    from hil.clock import SteppedClock
    from hil.device_side import DeviceSide
    from hil.host.loop import HostLoop

    clock = SteppedClock(CYCLE_US)
    side = DeviceSide(open_bus(f"inproc:{channel}"), clock, [StepperCard(n, clock) for n in NODES])
    side.start()
    network = open_network(f"inproc:{channel}")
    loop = HostLoop(network, CYCLE_US, stepped=True)
    drivers = [StepperCardDriver(network, n) for n in NODES]
    ids = {d.node_id: d.configure_cyclic_state(cycle_us=CYCLE_US) for d in drivers}
    start_all_nodes(network)
    for driver in drivers:
        loop.add_driver(driver, ids[driver.node_id])
    for device in side.devices:  # the stack only: no firmware
        device.step = lambda now_us: None
        device.on_sync_latched = lambda: None
    loop.run_cycles(20)
    return side, network, loop, drivers, ids


def measure_stack(cycles: int) -> dict[str, float]:
    """The stack's figures in this process (the tree on ``sys.path``)."""
    try:
        from drivers.canopen_master import send_cyclic
    except ImportError:  # a tree from before send_cyclic (a baseline): canopen's send_message

        def send_cyclic(network, can_id, data):
            network.send_message(can_id, data)

    side, network, loop, drivers, ids = build("bench-frames")
    frames0 = side.dispatcher.frames_rx + side.dispatcher.frames_tx
    cycle = best_us(loop.step, cycles)
    frames = side.dispatcher.frames_rx + side.dispatcher.frames_tx - frames0
    per_cycle = frames / (3 * cycles)
    assert round(per_cycle) == FRAMES_PER_CYCLE, per_cycle

    cob = ids[NODES[0]][0]
    data = bytes(8)
    send = side.dispatcher.send
    tpdo = best_us(lambda: send(cob, data), cycles * 3)
    # a host frame as the loop sends SYNC, to a CAN-ID no device subscribes to
    sync = best_us(lambda: send_cyclic(network, 0x7F, b""), cycles * 3)
    # the per-frame floor: a can.Message, and a dict dispatch + struct.unpack
    message = best_us(
        lambda: can.Message(arbitration_id=cob, data=data, is_extended_id=False), cycles * 3
    )
    codec = struct.Struct("<HHH")
    table = {cob: lambda d: codec.unpack_from(d)}
    floor = best_us(lambda: table[cob](data), cycles * 3)
    side.stop()
    network.disconnect()
    return {
        "cycle_us": cycle,
        "frames_per_cycle": per_cycle,
        "per_frame_us": cycle / per_cycle,
        "tpdo_us": tpdo,
        "sync_us": sync,
        "message_us": message,
        "floor_us": floor,
    }


def measure_scenario(name: str, duration_s: float) -> dict[str, float]:
    """A scenario stepped: process CPU per cycle (plain run) and the frame-path layers
    (``--profile`` run)."""
    from hil.scenario import load_scenario, run_scenario

    scenario = load_scenario(Path("scenarios") / f"{name}.toml")
    duration = min(duration_s, scenario.duration_s)
    plain = run_scenario(scenario, duration_s=duration)
    profiled = run_scenario(scenario, duration_s=duration, profile=True).profile
    out = {"cpu_us": plain.cpu_s * 1e6 / plain.cycles, "cycle_us": scenario.cell.cycle_us}
    for layer in FRAME_LAYERS:
        out[layer] = profiled.layers.get(layer, 0.0)
    out["frame path"] = sum(out[layer] for layer in FRAME_LAYERS)
    out["profiled total"] = profiled.total_us
    return out


#: where a call is counted as the frame path's (our modules), by path suffix
FRAME_PATH_FILES = (
    "devices/canopen/pdo.py",
    "devices/canopen/node.py",
    "devices/canopen/objects.py",
    "devices/canopen/srdo.py",
    "devices/base.py",
    "devices/cia402.py",
    "hil/dispatch.py",
    "hil/inproc.py",
    "hil/device_side.py",
    "hil/bus.py",
    "drivers/canopen_master.py",
    "drivers/cia402.py",
    "<field setter",
)
LIBRARY_PARTS = ("/canopen/", "/can/", "threading.py")


def count_calls(name: str, duration_s: float) -> dict[str, float]:
    """Function calls per cycle of a scenario stepped (deterministic, unlike CPU time on a
    shared machine): cProfile's call counts of a run of ``duration_s`` less those of a run
    of half of it (set-up cancels), by where the called function lives: the frame path's
    modules, canopen + python-can + threading, everything."""
    import cProfile

    from hil.scenario import load_scenario, run_scenario

    scenario = load_scenario(Path("scenarios") / f"{name}.toml")
    duration = min(duration_s, scenario.duration_s)
    run_scenario(scenario, duration_s=duration / 2)  # warm: EDS cache, imports, designs

    def counted(d: float) -> tuple[int, dict[str, int]]:
        profile = cProfile.Profile()
        profile.enable()
        result = run_scenario(scenario, duration_s=d)
        profile.disable()
        counts = {"frame path": 0, "canopen, python-can, threading": 0, "all": 0}
        for entry in profile.getstats():
            where = getattr(entry.code, "co_filename", "")
            counts["all"] += entry.callcount
            if any(part in where for part in FRAME_PATH_FILES):
                counts["frame path"] += entry.callcount
            elif any(part in where for part in LIBRARY_PARTS):
                counts["canopen, python-can, threading"] += entry.callcount
        return result.cycles, counts

    cycles_full, full = counted(duration)
    cycles_half, half = counted(duration / 2)
    cycles = max(1, cycles_full - cycles_half)
    return {key: (full[key] - half[key]) / cycles for key in full}


def print_stack(r: dict[str, float], cycles: int) -> None:
    floor = r["floor_us"]
    print(f"frame path, 3 stepper cards without firmware, {cycles} cycles (process CPU)")
    print(
        f"  cycle       {r['cycle_us']:7.2f} us   ({r['frames_per_cycle']:.0f} frames)  "
        f"{r['per_frame_us']:5.2f} us per frame"
    )
    print(f"  tpdo        {r['tpdo_us']:7.2f} us per frame (device send -> host receive)")
    print(f"  sync        {r['sync_us']:7.2f} us per frame (host send -> device side)")
    print(
        f"  floor: can.Message {r['message_us']:.2f} us, "
        f"dict dispatch + struct.unpack {floor:.2f} us"
    )
    print(
        f"  ratios: per frame / floor {r['per_frame_us'] / floor:.1f}, "
        f"tpdo / floor {r['tpdo_us'] / floor:.1f}, sync / floor {r['sync_us'] / floor:.1f}"
    )


# --- against a baseline ---------------------------------------------------------------
def baseline_tree(spec: str, workdir: Path) -> Path:
    """A directory with the baseline's sources: ``spec`` itself, or a git revision of this
    repository extracted into ``workdir``."""
    path = Path(spec)
    if path.is_dir():
        return path.resolve()
    target = workdir / "baseline"
    target.mkdir()
    return export_revision(spec, target)


def run_worker(tree: Path, args, calls: bool) -> dict:
    """This bench in a fresh process on ``tree``'s sources; its figures as a dict."""
    command = [sys.executable, str(Path(__file__).resolve()), "--worker", "--cycles"]
    command += [str(args.cycles), "--duration", str(args.duration)]
    if args.scenarios:
        command += ["--scenarios", *args.scenarios]
    if calls:
        command += ["--calls"]
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run(command, cwd=tree, env=env, check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def compare(args) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        base = baseline_tree(args.baseline, Path(tmp))
        trees = {"baseline": base, "this tree": ROOT}
        runs: dict[str, list[dict]] = {label: [] for label in trees}
        load0 = os.getloadavg()
        for k in range(args.rounds):
            order = list(trees) if k % 2 == 0 else list(trees)[::-1]
            for label in order:
                runs[label].append(run_worker(trees[label], args, calls=args.calls and k == 0))
            print(f"  round {k + 1}/{args.rounds} done", file=sys.stderr, flush=True)
        load1 = os.getloadavg()

    def median(label: str, *path: str) -> float:
        values = []
        for run in runs[label]:
            value = run
            for key in path:
                value = value[key]
            values.append(value)
        return statistics.median(values)

    print(
        f"frame path against {args.baseline}: medians of {args.rounds} rounds, each tree in "
        f"a fresh process, ABBA order; process CPU; load average {load0[0]:.1f} before, "
        f"{load1[0]:.1f} after (2 cores shared)"
    )
    print()
    print("| stack (3 stepper cards, no firmware) | baseline | this tree | speed-up |")
    print("|---|---|---|---|")
    for key, label in (
        ("cycle_us", "one cycle (SYNC + 9 TPDOs, 3 bases, 3 driver reads), us"),
        ("per_frame_us", "per frame of that cycle, us"),
        ("tpdo_us", "a device TPDO into the host's table and barrier, us"),
        ("sync_us", "a host frame (as SYNC is sent) into the device side, us"),
        ("message_us", "floor: can.Message, us"),
        ("floor_us", "floor: dict dispatch + struct.unpack, us"),
    ):
        old, new = median("baseline", "stack", key), median("this tree", "stack", key)
        print(f"| {label} | {old:.2f} | {new:.2f} | {old / new:.2f}x |")
    if not args.scenarios:
        return
    print()
    print(
        "| scenario (cycle) | CPU us per cycle: baseline | this tree | speed-up "
        "| frame-path layers (profiled, us per cycle): baseline | this tree |"
    )
    print("|---|---|---|---|---|---|")
    for name in args.scenarios:
        old = median("baseline", "scenarios", name, "cpu_us")
        new = median("this tree", "scenarios", name, "cpu_us")
        cycle = runs["baseline"][0]["scenarios"][name]["cycle_us"]
        layers = []
        for label in trees:
            layers.append(
                ", ".join(
                    f"{layer} {median(label, 'scenarios', name, layer):.0f}"
                    for layer in FRAME_LAYERS
                )
            )
        print(
            f"| {name} ({cycle} us) | {old:.0f} | {new:.0f} | {old / new:.2f}x "
            f"| {layers[0]} | {layers[1]} |"
        )
    if not args.calls:
        return
    print()
    print(
        "| scenario | calls per cycle, frame path: baseline | this tree "
        "| canopen, python-can, threading: baseline | this tree | all: baseline | this tree |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in args.scenarios:
        cells = []
        for key in ("frame path", "canopen, python-can, threading", "all"):
            for label in trees:
                cells.append(f"{runs[label][0]['calls'][name][key]:.0f}")
        print(f"| {name} | " + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3000)
    parser.add_argument("--baseline", help="git revision or source tree to compare against")
    parser.add_argument("--rounds", type=int, default=3, help="rounds per tree (--baseline)")
    parser.add_argument("--scenarios", nargs="*", default=[], help="scenario names (--baseline)")
    parser.add_argument("--duration", type=float, default=1.0, help="simulated s per scenario")
    parser.add_argument(
        "--calls",
        action="store_true",
        help="also count function calls per cycle of each scenario (deterministic; cProfile)",
    )
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.baseline:
        compare(args)
        return
    stack = measure_stack(args.cycles)
    if args.worker:
        scenarios = {name: measure_scenario(name, args.duration) for name in args.scenarios}
        calls = {}
        if args.calls:
            calls = {name: count_calls(name, args.duration) for name in args.scenarios}
        print(json.dumps({"stack": stack, "scenarios": scenarios, "calls": calls}))
        return
    print_stack(stack, args.cycles)


if __name__ == "__main__":
    main()
