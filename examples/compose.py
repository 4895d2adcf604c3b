"""A task composed with a backend through dlrobo's public API: three sec. 2.8 grasp trials on the PR2.

.venv/bin/python examples/compose.py [--robot pr2|baxter|boxbot] [--trials 3]
"""

import argparse

from dlrobo.compose import open_backend
from dlrobo_grasp.detectors import load_detector
from dlrobo_grasp.plugin import GraspTask
from dlrobo_grasp.robot import run_trials, summary

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("--robot", default="pr2")
parser.add_argument("--trials", type=int, default=3)
args = parser.parse_args()

detector = load_detector("lenz2016")  # the two-stage detector shipped in the repository (or "grconvnet")
# checks that the robot offers what the task needs (a camera and a gripper) before anything starts
with open_backend(args.robot, GraspTask.needs["robot"], command="examples/compose.py") as robot:
    trials, _ = run_trials(robot, detector, args.robot, args.trials, args.trials, seed=0)
result = summary(trials, args.robot, robot.model)
print(f"{args.robot}: {result['success']:.0%} of {result['trials']} grasps held; causes {result['causes']}")
