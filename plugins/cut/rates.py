"""`dlrobo cut rates`: cutting rates of DeepMPC against stiffness control on the simulated PR2 (sec. 3.9,
Fig. 3.8), and its robustness to temperature and knives (sec. 3.9.1).

Controllers (sec. 3.9's baselines): one class-generic stiffness controller for every material (the data
collection's fixed-parameter controller), a stiffness controller tuned per material as the thesis tuned
its (`tune_for_class`: the fastest of a fixed grid that severs every tuning item), and DeepMPC with
the shipped model. The clustered controllers of Gemici and Saxena are not built. Every controller cuts
the same items: per material, `trials` items drawn for the seed (size 0.85-1.15, toughness 0.8-1.25, 17-23 C, as in the
collection). Rate: the knife's vertical travel through the item divided by the time taken (sec. 3.9),
judged by how deep the simulator says the item is cut, so a knife that slides off the item's side gains
nothing; a cut that does not sever the item within `max_seconds` counts with its depth over the whole
time, as the thesis counted a stuck controller until its trajectory ended.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dlrobo.files import figure_png, write_results
from dlrobo_cut.controllers import FIXED, RT_PRIORITY, StiffnessParams

MATERIALS = ("butter", "tofu", "banana", "cheddar", "cucumber", "onion", "lemon", "potato", "carrot_thick", "apple")
HARDEST = ("lemon", "potato", "carrot_thick", "apple")  # the four the thesis singles out
#: Fig. 3.8 as far as the text gives it: (tuned stiffness, DeepMPC) mean rate, cm/s
THESIS = {"lemon": (1.3, 4.5), "potato": (3.1, 6.8), "carrot_thick": (0.4, 4.7), "apple": (1.4, 4.6)}
#: sec. 3.9.1 on potatoes: condition -> (tuned stiffness, DeepMPC) cm/s (None: not reported)
THESIS_VARIETY = {
    "room temperature": (3.1, 6.8),
    "warm (50 C)": (3.5, 12.0),
    "cold (0 C)": (1.8, 3.4),
    "sharp paring knife": (None, 7.8),
    "long kitchen knife": (None, 5.5),
    "wedge chef's knife": (None, 5.6),
    "serrated steak knife": (None, 0.0),
}
VARIETY = {  # condition -> reset keys on a potato
    "room temperature": {},
    "warm (50 C)": {"temperature_c": 50.0},
    "cold (0 C)": {"temperature_c": 0.0},
    "sharp paring knife": {"knife": "sharp_paring"},
    "long kitchen knife": {"knife": "kitchen"},
    "wedge chef's knife": {"knife": "chef_wedge"},
    "serrated steak knife": {"knife": "serrated_steak"},
}
CONTROLLERS = ("generic stiffness", "tuned stiffness", "DeepMPC")


def items(material: str, trials: int, seed: int) -> list[dict]:
    out = []
    for t in range(trials):
        rng = np.random.default_rng([seed, MATERIALS.index(material) if material in MATERIALS else 99, t])
        out.append({"size": float(rng.uniform(0.85, 1.15)), "toughness": float(rng.uniform(0.8, 1.25)),
                    "temperature_c": float(20.0 + rng.uniform(-3.0, 3.0))})  # fmt: skip
    return out


#: The tuned baseline is tuned as the thesis's was (sec. 3.9: "a good (>90%) rate of success"), on items of
#: the class drawn with a seed of their own before the experiment, never the test items: the fastest entry
#: of the collection's fixed grid that severs every tuning item.
TUNING_SEED, TUNING_ITEMS = 77, 3


def tune_for_class(loop, material: str) -> tuple[StiffnessParams, dict]:
    """The grid's fastest controller that cuts every tuning item of `material` through (else the one that
    severs most, then the fastest); an entry is dropped at its first failure. Returns it and a summary."""
    from dlrobo_cut.controllers import TUNING_GRID  # noqa: PLC0415

    backend, best, best_key = loop.backend, FIXED, None
    scenes = items(material, TUNING_ITEMS, TUNING_SEED)
    for params in TUNING_GRID:
        rates, through = [], 0
        for scene in scenes:
            backend.reset(material=material, **scene)
            result = loop.stiffness(params, material, "tuning")
            rates.append(result.rate_cm_s)
            through += result.through
            if not result.through:
                break
        key = (through, float(np.mean(rates)))
        if best_key is None or key > best_key:
            best, best_key = params, key
    return best, {"through": best_key[0], "of": len(scenes), "mean_cm_s": best_key[1]}


def _stats(results: list) -> dict:
    a = np.asarray([r.rate_cm_s for r in results], float)
    after = [r.rate_after_handover_cm_s for r in results if r.rate_after_handover_cm_s is not None]
    return {"mean_cm_s": float(a.mean()), "std_cm_s": float(a.std(ddof=1)) if len(a) > 1 else 0.0, "n": len(a),
            "through": sum(r.through for r in results),
            "after_handover_cm_s": float(np.mean(after)) if after else None,
            "rates_cm_s": [round(float(v), 4) for v in a],
            "faults": sum(r.fault is not None for r in results)}  # fmt: skip


def welch_p(a: dict, b: dict) -> float | None:
    """Two-sided Welch t-test of two controllers' per-item rates (None below two items each or no spread)."""
    from scipy.stats import ttest_ind  # noqa: PLC0415

    x, y = a["rates_cm_s"], b["rates_cm_s"]
    if min(len(x), len(y)) < 2 or (np.std(x) == 0 and np.std(y) == 0):
        return None
    return float(ttest_ind(x, y, equal_var=False).pvalue)


