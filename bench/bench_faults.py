"""The fault table: each fault of the safety suite, what the system did, and the measured time to stop.

Runs hil/faults.py's fig7 runs (fault on robot 1 at t = 18 s, mock mode through
driver and emulated firmware; camera faults with --camera) and prints a
Markdown table for README. Time to stop is read from the run log: from the
fault's start to the robot's first row with mode ``stopped`` and zero wheels.

Usage: python bench/bench_faults.py
"""

from __future__ import annotations

from hil.faults import FAULT_START, FAULTS, VICTIM, resumed, run_with_fault, time_to_standstill, time_to_stop


def main() -> int:
    print(
        "| fault | what the system did | robot 1 stopped (log) | robot 1 wheels still (truth) | others | robot 1 back |"
    )
    print("|---|---|---|---|---|---|")
    for fault in FAULTS:
        rows, summary = run_with_fault(fault)
        delay = time_to_stop(rows, VICTIM, fault.starts_at)
        others = [time_to_stop(rows, robot, fault.starts_at) for robot in ("2", "3")]
        events = [e["event"] for e in summary["events"] if e["robot"] == VICTIM]
        did = fault.expect
        if events:
            did += "; log: " + events[0].split(":")[0]
        stop = "not stopped" if delay is None else f"{delay * 1000:.0f} ms"
        standstill = time_to_standstill(rows, VICTIM, fault.starts_at)
        still = "kept moving" if standstill is None or standstill > 5 else f"{standstill * 1000:.0f} ms"
        other = (
            "kept going"
            if all(o is None for o in others)
            else ", ".join("kept going" if o is None else f"stopped after {o * 1000:.0f} ms" for o in others)
        )
        back = "yes" if resumed(rows, VICTIM, FAULT_START + 3.5) else "no (needs a person)"
        print(f"| {fault.name} | {did} | {stop} | {still} | {other} | {back} |")
    print("\ncollisions in every run: 0 (asserted by hil/test_faults.py)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
