"""dlrobo_cut: DeepMPC, deep predictive control for food cutting (thesis chapter 3).

Only typer, the dlrobo core and the controllers' constants are imported here; torch loads inside the commands.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from types import MappingProxyType
from typing import Annotated

import typer

from dlrobo.compose import open_backend, registry_of
from dlrobo.task import Task, finite
from dlrobo.workers import RAY_HELP, Pool
from dlrobo_cut.controllers import RT_PRIORITY

ISSUE = 4
MODELS = Path(__file__).resolve().parent / "models"
SHIPPED_MODEL = MODELS / "deepmpc.safetensors"
SAMPLE_CUT = MODELS / "sample_cut.npz"
RT_HELP = "SCHED_FIFO priority of the 1 kHz control thread on the real clock (0: the OS's normal scheduling)."


class Preset(StrEnum):
    thesis = "thesis"
    tiny = "tiny"


class Controller(StrEnum):
    deepmpc = "deepmpc"
    generic = "generic"
    tuned = "tuned"


class Clock(StrEnum):
    real = "real"
    lockstep = "lockstep"


class CutTask(Task):
    summary = "DeepMPC: a recurrent deep dynamics model inside a real-time MPC that cuts food."
    needs = MappingProxyType({"robot": ("force_control",)})

    def cli(self) -> typer.Typer:
        app = typer.Typer(no_args_is_help=True, help=self.summary)

        @app.command("collect")
        def collect(
            ctx: typer.Context,
            out: Annotated[Path, typer.Argument(help="Output directory for the recorded cuts.")],
            robot: Annotated[str, typer.Option(help="Backend with force control.")] = "pr2",
            cuts: Annotated[int | None, typer.Option(help="Number of cuts (default: the preset's).")] = None,
            preset: Annotated[Preset, typer.Option(help="thesis: 1488 cuts of up to 10 s; tiny: 32 of 4 s.")] = (
                Preset.thesis
            ),
            seed: Annotated[int, typer.Option(help="Random seed; the same seed gives the same cuts.")] = 0,
            workers: Annotated[int, typer.Option(help="Simulation processes.")] = 1,
            ray: Annotated[str | None, typer.Option(help=RAY_HELP)] = None,
            knife: Annotated[str, typer.Option(help="Knife in the gripper (cutting.toml or --materials).")] = "paring",
            materials: Annotated[Path | None, typer.Option(help="TOML file of extra materials and knives.")] = None,
        ) -> None:
            """Record cuts at 100 Hz (positions, forces) in the thesis's three settings."""
            open_backend(robot, self.needs["robot"], command="dlrobo cut collect", registry=registry_of(ctx))
            from dlrobo_cut import commands  # noqa: PLC0415

            commands.collect(out, robot, cuts, preset.value, seed, Pool(workers, ray), knife, materials)

        @app.command("train")
        def train(
            data: Annotated[Path, typer.Argument(help="Directory of recorded cuts.")],
            out: Annotated[Path, typer.Argument(help="Model path (.safetensors + .json card; .ckpt/ checkpoints).")],
            iterations: Annotated[int, typer.Option(help="L-BFGS iterations per phase.")] = 600,
            seed: Annotated[int, typer.Option(help="Seed of the split and the initial weights.")] = 0,
        ) -> None:
            """Three-phase learning of the DeepMPC dynamics model (resumes from its checkpoints)."""
            from dlrobo_cut import commands  # noqa: PLC0415

            commands.train(data, out, iterations, seed)

        @app.command("eval")
        def evaluate(
            data: Annotated[Path, typer.Option(help="Directory of recorded cuts.")] = Path("out/cut-data"),
            work: Annotated[Path, typer.Option(help="Checkpoints of the trained models (resumable).")] = Path(
                "out/cut-eval"
            ),
            results: Annotated[Path, typer.Option(help="Where the tables and figure go.")] = Path("out/results"),
            json_out: Annotated[Path | None, typer.Option("--json", help="Also write the table as JSON here.")] = None,
            iterations: Annotated[int, typer.Option(help="L-BFGS iterations per deep model and phase.")] = 600,
            seed: Annotated[int, typer.Option(help="Seed of the split and the initial weights.")] = 0,
            workers: Annotated[int, typer.Option(help="Deep models trained side by side, one process each.")] = 1,
            ray: Annotated[str | None, typer.Option(help=RAY_HELP)] = None,
            compare: Annotated[Path | None, typer.Option(help="An earlier cut-prediction.json to show beside.")] = None,
        ) -> None:
            """Prediction error against horizon for every model (Fig. 3.7, Table 3.1)."""
            from dlrobo_cut import commands  # noqa: PLC0415

            commands.evaluate(data, work, results, json_out, iterations, seed, Pool(workers, ray), compare)

        @app.command("predict")
        def predict(
            cut: Annotated[Path, typer.Option(help="A recorded cut (.npz).")] = SAMPLE_CUT,
            model: Annotated[Path, typer.Option(help="A trained DeepMPC model.")] = SHIPPED_MODEL,
            at: Annotated[
                float, typer.Option(parser=finite, help="Time (s) in the cut from which to predict 0.5 s ahead.")
            ] = 1.5,
            png: Annotated[Path | None, typer.Option(help="Plot the prediction against the recording.")] = None,
            json_out: Annotated[Path | None, typer.Option("--json", help="Write the result as JSON.")] = None,
        ) -> None:
            """Predict 0.5 s of a recorded cut from its past and future forces with a trained model."""
            from dlrobo_cut import commands  # noqa: PLC0415

            r = commands.predict(model, cut, at, png, json_out)
            typer.echo(
                f"{r['material']}: error {r['error_mm_at_0.5s']:.2f} mm at 0.5 s (mean {r['mean_error_mm']:.2f} mm "
                f"over the horizon), {r['predict_ms']:.2f} ms" + (f"; plot {r['png']}" if "png" in r else "")
            )

        @app.command("run")
        def run(
            ctx: typer.Context,
            robot: Annotated[str, typer.Option(help="Backend with force control.")] = "pr2",
            material: Annotated[str, typer.Option(help="Material to cut.")] = "potato",
            knife: Annotated[str, typer.Option(help="Knife in the gripper.")] = "paring",
            temperature: Annotated[
                float | None, typer.Option(parser=finite, help="Item temperature, C (default: the material's).")
            ] = None,
            controller: Annotated[Controller, typer.Option(help="deepmpc, or a stiffness baseline.")] = (
                Controller.deepmpc
            ),
            model: Annotated[Path | None, typer.Option(help="A trained DeepMPC model (default: the shipped one).")] = (
                None
            ),
            clock: Annotated[
                Clock, typer.Option(help="real: 1 kHz paced to the wall clock; lockstep: reproducible.")
            ] = Clock.real,
            iterations_per_sample: Annotated[
                int, typer.Option(help="AdaGrad steps per 10 ms sample (real: at most; lockstep: exactly).")
            ] = 6,
            seconds: Annotated[float, typer.Option(parser=finite, help="Longest cut, s.")] = 10.0,
            rt_priority: Annotated[int, typer.Option(min=0, max=99, help=RT_HELP)] = RT_PRIORITY,
            materials: Annotated[Path | None, typer.Option(help="TOML file of extra materials and knives.")] = None,
            png: Annotated[Path | None, typer.Option(help="Plot the cut (positions, forces).")] = None,
            json_out: Annotated[Path | None, typer.Option("--json", help="Write the result as JSON.")] = None,
        ) -> None:
            """Cut with DeepMPC: a 1 kHz control process and an optimisation process."""
            open_backend(robot, self.needs["robot"], command="dlrobo cut run", registry=registry_of(ctx))
            from dlrobo_cut import commands  # noqa: PLC0415

            r = commands.run(robot, material, knife, temperature, controller.value, model or SHIPPED_MODEL, clock.value,
                             iterations_per_sample, seconds, materials, png, json_out, rt_priority)  # fmt: skip
            extra = f", optimiser {r['optimiser_hz']:.0f} Hz" if r.get("optimiser_hz") else ""
            missed = f", {r['missed_deadlines']} control deadlines missed" if clock == Clock.real else ""
            typer.echo(
                f"{r['controller']} cut {material}: {100 * r['depth_m']:.1f} cm in {r['seconds']:.2f} s, "
                f"{r['rate_cm_s']:.2f} cm/s, {'through' if r['through'] else 'not through'}{extra}{missed}"
            )
            if r.get("fault"):  # the knife is safe, but the cut did not go as asked
                typer.echo(f"error: {r['fault']}", err=True)
                raise typer.Exit(1)

        @app.command("rates")
        def rates(
            ctx: typer.Context,
            robot: Annotated[str, typer.Option(help="Backend with force control.")] = "pr2",
            model: Annotated[Path | None, typer.Option(help="A trained DeepMPC model (default: the shipped one).")] = (
                None
            ),
            material: Annotated[list[str] | None, typer.Option(help="Materials (repeatable; default: ten).")] = None,
            trials: Annotated[int, typer.Option(help="Items per material and controller.")] = 10,
            seed: Annotated[int, typer.Option(help="Seed of the items.")] = 1000,
            seconds: Annotated[float, typer.Option(parser=finite, help="Longest cut, s.")] = 10.0,
            variety: Annotated[bool, typer.Option(help="Also warm/cold potatoes and other knives.")] = True,
            iterations_per_sample: Annotated[int, typer.Option(help="AdaGrad steps per 10 ms (lockstep).")] = 6,
            realtime: Annotated[bool, typer.Option(help="Also the real-time figures (idle machine).")] = True,
            rt_priority: Annotated[int, typer.Option(min=0, max=99, help=RT_HELP)] = RT_PRIORITY,
            compare: Annotated[Path | None, typer.Option(help="An earlier cut-control.json to show beside.")] = None,
            results: Annotated[Path, typer.Option(help="Where the table and figure go.")] = Path("out/results"),
            json_out: Annotated[Path | None, typer.Option("--json", help="Also write the table as JSON here.")] = None,
        ) -> None:
            """Cutting rates of DeepMPC against stiffness control (Fig. 3.8, sec. 3.9.1)."""
            open_backend(robot, self.needs["robot"], command="dlrobo cut rates", registry=registry_of(ctx))
            from dlrobo_cut import commands  # noqa: PLC0415

            commands.rates(robot, model or SHIPPED_MODEL, material, trials, seed, seconds, variety,
                           iterations_per_sample, results, json_out, realtime=realtime, compare=compare,
                           rt_priority=rt_priority)  # fmt: skip

        return app