def realtime_figures(loop, model: Path, iterations_per_sample: int) -> dict:
    """DeepMPC on a nominal potato in real time, the optimiser free-running (as the thesis's ran) and capped
    as the table's cuts are, beside a bare 1 kHz loop of the same length measured in the same run."""
    from dlrobo_cut.mpc import bare_loop  # noqa: PLC0415

    backend = loop.backend
    backend.reset(material="potato")
    free = loop.deepmpc(str(model), "potato", clock="real", iterations_per_sample=1_000_000)
    backend.reset(material="potato")
    capped = loop.deepmpc(str(model), "potato", clock="real", iterations_per_sample=iterations_per_sample)
    bare = bare_loop(free.seconds, loop.period, loop.rt_priority)
    return {"optimiser_hz": free.optimiser_hz, "missed_deadlines": free.missed_deadlines,
            "p99_period_error_ms": free.p99_period_error_ms, "seconds": free.seconds, "rate_cm_s": free.rate_cm_s,
            "scheduling": free.scheduling,
            "bare_loop_missed_deadlines": bare["missed_deadlines"],
            "bare_loop_p99_period_error_ms": bare["p99_period_error_ms"],
            "capped": {"iterations_per_sample": iterations_per_sample, "optimiser_hz": capped.optimiser_hz,
                       "missed_deadlines": capped.missed_deadlines, "rate_cm_s": capped.rate_cm_s}}  # fmt: skip


