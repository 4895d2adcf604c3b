"""`dlrobo cut collect`: cuts recorded at 100 Hz on a force-controlled robot, in the thesis's three settings.

Cut i is drawn from the seed sequence (seed, i): its material cycles through the library (so every
material gets the same share), the item is scaled in size (0.85-1.15) and toughness (0.8-1.25), its
temperature is room temperature +- 3 C, and the setting is fixed-parameter stiffness control (35%),
stiffness control tuned for fast cutting (15%; only for the 8 TUNED materials, others fall back to
randomised) or parameters randomised per stroke (the rest). The tuned parameters are found first by a
grid search for the fastest complete cut on each tuned material (recorded in the manifest).

A cut ends when the knife reaches the board or after `max_seconds`. Each is one file
cuts/cut_NNNNN.npz (position and force, (n, 3) each, and a JSON header), written atomically; a
records.jsonl log makes the collection resumable; manifest.json (format, version) is written last.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes, atomic_write_json, output_directory
from dlrobo.records import RecordLog
from dlrobo.types import EndEffectorWrench
from dlrobo.workers import Pool, map_jobs
from dlrobo_cut.controllers import FIXED, TUNING_GRID, StiffnessController, StiffnessParams, random_params

FORMAT, VERSION = "dlrobo-cuts", 1
RATE_HZ = 100
TUNED = ("potato", "carrot_thick", "apple", "lemon", "cheddar", "tofu", "butter", "banana")
BOARD_REACHED_M = 5e-4
#: preset -> (cuts, longest cut in s, materials: None = the whole library)
PRESETS = {"thesis": (1488, 10.0, None), "tiny": (32, 4.0, ("butter", "carrot_thick", "lemon", "potato"))}
_STATE: dict = {}


@dataclass(frozen=True)
class CutSpec:
    index: int
    material: str
    setting: str  # fixed | tuned | random
    size: float
    toughness: float
    temperature_c: float
    knife: str


def plan(total: int, seed: int, materials: list[str], knife: str) -> list[CutSpec]:
    specs = []
    for i in range(total):
        rng = np.random.default_rng([seed, i, 0])
        material = materials[i % len(materials)]
        draw = rng.uniform()
        setting = "fixed" if draw < 0.35 else "tuned" if draw < 0.5 and material in TUNED else "random"
        specs.append(
            CutSpec(
                i,
                material,
                setting,
                float(rng.uniform(0.85, 1.15)),
                float(rng.uniform(0.8, 1.25)),
                float(20.0 + rng.uniform(-3.0, 3.0)),
                knife,
            )
        )
    return specs


def record_cut(backend, spec: CutSpec, params: StiffnessParams, seed: int, max_seconds: float) -> dict:
    """Run one cut on a connected backend; positions and the mean force sent over each 10 ms sample."""
    backend.reset(
        material=spec.material,
        knife=spec.knife,
        temperature_c=spec.temperature_c,
        size=spec.size,
        toughness=spec.toughness,
    )
    period = float(backend.limits["control_period_s"])
    per_sample = max(1, round(1.0 / (RATE_HZ * period)))
    state = backend.end_effector_state()
    rng = np.random.default_rng([seed, spec.index, 1]) if spec.setting == "random" else None
    control = StiffnessController(params, float(state.pose.position[2]), period, rng)
    positions, forces = [state.pose.position.copy()], [np.zeros(3)]
    window = np.zeros(3)
    for step in range(1, int(round(max_seconds / period)) + 1):
        sent = backend.act(EndEffectorWrench(force=control(state.pose.position, state.velocity)))
        window += sent.force
        state = backend.end_effector_state()
        if step % per_sample == 0:
            positions.append(state.pose.position.copy())
            forces.append(window / per_sample)
            window = np.zeros(3)
            if state.pose.position[2] <= BOARD_REACHED_M:
                break
    position = np.array(positions)
    return {
        "position": position.astype(np.float32),
        "force": np.array(forces, dtype=np.float32),
        "through": bool(position[-1, 2] <= BOARD_REACHED_M),
        "strokes": control.strokes,
    }


def _backend(robot: str, materials_file: str | None):
    key = (robot, materials_file)
    if key not in _STATE:
        from dlrobo.compose import open_backend  # noqa: PLC0415

        backend = open_backend(robot, ("force_control",), command="dlrobo cut collect", materials_file=materials_file)
        backend.connect()
        _STATE[key] = backend
    return _STATE[key]


def _collect_one(job: tuple) -> dict:
    spec, params, seed, max_seconds, out, robot, materials_file = job
    backend = _backend(robot, materials_file)
    result = record_cut(backend, spec, StiffnessParams(**params), seed, max_seconds)
    header = {**asdict(spec), "params": params, "rate_hz": RATE_HZ, "through": result["through"]}
    buffer = io.BytesIO()
    np.savez(buffer, position=result["position"], force=result["force"], header=np.array(json.dumps(header)))
    atomic_write_bytes(Path(out) / "cuts" / f"cut_{spec.index:05d}.npz", buffer.getvalue())
    seconds = (len(result["position"]) - 1) / RATE_HZ
    return {"index": spec.index, "material": spec.material, "setting": spec.setting, "seconds": seconds,
            "through": result["through"]}  # fmt: skip


def _settings(preset: str, seed: int, robot: str, knife: str, materials_file: Path | None) -> dict:
    """What decides a cut's content besides its index, which a resumed run must share (the number of cuts
    is not: a larger --cuts extends a collection)."""
    materials = None if materials_file is None else hashlib.sha256(Path(materials_file).read_bytes()).hexdigest()[:16]
    return {"preset": preset, "seed": seed, "robot": robot, "knife": knife, "materials": materials}


def tune(backend, material: str, max_seconds: float) -> StiffnessParams:
    """The grid's fastest stiffness controller that cuts `material` through (else the deepest cut)."""
    best, best_key = FIXED, None
    for params in TUNING_GRID:
        spec = CutSpec(-1, material, "tuned", 1.0, 1.0, 20.0, "paring")
        result = record_cut(backend, spec, params, 0, max_seconds)
        z = result["position"][:, 2]
        key = (result["through"], -len(z) if result["through"] else -float(z[-1]))
        if best_key is None or key > best_key:
            best, best_key = params, key
    return best


