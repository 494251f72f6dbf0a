"""Cost of telemetry in the control cycle: µs per publish call, against a direct put.

A host loop publishes ``--signals`` values per cycle (a 2.5 kHz loop's state:
currents, positions, errors). A subscriber session is connected on loopback so
every put really leaves. Measured in the same run:

    baseline          a direct, synchronous ``session.put`` of a JSON sample per
                      signal and cycle (what a naive loop would do);
    ours, no decimation   ``Telemetry.publish_host`` of every sample (JSON or f64):
                      the cycle only appends to the bounded queue, the publisher
                      thread does the puts;
    ours, decimated   the same signals at 100 Hz from the 2.5 kHz loop: 24 of 25
                      calls are one float comparison (the row below it builds the
                      values dict once, to show the call alone);
    observer, decimated   ``host_observer``: the values dict is built only when due;
    devices           ``publish_devices`` of three stepper cards (world_state of 4
                      axes each + NMT) every 400 µs of device time at 50 Hz, against
                      calling world_state() and putting each value directly.

Then the stepped tentacle scenario (3 cards, 1 ms cycle, as ``hil run`` builds
it) runs without telemetry and with it attached (``attach_device_side`` plus a
host observer of the nine axis positions), at the default 50 Hz and at every
cycle, as simulated seconds per wall second and their ratio.

Printed as µs per call (best of 3 runs, the queue drained between runs) and as
ratios baseline / ours (higher is better), with the samples dropped by the
bounded queue (the cycle never waits for them).

    python bench/bench_telemetry.py [--cycles N] [--signals K] [--duration S]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import socket
import time
from pathlib import Path

import zenoh

from devices.stepper.card import StepperCard
from hil.bus import open_bus, open_network
from hil.clock import SteppedClock
from hil.host.loop import HostLoop
from hil.host.programs.tentacle import TentacleProgram
from hil.scenario import load_scenario
from hil.telemetry import SignalRule, Telemetry, TelemetryConfig, make_zenoh_config

islice = itertools.islice

LOOP_PERIOD_S = 400e-6  # 2.5 kHz
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "tentacle.toml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def per_call_us(fn, n: int, repeat: int = 3, between=None) -> float:
    """Best of ``repeat`` runs of ``fn(n)``, in µs per call; ``between()`` after each run."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
        if between is not None:
            between()
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20_000)
    parser.add_argument("--signals", type=int, default=8)
    parser.add_argument(
        "--duration", type=float, default=2.0, help="simulated seconds of the tentacle scenario"
    )
    args = parser.parse_args()
    n, k = args.cycles, args.signals
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    names = [f"s{i}" for i in range(k)]
    cycles = itertools.count()  # one clock for every run: host and device time only advance
    rules = [
        SignalRule("host/json_$*", None, "json"),
        SignalRule("host/f64_$*", None, "f64"),
        SignalRule("host/dec_$*", 100.0, "f64"),
        SignalRule("host/obs_$*", 100.0, "f64"),
    ]
    cfg = TelemetryConfig(listen=[endpoint], signals=rules, queue_size=1 << 20)
    print(f"{n} cycles of a 2.5 kHz host loop, {k} signals per cycle, subscriber on loopback")
    with Telemetry(cfg, "bench") as tel:
        sub_session = zenoh.open(make_zenoh_config(TelemetryConfig.client([endpoint])))
        try:
            sub = sub_session.declare_subscriber("hil/**", zenoh.handlers.RingChannel(1 << 16))
            assert tel.wait_for_subscriber("host/x"), "subscriber did not connect"
            session = tel.session
            keys = [f"hil/bench/direct/{name}" for name in names]
            publishers = [
                session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON)
                for key in keys
            ]

            def baseline(count):
                for c in islice(cycles, count):
                    t = c * LOOP_PERIOD_S
                    for key in keys:
                        session.put(
                            key,
                            json.dumps({"t_s": t, "value": float(c)}),
                            encoding=zenoh.Encoding.APPLICATION_JSON,
                        )

            def baseline_publishers(count):
                for c in islice(cycles, count):
                    t = c * LOOP_PERIOD_S
                    for pub in publishers:
                        pub.put(json.dumps({"t_s": t, "value": float(c)}))

            def ours(prefix):
                signal_names = [f"{prefix}_{name}" for name in names]

                def run(count):
                    for c in islice(cycles, count):
                        value = float(c)
                        tel.publish_host({name: value for name in signal_names}, c * LOOP_PERIOD_S)

                return run

            def skip_path(count):
                values = {f"dec_{name}": 1.0 for name in names}  # built once: the call alone
                for c in islice(cycles, count):
                    tel.publish_host(values, c * LOOP_PERIOD_S)

            def observer(count):
                signal_names = [f"obs_{name}" for name in names]
                observe = tel.host_observer(lambda: {name: 1.0 for name in signal_names})
                for c in islice(cycles, count):
                    observe(c, c * LOOP_PERIOD_S)

            def drain():
                tel.flush(30.0)
                while sub.try_recv() is not None:
                    pass

            rows = []
            base = per_call_us(baseline, n, between=drain)
            base_pub = per_call_us(baseline_publishers, n, between=drain)
            for label, fn in (
                ("ours, no decimation, json", ours("json")),
                ("ours, no decimation, f64", ours("f64")),
                ("ours, decimated 100 Hz, f64", ours("dec")),
                ("  same, dict built once", skip_path),
                ("observer, decimated 100 Hz", observer),
            ):
                dropped = tel.dropped
                rows.append((label, per_call_us(fn, n, between=drain), tel.dropped - dropped))
            print(f"  {'baseline: session.put per sample':<36} {base:8.2f} us/cycle")
            print(f"  {'baseline: declared publisher.put':<36} {base_pub:8.2f} us/cycle")
            for label, us, dropped in rows:
                print(
                    f"  {label:<36} {us:8.2f} us/cycle   ratio {base / us:6.1f}   dropped {dropped}"
                )

            clock = SteppedClock(400)
            cards = [StepperCard(node, clock) for node in (4, 5, 6)]

            def devices_baseline(count):
                for c in islice(cycles, count):
                    t = c * LOOP_PERIOD_S
                    for card in cards:
                        for name, value in card.world_state().items():
                            session.put(
                                f"hil/bench/direct/{card.node_id}/{name}",
                                json.dumps({"t_s": t, "value": value}),
                                encoding=zenoh.Encoding.APPLICATION_JSON,
                            )

            def devices_ours(count):
                for c in islice(cycles, count):
                    tel.publish_devices(cards, c * 400)

            dev_base = per_call_us(devices_baseline, max(1, n // 10), between=drain)
            dropped = tel.dropped
            dev_ours = per_call_us(devices_ours, n, between=drain)
            dev_dropped = tel.dropped - dropped
            print(f"  {'devices baseline: 3 cards, direct put':<36} {dev_base:8.2f} us/cycle")
            print(
                f"  {'devices ours, 50 Hz':<36} {dev_ours:8.2f} us/cycle   ratio "
                f"{dev_base / dev_ours:6.1f}   dropped {dev_dropped}"
            )
            print(
                f"  publisher thread: {tel.published} samples handed to Zenoh, "
                f"{tel.dropped} dropped in all"
            )
        finally:
            sub_session.close()
    tentacle(args.duration)


def run_tentacle(duration_s: float, telemetry: TelemetryConfig | None) -> tuple[float, int, int]:
    """Stepped tentacle scenario in one process (as ``hil run`` builds it); returns simulated
    seconds per wall second, samples published and dropped."""
    scenario = load_scenario(SCENARIO)
    cell = scenario.cell
    channel = f"bt{os.getpid() % 10000}{int(time.time() * 1000) % 1000}"
    clock = SteppedClock(cell.cycle_us)
    side = cell.build_side(open_bus(f"inproc:{channel}"), clock, scenario.seed)
    network = open_network(f"inproc:{channel}")
    tel = sub_session = None
    try:
        side.start()
        loop = HostLoop(network, cell.cycle_us, stepped=True)
        program = TentacleProgram(scenario.program_config, network, loop, world=side.world)
        update = program.update
        if telemetry is not None:
            tel = Telemetry(telemetry, cell.name)
            endpoint = telemetry.listen[0]
            sub_session = zenoh.open(make_zenoh_config(TelemetryConfig.client([endpoint])))
            sub = sub_session.declare_subscriber("hil/**", zenoh.handlers.RingChannel(1 << 16))
            assert tel.wait_for_subscriber("host/x"), "subscriber did not connect"
            tel.attach_device_side(side)
            observe = tel.host_observer(
                lambda: {
                    f"axis{i}.position_steps": float(a.position) for i, a in enumerate(program.axes)
                }
            )

            def update(t_s, inner=program.update):  # the host loop's observer hook
                inner(t_s)
                observe(loop.cycle, t_s)

        program.setup()
        n = round(duration_s * 1e6 / cell.cycle_us)
        t0 = time.perf_counter()
        for _ in range(n):
            loop.step(update)
        speed = n * cell.cycle_us * 1e-6 / (time.perf_counter() - t0)
        if tel is None:
            return speed, 0, 0
        tel.flush(10.0)
        while sub.try_recv() is not None:
            pass
        return speed, tel.published, tel.dropped
    finally:
        if tel is not None:
            tel.close()
        if sub_session is not None:
            sub_session.close()
        side.stop()
        network.disconnect()


def tentacle(duration_s: float, rounds: int = 3) -> None:
    print(
        f"stepped tentacle scenario, {duration_s} s simulated, 1 ms cycle, subscriber on "
        f"loopback (best of {rounds} interleaved rounds)"
    )
    variants = [
        ("without telemetry", None),
        ("telemetry, every signal at 50 Hz", []),
        ("telemetry, every signal every cycle", [SignalRule("**", None, "f64")]),
    ]
    best: dict[str, tuple[float, int, int]] = {}
    for _ in range(rounds):  # interleaved, so a busy neighbour slows every variant alike
        for label, rules in variants:
            cfg = (
                None
                if rules is None
                else TelemetryConfig(
                    listen=[f"tcp/127.0.0.1:{free_port()}"], signals=rules, queue_size=1 << 16
                )
            )
            result = run_tentacle(duration_s, cfg)
            if label not in best or result[0] > best[label][0]:
                best[label] = result
    plain = best["without telemetry"][0]
    print(f"  {'without telemetry':<36} {plain:8.2f} x real time")
    for label, rules in variants[1:]:
        speed, published, dropped = best[label]
        print(
            f"  {label:<36} {speed:8.2f} x real time   ratio {speed / plain:5.2f}   "
            f"{published} samples, {dropped} dropped"
        )


if __name__ == "__main__":
    main()
