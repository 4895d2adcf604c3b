"""How predictable are recorded cuts from what a dynamics model is given? The simulator as the oracle.

    python studies/cut_replay.py [DATA] [--cuts 24] [--seed 0] [--json J]

Replays recorded cuts open loop on the PR2 cutting station: the same material, knife and item, driven by
the recorded 100 Hz forces (each 10 ms mean held for its ten 1 ms control steps). While the replay still
matches the record (position within 0.05 mm), it starts from the recorded state exactly; its deviation
0.5 s later is then the error of a predictor that knows the full state and gets exactly the force blocks
a model gets. Printed per recording setting: that error, the fraction of windows still matched, and for
windows that start up to 1 mm off the record, how much the deviation grows over 0.5 s (the sensitivity
of the dynamics to a small error in the state).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from dlrobo.compose import open_backend
from dlrobo.errors import DlroboError
from dlrobo.files import atomic_write_json
from dlrobo.types import EndEffectorWrench
from dlrobo_cut.data import UnusableCut, load_cut

HORIZON = 50  # samples at 100 Hz: 0.5 s
MATCHED_M = 5e-5
NEAR_M = 1e-3


def replay(backend, cut, steps_per_sample: int) -> np.ndarray:
    h = cut.header
    backend.reset(material=h["material"], knife=h["knife"], temperature_c=h["temperature_c"], size=h["size"],
                  toughness=h["toughness"])  # fmt: skip
    positions = [backend.end_effector_state().pose.position.copy()]
    for force in cut.force[1:]:  # sample j holds the mean force of the 10 ms before it
        for _ in range(steps_per_sample):
            backend.act(EndEffectorWrench(force=force.astype(float)))
        positions.append(backend.end_effector_state().pose.position.copy())
    return np.array(positions)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default="out/cut-data", type=Path)
    parser.add_argument("--cuts", type=int, default=24)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    files = sorted((args.data / "cuts").glob("cut_*.npz"))
    if not files:
        print(f"no cuts in {args.data / 'cuts'}", file=sys.stderr)
        return 2
    try:
        backend = open_backend("pr2", ("force_control",), command="studies/cut_replay.py")
        backend.connect()
    except DlroboError as exc:
        print(exc, file=sys.stderr)
        return 2
    steps = round(0.01 / float(backend.limits["control_period_s"]))
    picks = np.random.default_rng(args.seed).choice(len(files), min(args.cuts, len(files)), replace=False)
    per_setting: dict[str, dict[str, list]] = {}
    skipped = 0
    for k in sorted(picks):
        try:
            cut = load_cut(files[k])
        except UnusableCut:
            skipped += 1
            continue
        deviation = np.linalg.norm(replay(backend, cut, steps) - cut.position, axis=1)
        matched = deviation[:-HORIZON] < MATCHED_M
        near = deviation[:-HORIZON] < NEAR_M
        entry = per_setting.setdefault(cut.setting, {"errors_mm": [], "matched": [], "growth_mm": []})
        entry["errors_mm"] += (deviation[HORIZON:][matched] * 1000).tolist()
        entry["growth_mm"] += ((deviation[HORIZON:] - deviation[:-HORIZON])[near] * 1000).tolist()
        entry["matched"].append(float(matched.mean()))
    backend.close()
    summary = {
        setting: {
            "cuts": len(e["matched"]),
            "matched_windows_fraction": float(np.mean(e["matched"])),
            "oracle_error_at_0.5s_mm": float(np.mean(e["errors_mm"])) if e["errors_mm"] else None,
            "growth_over_0.5s_from_within_1mm_mm": float(np.mean(e["growth_mm"])) if e["growth_mm"] else None,
        }
        for setting, e in sorted(per_setting.items())
    }
    doc = {"skipped_cuts": skipped, "settings": summary}
    print(json.dumps(doc, indent=1))
    if args.json:
        atomic_write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