def measure(
    backend,
    model: Path,
    materials: tuple[str, ...] = MATERIALS,
    trials: int = 10,
    seed: int = 1000,
    max_seconds: float = 10.0,
    variety: bool = True,
    clock: str = "lockstep",
    iterations_per_sample: int = 6,
    log: Callable[[str], None] = print,
    realtime: bool = True,
    rt_priority: int = RT_PRIORITY,
) -> dict:
    from dlrobo_cut.mpc import ControlLoop  # noqa: PLC0415

    loop = ControlLoop(backend, max_seconds, rt_priority=rt_priority)
    tuned: dict[str, StiffnessParams] = {}
    tuning: dict[str, dict] = {}

    def tuned_for(material: str) -> StiffnessParams:
        if material not in tuned:
            tuned[material], tuning[material] = tune_for_class(loop, material)
        return tuned[material]

    def cut(controller: str, material: str, scene: dict):
        params = FIXED if controller == "generic stiffness" else tuned_for(material)  # tuning cuts first
        backend.reset(material=material, **scene)
        if controller == "DeepMPC":
            return loop.deepmpc(str(model), material, clock=clock, iterations_per_sample=iterations_per_sample)
        return loop.stiffness(params, material, controller)

    rows, examples = [], {}
    for material in materials:
        row: dict = {"material": material, "controllers": {}}
        for controller in CONTROLLERS:
            results = [cut(controller, material, scene) for scene in items(material, trials, seed)]
            stats = _stats(results)
            row["controllers"][controller] = stats
            examples.setdefault(material, {})[controller] = results[0]
            log(f"{material}: {controller} {stats['mean_cm_s']:.2f} cm/s ({stats['through']}/{trials} through)")
        c = row["controllers"]
        c["DeepMPC"]["p_value_vs_tuned"] = welch_p(c["DeepMPC"], c["tuned stiffness"])
        row["thesis"] = dict(zip(("tuned stiffness", "DeepMPC"), THESIS[material], strict=True)) if (
            material in THESIS) else None  # fmt: skip
        rows.append(row)
    table = {
        "robot": f"{backend.name}-{backend.model}" if backend.model else backend.name,
        "rows": rows,
        "tuned_params": {m: p.to_dict() for m, p in tuned.items()},
        "tuning": {
            "seed": TUNING_SEED,
            "items": TUNING_ITEMS,
            "criterion": "fastest grid entry severing every tuning item",
            "chosen": tuning,
        },  # fmt: skip
        "trials": trials,
        "seed": seed,
        "max_seconds": max_seconds,
        "clock": clock,
        "iterations_per_sample": iterations_per_sample if clock == "lockstep" else None,
        "model": str(model),
    }
    hardest = [r for r in rows if r["material"] in HARDEST]
    if hardest:
        table["hardest"] = {c: float(np.mean([r["controllers"][c]["mean_cm_s"] for r in hardest])) for c in CONTROLLERS}
    if variety:
        base = items("potato", trials, seed)
        table["variety"] = []
        for condition, extra in VARIETY.items():
            entry = {"condition": condition, "controllers": {}}
            for controller in ("tuned stiffness", "DeepMPC"):
                results = [cut(controller, "potato", {**scene, **extra}) for scene in base]
                entry["controllers"][controller] = _stats(results)
            c = entry["controllers"]
            c["DeepMPC"]["p_value_vs_tuned"] = welch_p(c["DeepMPC"], c["tuned stiffness"])
            thesis = THESIS_VARIETY[condition]
            entry["thesis"] = {"tuned stiffness": thesis[0], "DeepMPC": thesis[1]}
            table["variety"].append(entry)
            c = entry["controllers"]
            log(f"potato, {condition}: tuned {c['tuned stiffness']['mean_cm_s']:.2f}, "
                f"DeepMPC {c['DeepMPC']['mean_cm_s']:.2f} cm/s")  # fmt: skip
    if realtime:
        table["realtime"] = realtime_figures(loop, model, iterations_per_sample)
        r = table["realtime"]
        log(f"real time: optimiser {r['optimiser_hz']:.0f} Hz free-running, {r['missed_deadlines']} missed deadlines "
            f"(bare 1 kHz loop {r['bare_loop_missed_deadlines']})")  # fmt: skip
    table["examples"] = examples  # not serialised; for the figure
    return table


def earlier_run(path: Path) -> dict:
    """The four-hardest means and robot of an earlier `cut rates` JSON, to show beside a new run."""
    from dlrobo.errors import BadInputError  # noqa: PLC0415

    try:
        data = json.loads(Path(path).read_text())
        hardest = {c: float(data["hardest"][c]) for c in CONTROLLERS}
    except FileNotFoundError:
        raise BadInputError(f"--compare: {path} does not exist") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BadInputError(f"--compare: {path} is not a cut-control.json with the four hardest ({exc})") from None
    return {"file": str(path), "robot": data.get("robot", "pr2-point-mass"), "hardest": hardest,
            "trials": data.get("trials")}  # fmt: skip


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def _p(entry: dict) -> str:
    p = entry.get("p_value_vs_tuned")
    return "-" if p is None else f"{p:.2g}"


