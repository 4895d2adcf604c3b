"""A third-party robot (examples/dlrobo-backend-boxbot) passes the contract suites and runs `grasp run`
unmodified; a robot without a simulator's experimenter gets the person at the keyboard."""

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from dlrobo.capabilities import CuttingExperimenter, TabletopExperimenter
from dlrobo.compose import experimenter_for
from dlrobo.errors import IncompatibleBackendError
from dlrobo.experimenter import KeyboardTabletop
from dlrobo.testing import BackendContract, FakeBackend
from dlrobo.types import GraspOutcome

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "examples" / "dlrobo-backend-boxbot"
sys.path.insert(0, str(SOURCE))
from dlrobo_backend_boxbot import BoxBot  # noqa: E402

sys.path.remove(str(SOURCE))


class TestBoxBotContract(BackendContract):
    backend_class = BoxBot


@pytest.mark.slow
def test_an_installed_third_party_robot_runs_grasp_run_unmodified(tmp_path):
    from tests.test_example_plugin import dlrobo, pip_install_target

    target = tmp_path / "target"
    pip_install_target([SOURCE], target, tmp_path / "src")
    listed = dlrobo(target, "plugins", "--json")
    assert "boxbot" in {b["name"] for b in json.loads(listed.stdout)["backends"]}
    out = tmp_path / "run.json"
    result = dlrobo(target, "grasp", "run", "--robot", "boxbot", "--trials", "4", "--distinct", "3", "--json", str(out))
    assert result.returncode == 0, result.stderr
    doc = json.loads(out.read_text())
    assert doc["robot"] == "boxbot" and doc["robot_model"] == "geometric"
    assert doc["trials"] + doc["not_graspable"] == 4 and sum(doc["causes"].values()) == doc["trials"]
    assert {r["setting"] for r in doc["rows"]} <= {"wide", "narrow", ""}
    assert doc["success"] >= 0.5  # the detector finds grasps across boxes it never saw
    # examples/compose.py composes the grasp task with it through the public API, as a user would
    import os
    import subprocess

    env = {**os.environ, "PYTHONPATH": str(target)}
    script = ROOT / "examples" / "compose.py"
    ran = subprocess.run([sys.executable, str(script), "--robot", "boxbot", "--trials", "2"], capture_output=True,
                         text=True, env=env, timeout=300)  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    assert re.search(r"boxbot: \d+% of \d grasps held", ran.stdout)


class RealBoxBot(BoxBot):
    """BoxBot as a real robot would be: no experimenter of its own, and no idea whether it holds the box."""

    def __init__(self):
        super().__init__()
        self.held: list[bool] = []  # what the person sees after each lift

    def experimenter(self):
        return None

    def _grasp(self, command):
        outcome = super()._grasp(command)
        self.held.append(outcome.held)
        return GraspOutcome(outcome.sent, False, "unreachable" if outcome.cause == "unreachable" else "")


def test_a_real_robot_asks_the_person_at_the_keyboard():
    from dlrobo_grasp.detectors import load_detector
    from dlrobo_grasp.robot import run_trials

    robot = RealBoxBot()
    hands = BoxBot.experimenter(robot)  # the person's hands in the box world
    prompts = []

    def person(prompt: str) -> str:
        prompts.append(prompt)
        if prompt.startswith("Name the objects"):
            return "others:brick, others:bar"
        if prompt.startswith("Clear the table"):
            hands.clear()
        elif prompt.startswith("Place the"):
            pattern = r"Place the (\w+) ([+-]\d+) cm ahead and ([+-]\d+) cm left.*turned (\d+) deg"
            name, ahead, left, yaw = re.match(pattern, prompt).groups()
            k = ["brick", "bar"].index(name) + 1
            hands.place(k, int(ahead) / 100, int(left) / 100, np.deg2rad(int(yaw)))
        elif prompt.startswith("Which gripper setting"):
            return "narrow" if "bar" in prompt else "wide"
        elif prompt.startswith("Is the"):  # still held? the person looks at the box world
            return "y" if robot.held[-1] else "n"
        return ""

    with robot:
        lab = experimenter_for(robot, TabletopExperimenter, ask=person)
        assert isinstance(lab, KeyboardTabletop)
        done, _ = run_trials(robot, load_detector("lenz2016"), "real-boxbot", 3, 2, 0, log=lambda s: None,
                             experimenter=lab)  # fmt: skip
    assert prompts[0].startswith("Name the objects") and any(p.startswith("Clear the table") for p in prompts)
    assert sum(p.startswith("Place the") for p in prompts) >= 3
    assert [t.held for t in done if t.cause != "not graspable"] == robot.held  # the person's verdicts, recorded
    assert {t.name for t in done} <= {"brick", "bar"}


def test_without_a_terminal_a_role_no_one_fills_is_a_clear_error():
    with FakeBackend() as robot:
        with pytest.raises(IncompatibleBackendError, match="CuttingExperimenter"):
            experimenter_for(robot, CuttingExperimenter, ask=lambda prompt: "")
        if not sys.stdin.isatty():
            with pytest.raises(IncompatibleBackendError, match="TabletopExperimenter"):
                experimenter_for(robot, TabletopExperimenter)


def test_a_backend_that_declares_what_it_lacks_is_refused_before_anything_starts():
    from dlrobo.backend import Backend
    from dlrobo.compose import resolve_backend
    from dlrobo.plugins import discover
    from tests.fakes import backend_ep

    class Hollow(Backend):  # says it grasps, has nothing to grasp with
        kind = "manipulator"
        capabilities = frozenset({"rgbd_camera", "parallel_gripper"})

    registry = discover([backend_ep("hollow", Hollow)], env={})
    with pytest.raises(IncompatibleBackendError, match=r"declares parallel_gripper but lacks grasp, gripper_settings"):
        resolve_backend("hollow", ("rgbd_camera", "parallel_gripper"), command="dlrobo grasp run", registry=registry)
