"""Study (issue #30): what Baxter's compliance costs in sec. 2.8's trials. The same 100 trials (seed 0, the
same placements: the experimenter's viability grasps do not use the arm) run on Baxter with its joint
friction (the default) and without (a stiff arm, settling within 1 mm).

    .venv/bin/python studies/grasp_baxter_compliance.py [--trials 100] [--friction 0.0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dlrobo.plugins import discover
from dlrobo_grasp.detectors import load_detector
from dlrobo_grasp.robot import run_trials, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--friction", type=float, default=0.0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    registry = discover(env={})
    with registry.create(registry.backends["baxter"], joint_friction=args.friction) as robot:
        done, _ = run_trials(robot, load_detector("lenz2016"), "baxter", args.trials, 30, 0, log=print)
    result = summary(done, "baxter", f"articulated, joint friction {args.friction}")
    print(f"joint friction {args.friction}: {sum(t.held for t in done)} of {result['trials']} held "
          f"({result['success']:.2f}); causes {result['causes']}")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({k: v for k, v in result.items() if k != "rows"} | {"rows": result["rows"]}))


if __name__ == "__main__":
    main()
