"""dlrobo_avoid: single-image obstacle detection with MRF belief propagation on a spiking chip
(thesis chapter 4).

Only typer and the dlrobo core are imported here; OpenCV, scikit-learn and the models load inside the
commands.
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

ISSUE = 5
SHIPPED_MODELS = Path(__file__).resolve().parent / "models" / "avoid.safetensors"
DEFAULT_DATA = Path("out/avoid-data")
RESULTS = Path("out/results")  # the repository's docs/results only when asked (--results docs/results)


class Preset(StrEnum):
    thesis = "thesis"
    large = "large"
    small = "small"
    tiny = "tiny"


class AvoidTask(Task):
    summary = "Obstacle detection with belief propagation in spiking neurons, steering an aerial robot."
    needs = MappingProxyType({"robot": ("mavlink_vehicle",), "compute": ("spiking_compute",)})

    def chip(self, ctx: typer.Context, name: str, command: str, cardinality: int):
        """The `--compute` backend, checked for spiking_compute, connected, with the given cardinality."""
        backend = open_backend(
            name,
            self.needs["compute"],
            command=command,
            option="--compute",
            registry=registry_of(ctx),
            cardinality=cardinality,
        )
        backend.connect()
        return backend

    def cli(self) -> typer.Typer:
        app = typer.Typer(no_args_is_help=True, help=self.summary)
        dataset = typer.Typer(no_args_is_help=True, help="Synthetic outdoor obstacle datasets.")
        app.add_typer(dataset, name="dataset")
        task = self

        @dataset.command("generate")
        def generate(
            out: Annotated[Path, typer.Argument(help="Output directory (resumed if it holds a partial run).")],
            preset: Annotated[
                Preset,
                typer.Option(
                    help="thesis: 256 images in the thesis's class mix; large: 1024 (same mix); small: 128; tiny: 20."
                ),
            ] = Preset.thesis,
            seed: Annotated[int, typer.Option(help="Random seed; the same seed gives the same data.")] = 0,
            workers: Annotated[int, typer.Option(help="Rendering processes.")] = 1,
            ray: Annotated[str | None, typer.Option(help=RAY_HELP)] = None,
        ) -> None:
            """Render outdoor scenes with trees, buildings, poles and fences, labelled per pixel."""
            from dlrobo_avoid.commands import generate_dataset  # noqa: PLC0415

            generate_dataset(out, preset.value, seed, Pool(workers, ray))

        @app.command("train")
        def train(
            ctx: typer.Context,
            data: Annotated[Path, typer.Argument(help="Dataset directory.")],
            out: Annotated[Path, typer.Argument(help="Model bundle to write (.safetensors + .json card).")],
            compute: Annotated[
                str, typer.Option(help="Spiking backend used to tune BP for fewer spikes.")
            ] = "neurochip",
        ) -> None:
            """L1-regularised logistic association per class, swept to each weight cardinality; BP tuning."""
            from dlrobo_avoid.commands import train_models  # noqa: PLC0415

            train_models(data, out, lambda k: task.chip(ctx, compute, "dlrobo avoid train", k))

        @app.command("detect")
        def detect(
            ctx: typer.Context,
            image: Annotated[
                Path,
                typer.Argument(help="Colour image, rescaled to the training images' width (320 px) if it differs."),
            ],
            compute: Annotated[str, typer.Option(help="neurochip, or cpu for float belief propagation.")] = "neurochip",
            cardinality: Annotated[int, typer.Option(help="Model cardinality: 110, 8, 5 or 3.")] = 8,
            shared_weights: Annotated[
                bool,
                typer.Option("--shared-weights", help="The models that meet it by weight sharing (8, 5, 3), not L1."),
            ] = False,
            models: Annotated[Path | None, typer.Option(help="Model bundle (default: the one shipped).")] = None,
            png: Annotated[Path | None, typer.Option(help="Write the obstacle map as a PNG.")] = None,
            json_out: Annotated[Path | None, typer.Option("--json", help="Write the result as JSON.")] = None,
        ) -> None:
            """Obstacle map of one image: every class model, combined by OR."""
            from dlrobo_avoid.commands import detect_image  # noqa: PLC0415

            chip = None if compute == "cpu" else task.chip(ctx, compute, "dlrobo avoid detect", cardinality)
            detect_image(image, chip, cardinality, models or SHIPPED_MODELS, png, json_out, shared_weights)

        @app.command("eval")
        def evaluate(
            ctx: typer.Context,
            data: Annotated[
                Path, typer.Option(help="Dataset directory; generated (thesis preset, seed 0) if missing.")
            ] = DEFAULT_DATA,
            models: Annotated[Path | None, typer.Option(help="Model bundle; default: train one on --data.")] = None,
            results: Annotated[Path, typer.Option(help="Directory for the Markdown, JSON and PNG results.")] = RESULTS,
            json_out: Annotated[Path | None, typer.Option("--json", help="Also write the JSON here.")] = None,
            compute: Annotated[str, typer.Option(help="Spiking backend for the MRF rows.")] = "neurochip",
            workers: Annotated[int, typer.Option(help="Rendering processes if the data must be generated.")] = 2,
        ) -> None:
            """Reproduce Table 4.1 and the occupancy precision-recall curve (Fig. 4.6)."""
            from dlrobo_avoid.commands import evaluate_models  # noqa: PLC0415

            evaluate_models(
                data,
                models,
                results,
                json_out,
                lambda k: task.chip(ctx, compute, "dlrobo avoid eval", k),
                workers,
            )

        @app.command("bench")
        def bench(
            ctx: typer.Context,
            json_out: Annotated[Path | None, typer.Option("--json", help="Write the figures as JSON.")] = None,
            compute: Annotated[str, typer.Option(help="Spiking backend to measure.")] = "neurochip",
            models: Annotated[Path | None, typer.Option(help="Model bundle (default: the one shipped).")] = None,
        ) -> None:
            """Emulator throughput, pipeline frame rate, spikes and energy per frame."""
            from dlrobo_avoid.commands import benchmark  # noqa: PLC0415

            benchmark(lambda k: task.chip(ctx, compute, "dlrobo avoid bench", k), models or SHIPPED_MODELS, json_out)

        @app.command("fly")
        def fly(
            ctx: typer.Context,
            robot: Annotated[str, typer.Option(help="Vehicle backend reached over MAVLink.")] = "airrobot",
            compute: Annotated[str, typer.Option(help="Backend that runs belief propagation.")] = "neurochip",
            address: Annotated[
                str | None, typer.Option(help="MAVLink address (default: the simulator on loopback).")
            ] = (None),
            signing_key: Annotated[
                Path | None,
                typer.Option(
                    envvar="DLROBO_MAVLINK_KEY",
                    help="MAVLink 2 signing key file (32 bytes): sign the link, accept only signed messages.",
                ),
            ] = None,
            obstacle: Annotated[list[str] | None, typer.Option(help="Obstacle classes (trees, fences, poles).")] = None,
            trials: Annotated[int, typer.Option(help="Flights per class.")] = 10,
            seed: Annotated[int, typer.Option(help="Seed of the scenes.")] = 0,
            threshold: Annotated[
                int, typer.Option(help="Obstacle pixels in a motion's mask that make it unsafe (chosen on seed 1).")
            ] = 2000,
            speedup: Annotated[
                float, typer.Option(parser=finite, help="Simulator speed-up over the wall clock.")
            ] = 5.0,
            cardinality: Annotated[int, typer.Option(help="Model cardinality: 110, 8, 5 or 3.")] = 8,
            models: Annotated[Path | None, typer.Option(help="Model bundle (default: the one shipped).")] = None,
            results: Annotated[Path, typer.Option(help="Where the table and figure go.")] = RESULTS,
            json_out: Annotated[Path | None, typer.Option("--json", help="Also write the table as JSON here.")] = None,
            series: Annotated[bool, typer.Option(help="Fig. 4.8: fence-then-pole courses, both models at once.")] = (
                False
            ),
        ) -> None:
            """Fly the aerial robot through obstacles, steering by the manoeuvre library (Table 4.2)."""
            registry = registry_of(ctx)
            options = {k: v for k, v in (("address", address), ("signing_key", signing_key)) if v is not None}
            vehicle = open_backend(robot, self.needs["robot"], command="dlrobo avoid fly", registry=registry,
                                   **options)  # fmt: skip
            chip = task.chip(ctx, compute, "dlrobo avoid fly", cardinality)
            from dlrobo_avoid.commands import fly_trials  # noqa: PLC0415

            vehicle.connect()
            try:
                fly_trials(vehicle, chip, tuple(obstacle or ("trees", "fences", "poles")), trials, seed, threshold,
                           speedup, cardinality, models or SHIPPED_MODELS, results, json_out, series)  # fmt: skip
            finally:
                vehicle.close()

        return app
