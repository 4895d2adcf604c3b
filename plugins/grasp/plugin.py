"""dlrobo_grasp: deep grasp detection from one RGB-D frame (thesis chapter 2).

Only typer and the dlrobo core are imported here; the models load inside the commands.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from types import MappingProxyType
from typing import Annotated

import typer

from dlrobo.compose import open_backend, registry_of, resolve_backend
from dlrobo.errors import BadInputError
from dlrobo.task import Task, finite
from dlrobo.workers import RAY_HELP, Pool

OBJECTS_HELP = (
    "A directory of meshes (OBJ, STL, PLY, GLB; metres; one object a file) instead of the procedural library."
)
DETECTOR_HELP = "Grasp detector (entry-point group dlrobo.grasp_detectors): lenz2016 (the thesis's cascade), grconvnet."
MODEL_HELP = "The detector's trained model (default: the one it ships)."
SHIPPED_DETECTOR = Path(__file__).resolve().parent / "models" / "detector.safetensors"  # the cascade's pair


class Regulariser(StrEnum):
    l1 = "l1"
    group_p_norm = "group_p_norm"
    group_max = "group_max"
    group_l0_max = "group_l0_max"
    separate = "separate"


class Preset(StrEnum):
    cornell = "cornell"
    medium = "medium"
    small = "small"
    tiny = "tiny"


class Viewpoints(StrEnum):
    fixed = "fixed"
    varied = "varied"


class ObjectSet(StrEnum):
    household = "household"
    primitives = "primitives"


class GraspTask(Task):
    summary = "Grasp detection from one RGB-D frame (deep two-stage detector), executed by a robot."
    needs = MappingProxyType({"robot": ("rgbd_camera", "parallel_gripper")})
    extensions = MappingProxyType({"detectors": "dlrobo.grasp_detectors"})

    def cli(self) -> typer.Typer:
        app = typer.Typer(no_args_is_help=True, help=self.summary)
        dataset = typer.Typer(no_args_is_help=True, help="Synthetic and Cornell-format grasp datasets.")
        app.add_typer(dataset, name="dataset")

        @dataset.command("generate")
        def generate(
            out: Annotated[Path, typer.Argument(help="Output directory (Cornell format plus a manifest).")],
            preset: Annotated[
                Preset, typer.Option(help="Images: cornell 1000, medium 500, small 200, tiny 3.")
            ] = Preset.cornell,
            viewpoints: Annotated[
                Viewpoints, typer.Option(help="Camera: the fixed dataset view, or varied per image (0.55-1.05 m).")
            ] = Viewpoints.fixed,
            seed: Annotated[int, typer.Option(help="Random seed; the same seed gives the same data.")] = 0,
            workers: Annotated[int, typer.Option(help="Rendering processes.")] = 1,
            ray: Annotated[str | None, typer.Option(help=RAY_HELP)] = None,
            objects: Annotated[Path | None, typer.Option(help=OBJECTS_HELP)] = None,
            object_set: Annotated[
                ObjectSet,
                typer.Option(
                    help="household: real meshes and textured procedural objects, Cornell-like framing; "
                    "primitives: the flat-coloured primitive library (dataset version 5)."
                ),
            ] = ObjectSet.household,
            clutter: Annotated[int, typer.Option(help="Objects near the frame's edges (household, 0-6).")] = 0,
        ) -> None:
            """Render objects in SAPIEN and label rectangles by simulated grasp trials (Cornell format)."""
            from rich.console import Console  # noqa: PLC0415

            from dlrobo.progress import progress  # noqa: PLC0415
            from dlrobo_grasp.dataset import generate as render  # noqa: PLC0415

            console = Console(stderr=True)
            with progress(console) as update:
                manifest = render(
                    out,
                    preset.value,
                    seed,
                    Pool(workers, ray),
                    lambda done, total: update("render and grasp", done / total),
                    viewpoints.value,
                    objects,
                    object_set.value,
                    clutter,
                )
            for notice in manifest["object_set_description"]["notices"]:
                console.print(notice)
            console.print(
                f"wrote {len(manifest['images'])} images to {out} ({manifest['positives']} positive and "
                f"{manifest['negatives']} negative rectangles; {len(manifest['skipped'])} images skipped)"
            )

        @dataset.command("sheet")
        def sheet(
            data: Annotated[Path, typer.Argument(help="A Cornell-format dataset directory.")],
            png: Annotated[Path, typer.Option(help="Where the picture sheet goes.")] = Path("out/grasp-sheet.png"),
            count: Annotated[int, typer.Option(help="Frames on the sheet.")] = 24,
            json_out: Annotated[Path | None, typer.Option("--json", help="Write the framing figures here.")] = None,
        ) -> None:
            """Draw frames of a set with their positive rectangles, and print its framing figures (object and
            rectangle sizes in pixels): what a person checks first in a new dataset."""
            from rich.console import Console  # noqa: PLC0415

            from dlrobo.files import atomic_write_bytes, atomic_write_json  # noqa: PLC0415
            from dlrobo_grasp.report import dataset_sheet  # noqa: PLC0415

            if count < 1:
                raise BadInputError("--count must be at least 1")
            picture, figures = dataset_sheet(data, count)
            atomic_write_bytes(png, picture)
            if json_out is not None:
                atomic_write_json(json_out, figures)
            box, share = figures["object_box_px_quartiles"], figures["object_frame_share_median"]
            console = Console()
            console.print(f"wrote {png}: {min(count, figures['images'])} of {figures['images']} frames")
            if box is not None:
                console.print(f"object box {box[1]:.0f} px (quartiles {box[0]:.0f}-{box[2]:.0f}), "
                              f"{100 * share:.1f}% of the frame")  # fmt: skip
            if figures["positive_opening_px_quartiles"] is not None:
                o, j = figures["positive_opening_px_quartiles"], figures["positive_jaw_px_quartiles"]
                console.print(f"positives: opening {o[1]:.0f} px ({o[0]:.0f}-{o[2]:.0f}), jaw {j[1]:.0f} px "
                              f"({j[0]:.0f}-{j[2]:.0f})")  # fmt: skip

        @dataset.command("jacquard")
        def to_jacquard(
            source: Annotated[Path, typer.Argument(help="A Cornell-format dataset (e.g. one `generate` wrote).")],
            out: Annotated[Path, typer.Argument(help="Where the Jacquard-style tree goes (one folder per object).")],
        ) -> None:
            """Write a Cornell-format set as Jacquard scenes (colour, depth TIFF, mask, grasps.txt; positives only)."""
            from dlrobo_grasp.commands import convert_to_jacquard  # noqa: PLC0415

            convert_to_jacquard(source, out)

        @app.command("train")
        def train(
            data: Annotated[Path, typer.Argument(help="A Cornell-format dataset directory.")],
            out: Annotated[Path, typer.Argument(help="Where the trained model pair is written.")],
            regulariser: Annotated[
                Regulariser, typer.Option(help="First-layer regulariser (sec. 2.5).")
            ] = Regulariser.group_l0_max,
            iterations: Annotated[
                int | None,
                typer.Option(help="lenz2016: L-BFGS iterations per phase (200); grconvnet: Adam steps (3000)."),
            ] = None,
            also: Annotated[
                list[Path] | None, typer.Option(help="Another dataset to train on as well (repeatable).")
            ] = None,
            detector: Annotated[
                str, typer.Option(help="What to train: lenz2016 (the cascade) or grconvnet.")
            ] = "lenz2016",
            seed: Annotated[int, typer.Option(help="grconvnet: seed of the weights and the augmentations.")] = 0,
        ) -> None:
            """Train a detector (resumes after a kill): the cascade's 50- and 200-unit networks (sparse auto-encoder
            pre-training, then fine-tuning), or the grasp network."""
            from dlrobo_grasp import commands  # noqa: PLC0415

            if detector == "grconvnet":
                commands.train_grconvnet(data, out, 3000 if iterations is None else iterations, also, seed)
            elif detector == "lenz2016":
                commands.train(data, out, regulariser.value, 200 if iterations is None else iterations, also)
            else:
                raise BadInputError(f"grasp train trains lenz2016 or grconvnet, not {detector!r}")

        @app.command("detect")
        def detect(
            ctx: typer.Context,
            rgb: Annotated[Path, typer.Option(help="Colour image (PNG).")],
            depth: Annotated[
                Path,
                typer.Option(help="Depth: 16-bit PNG in mm, float TIFF in m, or a Cornell point cloud (pcdNNNN.txt)."),
            ],
            background: Annotated[Path | None, typer.Option(help="Background image for subtraction.")] = None,
            robot: Annotated[str, typer.Option(help="Robot whose gripper setting limits the search.")] = "pr2",
            setting: Annotated[
                str | None, typer.Option(help="Its gripper setting (default: its first, e.g. baxter: wide, thin).")
            ] = None,
            json_out: Annotated[Path | None, typer.Option("--json", help="Write the detection as JSON.")] = None,
            png: Annotated[Path | None, typer.Option(help="Write the frame with the grasp drawn on it.")] = None,
            model: Annotated[Path | None, typer.Option(help=MODEL_HELP)] = None,
            detector: Annotated[str, typer.Option(help=DETECTOR_HELP)] = "lenz2016",
            score_map: Annotated[
                Path | None, typer.Option(help="Write the score map of Fig. 2.10 (best score per plate centre).")
            ] = None,
            focal_px: Annotated[
                float | None,
                typer.Option(
                    parser=finite,
                    help="Camera focal length, px (default: a Kinect's 57 deg view at the frame's width).",
                ),
            ] = None,
        ) -> None:
            """Detect the best grasp rectangle in one RGB-D frame (by default the thesis's two-stage cascade)."""
            from dlrobo_grasp.commands import detect as run_detection  # noqa: PLC0415

            robot_class = resolve_backend(robot, ("parallel_gripper",), command="dlrobo grasp detect",
                                          registry=registry_of(ctx))  # fmt: skip
            declared = robot_class.gripper_settings  # declared by the class: nothing is connected
            chosen = setting or next(iter(declared))
            if chosen not in declared:
                raise BadInputError(f"{robot} has the gripper settings {', '.join(declared)}, not {chosen!r}")
            widest, closed = declared[chosen]
            run_detection(rgb, depth, background, (f"{robot} {chosen}", (closed, widest)), (detector, model), json_out,
                          png, score_map, focal_px)  # fmt: skip

        @app.command("eval")
        def evaluate(
            data: Annotated[Path, typer.Option(help="Cornell-format directory (synthetic or real).")] = Path(
                "out/grasp"
            ),
            results: Annotated[Path, typer.Option(help="Where the tables and figures go.")] = Path("out/results"),
            json_out: Annotated[Path | None, typer.Option("--json", help="Also write all tables as JSON here.")] = None,
            iterations: Annotated[int, typer.Option(help="L-BFGS pre-training iterations per network.")] = 100,
            folds: Annotated[int, typer.Option(help="Cross-validation folds.")] = 5,
            max_images: Annotated[
                int | None, typer.Option(help="Detect on at most this many test images a fold.")
            ] = None,
            work: Annotated[
                Path, typer.Option(help="Finished folds are kept here; a rerun with the same settings resumes.")
            ] = Path("out/grasp-eval"),
            workers: Annotated[int, typer.Option(help="Folds run side by side, one process each.")] = 1,
            ray: Annotated[str | None, typer.Option(help=RAY_HELP)] = None,
            detector: Annotated[
                list[str] | None,
                typer.Option(help="Detectors (repeatable): lenz2016 (the thesis's rows, always), grconvnet (its row)."),
            ] = None,
            network_iterations: Annotated[int, typer.Option(help="grconvnet: Adam steps a fold.")] = 2000,
            compare: Annotated[
                Path | None, typer.Option(help="A directory of earlier grasp-*.json tables to show beside.")
            ] = None,
        ) -> None:
            """Reproduce Tables 2.1-2.3 (recognition, modalities, detection) by cross-validation."""
            from dlrobo_grasp.commands import evaluate as run_eval  # noqa: PLC0415

            chosen = set(detector or ("lenz2016", "grconvnet"))
            if chosen - {"lenz2016", "grconvnet"}:
                raise BadInputError(f"grasp eval trains lenz2016 and grconvnet per fold, not {sorted(chosen)}")
            steps = network_iterations if "grconvnet" in chosen else 0
            run_eval(data, results, json_out, iterations, folds, max_images, work, Pool(workers, ray), steps, compare)

        @app.command("bench")
        def bench(
            json_out: Annotated[Path | None, typer.Option("--json", help="Write the timings as JSON.")] = None,
            repeats: Annotated[int, typer.Option(help="Runs of each fast path (the median is reported).")] = 15,
            reference_repeats: Annotated[int, typer.Option(help="Runs of the per-rectangle reference.")] = 1,
            model: Annotated[
                Path | None, typer.Option(help="The cascade's detector pair (default: the one shipped).")
            ] = None,
            detector: Annotated[
                str,
                typer.Option(help="lenz2016: the cascade's fast paths; any other: that detector beside the cascade."),
            ] = "lenz2016",
            detector_model: Annotated[
                Path | None, typer.Option(help="That detector's model (default: shipped).")
            ] = None,
        ) -> None:
            """Time two-stage, exhaustive large-network and per-rectangle reference detection on one frame."""
            from dlrobo_grasp.commands import bench as run_bench  # noqa: PLC0415
            from dlrobo_grasp.commands import bench_detector  # noqa: PLC0415

            if detector == "lenz2016":
                run_bench(model, json_out, repeats, reference_repeats)
            else:
                bench_detector(detector, detector_model, model, json_out, repeats)

        @app.command("run")
        def run(
            ctx: typer.Context,
            robot: Annotated[str, typer.Option(help="Backend that senses and grasps (pr2, baxter).")] = "pr2",
            trials: Annotated[int, typer.Option(help="Grasp trials (the thesis ran 100 per robot).")] = 100,
            distinct: Annotated[int, typer.Option(help="Distinct objects, placed in turn (the thesis: 30).")] = 30,
            objects: Annotated[Path | None, typer.Option(help=OBJECTS_HELP)] = None,
            seed: Annotated[int, typer.Option(help="Seed of the objects, placements and sensor noise.")] = 0,
            model: Annotated[Path | None, typer.Option(help=MODEL_HELP)] = None,
            detector: Annotated[str, typer.Option(help=DETECTOR_HELP)] = "lenz2016",
            approach: Annotated[
                str, typer.Option(help="top-down, or normal: against the surface normal (sec. 2.8's rule).")
            ] = "top-down",
            json_out: Annotated[Path | None, typer.Option("--json", help="Write every trial as JSON.")] = None,
            results: Annotated[
                Path | None, typer.Option(help="Write grasp-robot-<robot>.{md,json,png} into this directory.")
            ] = None,
            film: Annotated[
                Path | None,
                typer.Option(help="Write the first trial as a picture strip and an MP4 into this directory."),
            ] = None,
        ) -> None:
            """Detect and execute grasps with a simulated robot (sec. 2.8's protocol)."""
            from dlrobo_grasp.commands import run_robot  # noqa: PLC0415

            shelf = {"objects": str(objects)} if objects is not None else {}
            backend = open_backend(robot, self.needs["robot"], command="dlrobo grasp run", registry=registry_of(ctx),
                                   **shelf)  # fmt: skip
            with backend:
                run_robot(backend, robot, (detector, model), trials, distinct, seed, json_out, results, approach,
                          film)  # fmt: skip

        return app
