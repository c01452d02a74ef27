"""A longer fuzzing campaign than test/test_fuzz.py: `python bench/fuzz.py --minutes N`.

Half the time in-process (mutated RobotState / RobotCommand / TCP frames and streams against the
spec's oracle, test/fuzz_support.py), half over loopback against a simulator: mutated and
spoofed command datagrams and mutated TCP streams, checking after each round that the simulator
counted every rejection, ran nothing, and still streams and answers. Prints the count per class
and every failure (exit status 1 if any). Loopback only (run with the variables of the README).
"""

from __future__ import annotations

import argparse
import collections
import random
import socket
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "test")]

from fuzz_support import (  # noqa: E402
    check_decode,
    check_stream,
    command_problem,
    exchange,
    frame_problem,
    mutate,
    random_ops,
    sample_command,
    sample_reply,
    sample_request,
    sample_state,
    split_stream,
    state_problem,
)
from helpers import loopback_address  # noqa: E402

from rci_driver import protocol as wire  # noqa: E402
from rci_driver.sim import SimProcess  # noqa: E402

HARMLESS = (wire.Command.GET_MOTOR_STATE, wire.Command.GET_SAFETY_STOP_STATE,
            wire.Command.GET_DI_STATE)


def in_process(rng: random.Random, counts: collections.Counter) -> None:
    """One round of each parser against its oracle."""
    data = mutate(sample_state(rng), random_ops(rng))
    counts["state " + check_decode(wire.decode_state, data, state_problem(data))] += 1
    data = mutate(sample_command(rng), random_ops(rng))
    counts["command " + check_decode(wire.decode_command, data, command_problem(data))] += 1
    request = sample_request(rng)
    data = mutate(request, random_ops(rng))
    counts["request " + check_decode(wire.decode_request, data, frame_problem(data))] += 1
    frame = wire.decode_request(request)
    data = mutate(sample_reply(rng, frame.command, frame.command_id), random_ops(rng))
    counts["reply " + check_decode(wire.decode_reply, data, frame_problem(data, True))] += 1
    stream = mutate(b"".join(sample_request(rng) for _ in range(rng.randrange(6))),
                    random_ops(rng) if rng.random() < 0.7 else [])
    counts[f"stream {check_stream(stream, rng.randint(1, 300))[1] or 'ok'}"] += 1


def udp_round(sim, client: socket.socket, spoof: socket.socket, rng: random.Random,
              counts: collections.Counter) -> None:
    before = sim.control.status()["counters"]
    expected = collections.Counter()
    for _ in range(50):
        spoofed = rng.random() < 0.3
        data = (rng.randbytes(rng.randrange(1500)) if rng.random() < 0.2
                else mutate(sample_command(rng), random_ops(rng)))
        (spoof if spoofed else client).sendto(data, (sim.address, sim.port))
        kind = ("rejected_sources" if spoofed else
                "malformed_udp" if command_problem(data) else "idle_commands")
        expected[kind] += 1
        counts["udp " + kind] += 1
    after = sim.control.status()["counters"]
    for k, v in expected.items():
        assert after[k] - before[k] == v, f"sim counted {after[k] - before[k]} {k}, sent {v}"
    assert after["commands_executed"] == before["commands_executed"], "a command ran"
    assert after["states_sent"] > before["states_sent"], "the stream stopped"


def tcp_round(sim, rng: random.Random, counts: collections.Counter) -> None:
    prefix = b"".join(sample_request(rng, HARMLESS) for _ in range(rng.randrange(3)))
    stream = prefix + mutate(sample_request(rng), random_ops(rng))
    frames, problem = split_stream(stream)
    valid = []
    for f in frames:
        if frame_problem(f) is not None:
            problem = problem or "frame"
            break
        valid.append(wire.decode_request(f))
    if any(f.command not in HARMLESS for f in valid):
        counts["tcp skipped (valid non-query frame)"] += 1
        return
    before = sim.control.status()["counters"]
    replies, closed = exchange((sim.address, sim.port), stream, rng.randint(1, 200), len(valid),
                               end_stream=problem in (None, "truncated"))
    assert len(replies) == len(valid), f"{len(replies)} of {len(valid)} replies"
    assert closed, "the connection stayed open"
    after = sim.control.status()["counters"]
    assert after["malformed_tcp"] - before["malformed_tcp"] == (problem is not None)
    assert after["tcp_requests"] - before["tcp_requests"] == len(valid)
    counts[f"tcp {problem or 'ok'}"] += 1


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=None)
    a = p.parse_args()
    seed = a.seed if a.seed is not None else random.SystemRandom().randrange(2**32)
    rng = random.Random(seed)
    counts: collections.Counter = collections.Counter()
    failures: list[str] = []
    half = a.minutes * 30.0

    def attempt(fn, *args) -> None:
        try:
            fn(*args)
        except Exception:  # noqa: BLE001 - every failure is reported, the campaign goes on
            failures.append(traceback.format_exc(limit=3))
            counts["FAILURE " + fn.__name__] += 1

    end = time.monotonic() + half
    while time.monotonic() < end:
        attempt(in_process, rng, counts)
    with SimProcess("xMatePro7") as sim:
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client.bind((sim.client_address, sim.client_port))
        host = loopback_address()
        while host in (sim.address, sim.client_address):
            host = loopback_address()
        spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        spoof.bind((host, 0))
        end = time.monotonic() + half
        while time.monotonic() < end:
            attempt(udp_round, sim, client, spoof, rng, counts)
            attempt(tcp_round, sim, rng, counts)
        st = sim.control.status()
        alive = sim.running() and st["counters"]["states_sent"] > 0
        client.close()
        spoof.close()
    print(f"seed {seed}, {a.minutes:g} min; simulator alive at the end: {alive}")
    for k, v in sorted(counts.items()):
        print(f"  {k:45s} {v:9d}")
    for f in failures[:10]:
        print("FAILURE:\n" + f)
    print(f"{len(failures)} failure(s)")
    return 1 if failures or not alive else 0


if __name__ == "__main__":
    sys.exit(main())
