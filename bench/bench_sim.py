"""Wall time per simulated second: the plant alone and each controller in closed loop.

Runs every case several times side by side in one process and prints medians and the ratio to real time.
Target (default robot, paper-shuttle, 1 ms plant step, 250 Hz control): at most 1.0 s of wall time per
simulated second for every closed loop.

    python bench/bench_sim.py [--repeats 3] [--duration 10]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from pcwmodel import Robot, simulate
from pcwmodel.control import CONTROLLERS
from pcwmodel.kinematics import trailing_steer
from pcwmodel.plant import Plant


def plant_alone(robot: Robot, duration_s: float) -> float:
    """Open loop: constant drive torques from rest, wheels trailing along +y."""
    plant = Plant(robot, 1e-3)
    state = plant.initial_state(phi=trailing_steer(robot, [0.0, 1.0, 0.0]))
    torque = np.zeros(2 * robot.n)
    torque[1::2] = 0.5
    start = time.perf_counter()
    for _ in range(int(round(duration_s / plant.h))):
        state, _ = plant.step(state, torque)
    return time.perf_counter() - start


def closed_loop(robot: Robot, controller: str, duration_s: float) -> float:
    start = time.perf_counter()
    simulate("paper-shuttle", controller, robot, duration_s=duration_s)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    args = parser.parse_args()
    robot = Robot.default()
    cases = {"plant alone": lambda: plant_alone(robot, args.duration)}
    for name in CONTROLLERS:
        cases[f"closed loop {name}"] = lambda name=name: closed_loop(robot, name, args.duration)
    times: dict[str, list[float]] = {k: [] for k in cases}
    for rep in range(args.repeats):  # interleave the cases so machine noise hits all of them alike
        for name, run in cases.items():
            times[name].append(run())
        print(f"repeat {rep + 1}/{args.repeats} done", flush=True)
    base = statistics.median(times["plant alone"])
    print(f"\n{'case':22s} {'median wall (s)':>16s} {'wall s / sim s':>15s} {'vs plant alone':>15s}")
    for name, samples in times.items():
        med = statistics.median(samples)
        print(f"{name:22s} {med:16.2f} {med / args.duration:15.3f} {med / base:15.2f}")
    worst = max(statistics.median(v) for k, v in times.items() if k != "plant alone") / args.duration
    print(f"\nworst closed loop: {worst:.3f} s wall per simulated s (target <= 1.0): {'met' if worst <= 1.0 else 'NOT met'}")


if __name__ == "__main__":
    main()