def collect(
    out: Path,
    robot: str = "pr2",
    cuts: int | None = None,
    preset: str = "thesis",
    seed: int = 0,
    workers: int | Pool = 1,
    knife: str = "paring",
    materials_file: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    if preset not in PRESETS:
        raise BadInputError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    total, max_seconds, subset = PRESETS[preset]
    total = total if cuts is None else cuts
    if total < 1:
        raise BadInputError("--cuts must be at least 1")
    out = output_directory(out, FORMAT)
    mfile = str(materials_file) if materials_file is not None else None
    backend = _backend(robot, mfile)
    from dlrobo_cut.commands import station_experimenter  # noqa: PLC0415

    lab = station_experimenter(backend)
    materials, knives = lab.materials(), lab.knives()
    if knife not in knives:
        raise BadInputError(f"unknown knife {knife!r}; known: {', '.join(knives)}")
    specs = plan(total, seed, sorted(subset or materials), knife)
    manifest_path = out / "manifest.json"
    previous = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    wanted = [m for m in TUNED if any(s.setting == "tuned" and s.material == m for s in specs)]
    tuned = previous.get("tuned") or {m: tune(backend, m, max_seconds).to_dict() for m in wanted}
    (out / "cuts").mkdir(parents=True, exist_ok=True)
    with RecordLog(out / "records.jsonl", _settings(preset, seed, robot, knife, materials_file)) as log:
        done = log.load(lambda r: (out / "cuts" / f"cut_{int(r['index']):05d}.npz").exists() and r["index"] < total)
        if progress:
            progress(len(done), total)
        jobs = []
        for s in specs:
            if s.index in done:
                continue
            params = tuned[s.material] if s.setting == "tuned" else FIXED.to_dict()
            if s.setting == "random":
                params = random_params(np.random.default_rng([seed, s.index, 2])).to_dict()
            jobs.append((s, params, seed, max_seconds, str(out), robot, mfile))
        for rec in map_jobs(_collect_one, jobs, workers):
            log.append(rec)
            done[rec["index"]] = rec
            if progress:
                progress(len(done), total)
    records = [done[i] for i in range(total)]
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "rate_hz": RATE_HZ,
        "robot": robot,
        "robot_model": backend.model,  # what the robot was modelled as (e.g. the PR2's articulated arm)
        "knife": knife,
        "seed": seed,
        "preset": preset,
        "max_seconds": max_seconds,
        "materials": sorted({r["material"] for r in records}),
        "tuned": tuned,
        "cuts": len(records),
        "settings": {k: sum(r["setting"] == k for r in records) for k in ("fixed", "tuned", "random")},
        "through": sum(bool(r["through"]) for r in records),
        "seconds": round(sum(r["seconds"] for r in records), 2),
    }
    atomic_write_json(manifest_path, manifest)
    return manifest