def _fmt2(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def markdown(table: dict, command: str) -> str:
    lines = [
        "# Cutting rates: DeepMPC against stiffness control (thesis Fig. 3.8, sec. 3.9.1)",
        "",
        f"Produced by `dlrobo cut rates` on the simulated robot `{table.get('robot', 'pr2')}`'s cutting station. "
        "Rate: the knife's vertical",
        "travel through the item (how deep the item is cut) divided by the time taken from the start, 1.5 cm",
        f"above the item, cm/s; a cut that does not sever the item within {table['max_seconds']:.0f} s counts with",
        "its depth over the whole time. Each cell: mean +- standard",
        f"deviation over {table['trials']} items per material (size, toughness and temperature drawn per item,",
        "the same items for every controller), cuts through in brackets; thesis: real PR2 (450 experiments;",
        "the text gives the tuned-stiffness and DeepMPC means of four materials, the figure's others are only drawn).",
        f"DeepMPC: the optimiser in its own process, {_clock(table)}.",
        "",
        "p: two-sided Welch t-test of DeepMPC's per-item rates against the tuned stiffness controller's.",
        "",
        "| material | generic stiffness | tuned stiffness | DeepMPC | p | thesis tuned | thesis DeepMPC |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in table["rows"]:
        cells = [
            f"{r['controllers'][c]['mean_cm_s']:.2f} +- {r['controllers'][c]['std_cm_s']:.2f} "
            f"({r['controllers'][c]['through']})"
            for c in CONTROLLERS
        ]
        th = r["thesis"] or {}
        lines.append(f"| {r['material']} | {' | '.join(cells)} | {_p(r['controllers']['DeepMPC'])} | "
                     f"{_fmt(th.get('tuned stiffness'))} | {_fmt(th.get('DeepMPC'))} |")  # fmt: skip
    lines += [
        "",
        "From the hand-over on (DeepMPC's first 0.8 s are the stiffness warm-up that fills the model's history):",
        "the depth cut after 0.8 s divided by the time after 0.8 s, for every controller (cm/s; '-': no cut",
        "lasted that long).",
        "",
        "| material | generic stiffness | tuned stiffness | DeepMPC |",
        "|---|---|---|---|",
    ]
    for r in table["rows"]:
        cells = [_fmt2(r["controllers"][c].get("after_handover_cm_s")) for c in CONTROLLERS]
        lines.append(f"| {r['material']} | {' | '.join(cells)} |")
    if "hardest" in table:
        h = table["hardest"]
        lines += [
            "",
            f"- The four hardest (lemon, potato, thick carrot, apple): tuned stiffness {h['tuned stiffness']:.2f}, "
            f"DeepMPC {h['DeepMPC']:.2f} cm/s ({h['DeepMPC'] / h['tuned stiffness']:.1f}x; thesis 1.5 -> 5.1, 3.4x).",
        ]
    if table.get("earlier"):
        e = table["earlier"]
        tuned, mpc = e["hardest"]["tuned stiffness"], e["hardest"]["DeepMPC"]
        lines.append(f"- Before, on `{e['robot']}` ({e['file']}), the four hardest: tuned stiffness {tuned:.2f}, "
                     f"DeepMPC {mpc:.2f} cm/s ({mpc / tuned:.1f}x).")  # fmt: skip
    if table.get("variety"):
        lines += [
            "",
            "## Potatoes under other conditions (sec. 3.9.1), with the room-temperature potato's tuned controller",
            "",
            "| condition | tuned stiffness | DeepMPC | p | thesis tuned | thesis DeepMPC |",
            "|---|---|---|---|---|---|",
        ]
        for e in table["variety"]:
            c = e["controllers"]
            cells = [f"{c[k]['mean_cm_s']:.2f} +- {c[k]['std_cm_s']:.2f} ({c[k]['through']})"
                     for k in ("tuned stiffness", "DeepMPC")]  # fmt: skip
            lines.append(f"| {e['condition']} | {' | '.join(cells)} | {_p(c['DeepMPC'])} | "
                         f"{_fmt(e['thesis']['tuned stiffness'])} | {_fmt(e['thesis']['DeepMPC'])} |")  # fmt: skip
    if table.get("realtime"):
        r, cap = table["realtime"], table["realtime"]["capped"]
        lines += [
            "",
            "## Real time (`--clock real`, one nominal potato; a benchmark: the machine must be idle)",
            "",
            f"- The optimiser free-running beside the 1 kHz loop: {r['optimiser_hz']:.0f} AdaGrad iterations/s "
            f"(thesis ~1.2 kHz) over the time it optimises, from the first full 0.79 s history on; capped at "
            f"{cap['iterations_per_sample']} a 10 ms sample as in the table: {cap['optimiser_hz']:.0f}/s.",
            f"- The control loop over {r['seconds']:.2f} s: {r['missed_deadlines']} missed deadlines, p99 period error "
            f"{r['p99_period_error_ms']:.3f} ms; a bare 1 kHz loop of the same length in the same run: "
            f"{r['bare_loop_missed_deadlines']} missed, p99 {r['bare_loop_p99_period_error_ms']:.3f} ms.",
            f"- Both loops' thread ran under {r.get('scheduling') or 'SCHED_OTHER'} (`--rt-priority`; SCHED_OTHER: "
            "the OS's normal scheduling, where it refused or was not asked).",
        ]
    tuning = table.get("tuning") or {}
    lines += ["", f"Tuned stiffness (sec. 3.9's criterion: the fixed grid's fastest that severs every one of "
              f"{tuning.get('items', '?')} tuning items of the class, drawn with seed {tuning.get('seed', '?')}, "
              f"never the test items): `{table['tuned_params']}`.", "",
              f"Command: `{command}`", ""]  # fmt: skip
    return "\n".join(lines)


def _clock(table: dict) -> str:
    if table["clock"] == "lockstep":
        return f"lockstep clock ({table['iterations_per_sample']} AdaGrad steps per 10 ms sample, reproducible)"
    return "real-time clock (the optimiser runs free beside the 1 kHz loop)"


def figure(table: dict) -> bytes:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    names = [r["material"] for r in table["rows"]]
    colours = {"generic stiffness": "tab:red", "tuned stiffness": "tab:purple", "DeepMPC": "tab:green"}
    width = 0.27
    for j, c in enumerate(CONTROLLERS):
        means = [r["controllers"][c]["mean_cm_s"] for r in table["rows"]]
        stds = [r["controllers"][c]["std_cm_s"] for r in table["rows"]]
        ax.bar(np.arange(len(names)) + (j - 1) * width, means, width, yerr=stds, color=colours[c], label=c)
    ax.set_xticks(np.arange(len(names)), names, rotation=30, ha="right")
    ax.set_ylabel("cutting rate (cm/s)")
    ax.set_title("Cutting rate per material (cf. Fig. 3.8)")
    ax.legend(fontsize=8)
    example = table["examples"].get("potato") or next(iter(table["examples"].values()))
    for c, r in example.items():
        t = np.arange(len(r.position)) / 100
        ax2.plot(t, r.position[:, 2] * 100, color=colours[c], label=f"{c} Z")
        if c == "DeepMPC":
            ax2.plot(t, r.position[:, 0] * 100, color=colours[c], ls=":", label="DeepMPC X (sawing)")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("knife position (cm)")
    ax2.set_title(f"one {example['DeepMPC'].material} item")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    return figure_png(fig)


def write(table: dict, results: Path, command: str, json_out: Path | None = None) -> list[Path]:
    serial = {**{k: v for k, v in table.items() if k != "examples"}, "command": command}
    return write_results(results, "cut-control", serial, markdown(table, command), figure(table), json_out)
