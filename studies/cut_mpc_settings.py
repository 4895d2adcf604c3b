"""Why does DeepMPC cut slower than tuned stiffness control here? Its settings, on items the table never sees.

    python studies/cut_mpc_settings.py [--model M] [--items 3] [--seed 5000] [--json J]

On the four hardest materials (lemon, potato, thick carrot, apple), items drawn with a seed that
`cut rates` does not use (its items come from seed 1000), each cut by the tuned stiffness controller (tuned
as `cut rates` tunes it) and by DeepMPC under variants of what is
ours to choose: the optimiser's steps per 10 ms sample, its step size, the force bounds, the cost's
weight on the final height, the sawing range. Lockstep clock, so every number is reproducible.
"""

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from _probe import finish, log

from dlrobo.compose import open_backend
from dlrobo_cut.mpc import ControlLoop, CostParams
from dlrobo_cut.plugin import SHIPPED_MODEL
from dlrobo_cut.rates import HARDEST, items, tune_for_class

DEFAULT = CostParams()
#: name -> (cost parameters, AdaGrad steps per sample)
VARIANTS = {
    "default (6 steps, 2 N, Fx 12, Fz -30..0)": (DEFAULT, 6),
    "2 steps a sample": (DEFAULT, 2),
    "12 steps a sample": (DEFAULT, 12),
    "step 4 N": (replace(DEFAULT, step_n=4.0), 6),
    "Fx bound 20 N": (replace(DEFAULT, fx_max_n=20.0), 6),
    "final-height weight 50": (replace(DEFAULT, gamma=50.0), 6),
    "sawing half-range 3 cm": (replace(DEFAULT, saw_half_range_m=0.03), 6),
}


def study(model: Path, n_items: int, seed: int, max_seconds: float) -> dict:
    backend = open_backend("pr2", ("force_control",), command="studies/cut_mpc_settings.py")
    backend.connect()
    try:
        loop = ControlLoop(backend, max_seconds)
        rows = {}
        for material in HARDEST:
            params, _ = tune_for_class(loop, material)
            scenes = items(material, n_items, seed)
            rates = {"tuned stiffness": []}
            for scene in scenes:
                backend.reset(material=material, **scene)
                rates["tuned stiffness"].append(loop.stiffness(params, material, "tuned").rate_cm_s)
            for name, (cost, steps) in VARIANTS.items():
                rates[name] = []
                for scene in scenes:
                    backend.reset(material=material, **scene)
                    cut = loop.deepmpc(str(model), material, cost=cost, iterations_per_sample=steps)
                    rates[name].append(cut.rate_cm_s)
                tuned = np.mean(rates["tuned stiffness"])
                log(f"{material}: {name} {np.mean(rates[name]):.2f} cm/s (tuned {tuned:.2f})")
            rows[material] = rates
    finally:
        backend.close()
    names = ["tuned stiffness", *VARIANTS]
    mean = {n: float(np.mean([np.mean(rows[m][n]) for m in HARDEST])) for n in names}
    return {"model": str(model), "items": n_items, "seed": seed, "max_seconds": max_seconds,
            "robot": f"{backend.name}-{backend.model}", "rows": rows, "hardest_mean_cm_s": mean}  # fmt: skip


def markdown(result: dict) -> str:
    names = list(result["hardest_mean_cm_s"])
    lines = [f"Four hardest, {result['items']} held-out items each (seed {result['seed']}), `{result['robot']}`, "
             f"model {result['model']}; cm/s", "", "| controller | " + " | ".join(HARDEST) + " | mean |",
             "|---|" + "---|" * (len(HARDEST) + 1)]  # fmt: skip
    for n in names:
        cells = [f"{np.mean(result['rows'][m][n]):.2f}" for m in HARDEST]
        lines.append(f"| {n} | {' | '.join(cells)} | {result['hardest_mean_cm_s'][n]:.2f} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=SHIPPED_MODEL)
    parser.add_argument("--items", type=int, default=3)
    parser.add_argument("--seed", type=int, default=5000)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    return finish(lambda: study(args.model, args.items, args.seed, args.seconds), markdown, args.json)


if __name__ == "__main__":
    sys.exit(main())
