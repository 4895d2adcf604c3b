"""Speed of the articulated robots (issue #30): physics steps per second with the control loop, seconds per
grasp execution and per `grasp run` trial, after a warm-up; the goal is at most 5 s a trial on 2 cores.

    .venv/bin/python studies/bench_robots.py [--robots pr2 baxter] [--trials 10] [--json out.json]

Steps per second are of one robot's physics scene at 500 Hz with its joint drives and gravity feed-forward
(`Arm.step`), the real-time factor is simulated seconds per wall second; a trial is everything `grasp run`
does for it (placements, the experimenter's viability grasps, the frame, detection, the execution).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from dlrobo.plugins import discover
from dlrobo_grasp.detectors import load_detector
from dlrobo_grasp.robot import run_trials
from dlrobo_sapien.grasping import Placement

GOAL_S = 5.0


def steps_per_second(backend, seconds: float = 2.0) -> dict:
    world = backend.world
    _, arm, _ = world.new_trial(backend.objects[0], Placement(0.3, 0.3, 0.0), 0.08)
    arm.hold(0.2)  # warm-up
    steps = round(seconds / arm.dt)
    start = time.perf_counter()
    arm.hold(seconds)
    wall = time.perf_counter() - start
    return {"steps_per_s": steps / wall, "real_time_factor": seconds / wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robots", nargs="+", default=["pr2", "baxter"])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--distinct", type=int, default=3, help="objects (the thesis: 30 for 100 trials)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    registry = discover(env={})
    pair = load_detector("lenz2016")
    report = {}
    for name in args.robots:
        with registry.create(registry.backends[name]) as robot:
            robot.experimenter().clear()
            robot.capture_rgbd()  # the render scene and the robot built
            physics = steps_per_second(robot)
            run_trials(robot, pair, name, 1, 1, seed=99, log=lambda s: None)  # warm-up
            start = time.perf_counter()
            done, _ = run_trials(robot, pair, name, args.trials, args.distinct, seed=7, log=lambda s: None)
            per_trial = (time.perf_counter() - start) / args.trials
            lab = robot.experimenter()
            lab.place(0, 0.0, 0.0, 0.0)
            grasp = []
            for k in range(3):
                from dlrobo.types import GraspCommand, Pose  # noqa: PLC0415

                point = robot.world.table_origin() + np.array([0.0, 0.0, 0.01 + 0.01 * k])
                command = GraspCommand(Pose.from_yaw(point, 0.0), np.array([0.0, 0.0, -1.0]), 0.08)
                start = time.perf_counter()
                robot.grasp(command)
                grasp.append(time.perf_counter() - start)
        report[name] = {**physics, "grasp_execution_s": float(np.median(grasp)), "trial_s": per_trial,
                        "trial_vs_goal": per_trial / GOAL_S, "trials": len(done)}  # fmt: skip
        r = report[name]
        print(f"{name}: {r['steps_per_s']:.0f} physics steps/s ({r['real_time_factor']:.2f}x real time); "
              f"one grasp execution {r['grasp_execution_s']:.2f} s; one trial {r['trial_s']:.2f} s "
              f"({r['trial_vs_goal']:.2f} of the {GOAL_S:.0f} s goal; {args.trials} trials, "
              f"{args.distinct} objects)")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
