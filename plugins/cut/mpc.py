"""DeepMPC control (secs 3.3.1, 3.6, 3.7): a control process at the robot's 1 kHz and an optimisation
process, sharing memory.

Optimisation process (`optimise_forever`, its own OS process): it loads the model from disk and loops:
read the newest 0.8 s of 100 Hz history (positions, mean force per sample), predict the next T = 5 blocks
(0.5 s) from the planned future forces, compute the cost of eqs 3.15-3.17 plus first- and second-order
smoothing and L2 regularisation of the forces, take its gradient with respect to the planned forces
(back-propagation through time as in Algorithm 1, written out in numpy in `dlrobo_cut.rollout`, the
latent state after the known history computed once per sample), and take one AdaGrad step
(a variant: squared-gradient sums decay by `rho` per iteration and shift with the receding horizon, so
the step size does not die out over a long cut). Forces stay within the robot's 30 N per axis.

Control process (`ControlLoop.deepmpc`, the caller's process): every 1 ms it reads the knife's state from
the backend, sends the planned X and Z forces of the current 10 ms sample plus a stiffness hold on Y (the
axis MPC does not control), and every 10 ms publishes the new sample to the optimiser. A fixed-parameter
stiffness controller makes the first inward motion (0.8 s: the history the model needs) while the
optimiser warms up on it (sec. 3.5, "warm" start). `ControlLoop.stiffness` runs the baselines.

The optimiser takes at most `iterations_per_sample` steps on each 10 ms sample: more steps exploit the
model's errors more (docs/cut.md has the measurements behind the default). Two clocks: `real` paces the
1 kHz loop to the wall clock and never waits for the optimiser (its rate and the control deadlines
missed are reported); `lockstep` waits until the optimiser has taken exactly that many steps on each new
sample before the control goes on, so a run is reproducible whatever else the machine is doing. On the
real clock the control thread runs at real-time (SCHED_FIFO) priority where the OS allows it
(`realtime_scheduling`), so a control step preempts the optimiser when it is due.

Cost (eqs 3.15-3.17), positions in metres, the sawing range centred on the item (P_x* = 0), d_s its half
width (2 cm: the 4 cm range of the data collection), lambda the margin:
  C = sum_k P_z + gamma P_z(T) + beta sum_k max(0, |P_x - P_x*| - d_s + lambda)^2
      + w1 sum (dF)^2 + w2 sum (d2F)^2 + w0 sum F^2            (X and Z forces, N)
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from multiprocessing import resource_tracker, shared_memory
from typing import Any

import numpy as np

from dlrobo.capabilities import CuttingExperimenter
from dlrobo.errors import BadInputError
from dlrobo.types import EndEffectorWrench
from dlrobo_cut.collect import BOARD_REACHED_M, RATE_HZ
from dlrobo_cut.controllers import (
    FIXED,
    RETREAT_CLEARANCE_M,
    RT_PRIORITY,
    Retreat,
    StiffnessController,
    StiffnessParams,
    y_hold,
)
from dlrobo_cut.data import FUTURE_BLOCKS, PAST_BLOCKS, B

HISTORY = (PAST_BLOCKS + 1) * B  # samples: the anchor block and the 7 known blocks
HORIZON = FUTURE_BLOCKS * B
# shared-memory layout (float64): control words, then history (HISTORY x 6), then plan (HORIZON x 3)
_SAMPLE, _STOP, _ITERS_ON_SAMPLE, _PLAN_START, _ITERS_TOTAL, _READY, _LIMIT = range(7)
_WORDS = 7


@dataclass(frozen=True)
class CostParams:
    gamma: float = 10.0  # extra weight of the final height (eq. 3.16)
    beta: float = 1.0e5  # weight of the sawing-range term (eq. 3.15), 1/m
    saw_centre_m: float = 0.0
    saw_half_range_m: float = 0.02
    margin_m: float = 0.01  # free within +-1 cm; with 0.5 cm the knife slid out of the item
    smooth1: float = 1e-4  # per N^2
    smooth2: float = 1e-4
    l2: float = 1e-6
    step_n: float = 2.0  # AdaGrad step (N)
    rho: float = 0.95  # decay of the squared-gradient sums
    # The plan stays where the model has seen data: the recorded cuts' forces (1st-99th percentile of
    # out/cut-data: F_x within +-11 N, F_z within -29..0 N; the stiffness controllers never lift). Outside
    # it the model extrapolates and the optimiser exploits that (it "predicted" that lifting lowers the knife).
    fx_max_n: float = 12.0
    fz_min_n: float = -30.0
    fz_max_n: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


class ForceOptimiser:
    """The receding-horizon plan of future forces (HORIZON x 3, N) and its AdaGrad state. `observe` takes
    each new sample's history, `iterate` takes one step on the plan (Algorithm 1, `dlrobo_cut.rollout`)."""

    def __init__(self, model: Any, cost: CostParams, force_limit_n: float = 30.0) -> None:
        from dlrobo_cut.rollout import Rollout  # noqa: PLC0415

        self.model, self.cost, self.limit = model, cost, force_limit_n
        self.rollout = Rollout(model)
        self.plan: np.ndarray | None = None
        self.g2 = np.zeros((HORIZON, 3))
        self._known: tuple | None = None

    def shift(self, samples: int, history_force: np.ndarray) -> None:
        """Advance the plan by `samples` 10 ms samples (the first plan: the last block's mean force)."""
        if self.plan is None or samples >= HORIZON:
            self.plan = np.repeat(history_force[-B:].mean(0, keepdims=True), HORIZON, axis=0)
            self.g2[:] = 0.0
        elif samples > 0:
            self.plan = np.concatenate([self.plan[samples:], np.repeat(self.plan[-1:], samples, axis=0)])
            self.g2 = np.concatenate([self.g2[samples:], np.repeat(self.g2[-1:], samples, axis=0)])
        self.plan[:, 1] = history_force[-B:, 1].mean()  # Y is held by the control process

    def observe(self, history_pos: np.ndarray, history_force: np.ndarray) -> None:
        """A new sample: the known blocks, the latent state after them, the anchor and the current force."""
        from dlrobo_cut.data import to_blocks  # noqa: PLC0415

        rel, forces, _ = to_blocks(history_pos[None], history_force[None])
        v = np.concatenate([rel, forces], -1)[0]
        self._known = (v[-1], self.rollout.warm(v), history_pos[-1].astype(float), history_force[-1].astype(float))

    def predict(self, history_pos: np.ndarray, history_force: np.ndarray, plan):
        """Absolute predicted positions (HORIZON, 3) of a plan (a tensor) by the torch model, differentiable
        in it: the reference the hand-written rollout is tested against (and `cut predict`'s path)."""
        import torch  # noqa: PLC0415

        from dlrobo_cut.data import to_blocks  # noqa: PLC0415
        from dlrobo_cut.model import chained  # noqa: PLC0415

        rel, forces, _ = to_blocks(history_pos[None], history_force[None])  # (1, 7, 3B) each
        dtype = next(self.model.parameters()).dtype
        v = torch.from_numpy(np.concatenate([rel, forces], -1)).to(dtype)
        future = plan.reshape(1, FUTURE_BLOCKS, B, 3).transpose(-1, -2).reshape(1, FUTURE_BLOCKS, 3 * B)
        u = torch.cat([torch.from_numpy(forces).to(dtype), future.to(dtype)], dim=1)
        return chained(self.model(v, u))[0] + torch.from_numpy(history_pos[-1]).to(dtype)

    def cost_and_grad(self, plan: np.ndarray) -> tuple[float, np.ndarray]:
        """The MPC cost of a plan and its gradient (HORIZON, 3), for the history last observed."""
        from dlrobo_cut.rollout import blocks_of, plan_of, positions, positions_grad  # noqa: PLC0415

        c = self.cost
        v_last, latent, anchor, current = self._known
        x_blocks, tape = self.rollout.forward(v_last, latent, blocks_of(plan))
        pos = positions(x_blocks, anchor)
        off = pos[:, 0] - c.saw_centre_m
        excess = np.maximum(np.abs(off) - c.saw_half_range_m + c.margin_m, 0.0)
        xz = np.vstack([current[None, (0, 2)], plan[:, (0, 2)]])
        d1, d2 = xz[1:] - xz[:-1], xz[2:] - 2 * xz[1:-1] + xz[:-2]
        total = (pos[:, 2].sum() + c.gamma * pos[-1, 2] + c.beta * (excess**2).sum() + c.smooth1 * (d1**2).sum()
                 + c.smooth2 * (d2**2).sum() + c.l2 * (xz[1:] ** 2).sum())  # fmt: skip
        g_pos = np.zeros_like(pos)
        g_pos[:, 2] = 1.0
        g_pos[-1, 2] += c.gamma
        g_pos[:, 0] = 2 * c.beta * excess * np.sign(off)
        grad = plan_of(self.rollout.backward(tape, positions_grad(g_pos)))
        g_xz = np.zeros_like(xz)
        g_xz[1:] += 2 * c.smooth1 * d1
        g_xz[:-1] -= 2 * c.smooth1 * d1
        g_xz[2:] += 2 * c.smooth2 * d2
        g_xz[1:-1] -= 4 * c.smooth2 * d2
        g_xz[:-2] += 2 * c.smooth2 * d2
        g_xz[1:] += 2 * c.l2 * xz[1:]
        grad[:, (0, 2)] += g_xz[1:]
        return float(total), grad

    def iterate(self) -> float:
        """One AdaGrad step on the plan; returns the cost before the step."""
        c = self.cost
        cost, g = self.cost_and_grad(self.plan)
        g[:, 1] = 0.0
        self.g2 = c.rho * self.g2 + g**2
        plan = self.plan - c.step_n * g / (np.sqrt(self.g2) + 1e-12)
        plan[:, 0] = np.clip(plan[:, 0], -min(c.fx_max_n, self.limit), min(c.fx_max_n, self.limit))
        plan[:, 2] = np.clip(plan[:, 2], max(c.fz_min_n, -self.limit), min(c.fz_max_n, self.limit))
        self.plan = plan
        return cost


class Shared:
    """The shared memory between the two processes (a lock guards every read and write)."""

    def __init__(self, name: str | None = None) -> None:
        size = 8 * (_WORDS + HISTORY * 6 + HORIZON * 3)
        if name is None:
            self.shm = shared_memory.SharedMemory(create=True, size=size)
        else:  # attach without registering with the resource tracker: only the creator unlinks
            register, resource_tracker.register = resource_tracker.register, lambda *args: None
            try:
                self.shm = shared_memory.SharedMemory(name=name)
            finally:
                resource_tracker.register = register
        buf = np.ndarray((size // 8,), dtype=np.float64, buffer=self.shm.buf)
        if name is None:
            buf[:] = 0.0
        self.words = buf[:_WORDS]
        self.history = buf[_WORDS : _WORDS + HISTORY * 6].reshape(HISTORY, 6)
        self.plan = buf[_WORDS + HISTORY * 6 :].reshape(HORIZON, 3)

    def close(self, unlink: bool = False) -> None:
        del self.words, self.history, self.plan
        self.shm.close()
        if unlink:
            self.shm.unlink()


def _start_ignoring_ctrl_c(proc) -> None:
    """Start `proc` with SIGINT blocked, so that Ctrl-C, which reaches the whole process group, leaves the
    stopping to this process: the child inherits the block across exec and ignores SIGINT before it
    unblocks it (`optimise_forever`); here a Ctrl-C during the start stays pending and is delivered right
    after it to the normal handler (ignoring it here instead would lose one that lands in the window)."""
    if threading.current_thread() is not threading.main_thread():
        proc.start()
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        proc.start()
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


PF_EXITING = 0x4  # Linux's task flag for a process that is being torn down
LIVENESS_EVERY = 5  # control periods between two checks that the optimiser lives
LOCK_POLL_S = 0.002  # how long one try for the shared lock waits before the other process is looked at


@contextlib.contextmanager
def _held(lock, alive):
    """Holds `lock` and yields True, or yields False once `alive()` says the other process is gone: a
    process killed inside the lock leaves it taken for good (SIGKILL runs no cleanup), so waiting on it
    without looking would hang the survivor."""
    while not lock.acquire(timeout=LOCK_POLL_S):
        if not alive():
            yield False
            return
    try:
        yield True
    finally:
        lock.release()


def _ended(proc) -> bool:
    """True once `proc` is dead or dying. Linux flags a task PF_EXITING within a few ms of a SIGKILL, while
    its teardown (35-40 ms measured for a process with torch loaded) and so its exit status are still to come."""
    try:
        with open(f"/proc/{proc.pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:  # gone, or no /proc here
        return not proc.is_alive()
    fields = stat[stat.rindex(b")") + 2 :].split()
    return fields[0] in (b"Z", b"X") or bool(int(fields[6]) & PF_EXITING)


def optimise_forever(shm_name: str, lock, model_path: str, cost: dict, force_limit_n: float) -> None:
    """The optimisation process: loads the model, then improves the plan until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the control process stops this one (see _start_ignoring_ctrl_c)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    import torch  # noqa: PLC0415

    from dlrobo_cut.training import load_model  # noqa: PLC0415

    torch.set_num_threads(1)
    model, _ = load_model(model_path)
    opt = ForceOptimiser(model, CostParams(**cost), force_limit_n)
    shared = Shared(shm_name)
    seen, total, fresh = -1, 0, 0
    parent = os.getppid()
    alive = lambda: os.getppid() == parent  # noqa: E731  # an orphan (the control process was killed) stops
    try:
        with _held(lock, alive) as ok:
            if ok:
                shared.words[_READY] = 1.0
        while alive():
            with _held(lock, alive) as ok:
                if not ok or shared.words[_STOP]:
                    break
                sample = int(shared.words[_SAMPLE])
                history = shared.history.copy()
                limit = int(shared.words[_LIMIT])
            if sample < HISTORY - 1 or (sample == seen and limit and fresh >= limit):  # wait for a sample
                time.sleep(2e-5)
                continue
            if sample != seen:
                opt.observe(history[:, :3], history[:, 3:])
                opt.shift(sample - seen if seen >= 0 else HORIZON, history[:, 3:])
                seen, fresh = sample, 0
            opt.iterate()
            fresh, total = fresh + 1, total + 1
            with _held(lock, alive) as ok:
                if ok and int(shared.words[_SAMPLE]) == seen:  # still the newest sample: publish
                    shared.plan[:] = opt.plan
                    shared.words[_PLAN_START] = seen + 1
                    shared.words[_ITERS_ON_SAMPLE] = fresh
                shared.words[_ITERS_TOTAL] = total
    finally:
        shared.close()


@dataclass
class CutResult:
    controller: str
    material: str
    seconds: float
    through: bool  # the item is severed
    depth_m: float  # how deep the item is cut (the knife's vertical travel through it)
    rate_cm_s: float  # depth_m / seconds
    #: real clock: the optimiser's iterations per second over the time it optimises (from the first full
    #: history, 0.79 s into the cut, to the end; before that it has nothing to work on and waits)
    optimiser_hz: float | None = None
    missed_deadlines: int = 0
    p99_period_error_ms: float | None = None  # real clock: the 99th percentile of |period - 1 ms|
    scheduling: str | None = None  # real clock: the control thread's policy (`realtime_scheduling`)
    #: the rate from the hand-over on (DeepMPC's first 0.8 s are the stiffness warm-up; the same window for
    #: every controller), None when the cut ends before it or no experimenter's view is available
    rate_after_handover_cm_s: float | None = None
    #: what went wrong, when something did: the optimiser died and the knife was held, then lifted clear
    fault: str | None = None
    position: np.ndarray | None = None  # (n, 3) at 100 Hz
    force: np.ndarray | None = None

    def summary(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k not in ("position", "force")}


@contextlib.contextmanager
def realtime_scheduling(priority: int = RT_PRIORITY) -> Iterator[str]:
    """The calling thread at SCHED_FIFO `priority` while the block runs, as a robot's real-time control
    thread is run: a control step that wakes then preempts the optimiser and every other normal task at
    once. Yields the policy the block ran under: "SCHED_FIFO <priority>", or "SCHED_OTHER" where none was
    asked for, the OS refuses (no CAP_SYS_NICE or RLIMIT_RTPRIO) or only one core is free to this process
    (a FIFO thread that fell behind would starve it)."""
    before, policy = None, "SCHED_OTHER"
    if priority > 0 and hasattr(os, "sched_setscheduler") and len(os.sched_getaffinity(0)) > 1:
        saved = os.sched_getscheduler(0), os.sched_getparam(0)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            before, policy = saved, f"SCHED_FIFO {priority}"
        except OSError:  # not permitted: run as the OS schedules it
            pass
    try:
        yield policy
    finally:
        if before is not None:
            os.sched_setscheduler(0, *before)


SPIN_S = 1e-4  # the last part of a wait is spent spinning: a sleep wakes up to ~0.1 ms late


class Pacer:
    """Paces a loop to the wall clock: `wait(k)` returns when step k is due, sleeping until SPIN_S before
    and spinning the rest, so that a step never starts early. A step that starts more than one period late
    is a missed deadline; every step's start is kept for the period error."""

    def __init__(self, period_s: float) -> None:
        self.period, self.t0, self.missed = period_s, None, 0
        self.starts: list[float] = []

    def wait(self, k: int) -> None:
        if self.t0 is None:
            self.t0 = time.perf_counter()
        due = self.t0 + k * self.period
        lag = due - time.perf_counter()
        if lag > SPIN_S:
            time.sleep(lag - SPIN_S)
        elif lag < -self.period:
            self.missed += 1
        while time.perf_counter() < due:
            pass
        self.starts.append(time.perf_counter())

    def figures(self) -> dict:
        periods = np.diff(self.starts)
        p99 = float(np.percentile(np.abs(periods - self.period), 99)) * 1e3 if len(periods) else 0.0
        return {"steps": len(self.starts), "missed_deadlines": self.missed, "p99_period_error_ms": p99}


def bare_loop(seconds: float, period_s: float, priority: int = RT_PRIORITY) -> dict:
    """The same pacing with no work in the loop, under the same scheduling: what the machine's clock and
    scheduler allow."""
    pacer = Pacer(period_s)
    with realtime_scheduling(priority) as policy:
        for k in range(round(seconds / period_s)):
            pacer.wait(k)
    return {**pacer.figures(), "scheduling": policy}


def check_fit(card: dict, backend: Any) -> None:
    """Refuse, before the arm moves, a model whose inputs are not what this controller on this robot feeds it:
    the block layout of the optimiser's history, three position and three force axes, and a sampling rate
    that the robot's control period divides."""
    problems = []
    layout = (card.get("block"), card.get("past_blocks"), card.get("future_blocks"))
    if layout != (B, PAST_BLOCKS, FUTURE_BLOCKS):
        problems.append(f"blocks (size, past, future) {layout}, not {(B, PAST_BLOCKS, FUTURE_BLOCKS)}")
    scaling = card.get("scaling") if isinstance(card.get("scaling"), dict) else {}
    if any(len(scaling.get(key) or ()) != 3 for key in ("position", "force")):
        problems.append("not three position and three force axes")
    rate, period = card.get("rate_hz", RATE_HZ), float(backend.limits["control_period_s"])
    per_sample = 1.0 / (float(rate) * period) if isinstance(rate, int | float) and rate > 0 else 0.0
    if per_sample < 1.0 or abs(per_sample - round(per_sample)) > 1e-6:
        problems.append(f"it samples at {rate} Hz, which the robot's {1.0 / period:g} Hz control does not divide")
    if problems:
        raise BadInputError(
            f"the model does not fit {backend.name or type(backend).__name__}'s inputs: {'; '.join(problems)}"
        )


class ControlLoop:
    """The 1 kHz control process on a force-controlled backend (already reset with the item)."""

    def __init__(
        self, backend: Any, max_seconds: float = 10.0, handover_s: float = 0.8, rt_priority: int = RT_PRIORITY
    ) -> None:
        self.backend, self.max_seconds, self.handover_s = backend, max_seconds, handover_s
        self.rt_priority = rt_priority  # of the control thread on the real clock (`realtime_scheduling`)
        self.period = float(backend.limits["control_period_s"])
        self.per_sample = max(1, round(1.0 / (RATE_HZ * self.period)))
        self.limit = float(backend.limits.get("force_limit_n", 30.0))
        self.optimiser_pid: int | None = None  # of the running DeepMPC optimisation process
        self.fault_detected: tuple[float, float] | None = None  # (cut time s, perf_counter) the control saw it die

    def stiffness(self, params: StiffnessParams, material: str, name: str) -> CutResult:
        """A cut by a stiffness controller alone (the baselines of sec. 3.9)."""
        state = self.backend.end_effector_state()
        control = StiffnessController(params, float(state.pose.position[2]), self.period)
        return self._run(name, material, lambda k, s: control(s.pose.position, s.velocity), None)

    def deepmpc(
        self,
        model_path: str,
        material: str,
        cost: CostParams | None = None,
        clock: str = "lockstep",
        iterations_per_sample: int = 6,
    ) -> CutResult:
        """A cut by DeepMPC: the optimiser in its own process, this process at 1 kHz."""
        import multiprocessing as mp  # noqa: PLC0415

        from dlrobo_cut.training import load_card  # noqa: PLC0415

        check_fit(load_card(model_path), self.backend)

        ctx = mp.get_context("spawn")  # SAPIEN does not survive a fork
        lock = ctx.Lock()
        shared = Shared()
        proc = ctx.Process(
            target=optimise_forever,
            args=(shared.shm.name, lock, str(model_path), (cost or CostParams()).to_dict(), self.limit),
            daemon=True,
        )
        shared.words[_LIMIT] = iterations_per_sample  # real: at most this many per sample; lockstep: exactly
        try:
            _start_ignoring_ctrl_c(proc)
            alive = lambda: not _ended(proc)  # noqa: E731
            while True:  # the optimiser has loaded its model
                with _held(lock, alive) as ok:
                    if ok and shared.words[_READY]:
                        break
                if not proc.is_alive():
                    raise RuntimeError("the DeepMPC optimisation process died while loading the model")
                time.sleep(0.01)
            self.optimiser_pid = proc.pid
            state = self.backend.end_effector_state()
            z_start = float(state.pose.position[2])
            start = StiffnessController(FIXED, z_start, self.period)
            warm_samples = max(HISTORY, int(round(self.handover_s * RATE_HZ)))
            plan = np.zeros((HORIZON, 3))
            plan_start = [0]
            retreat: list[Retreat] = []  # the fallback, once the optimiser has died

            def fall_back(k: int, s) -> None:
                retreat.append(Retreat(s.pose.position, z_start + RETREAT_CLEARANCE_M, self.period))
                self.fault_detected = (k * self.period, time.perf_counter())

            def command(k: int, s) -> np.ndarray:
                if not retreat and k % LIVENESS_EVERY == 0 and _ended(proc):
                    fall_back(k, s)
                sample = k // self.per_sample
                if not retreat and sample >= warm_samples and k % self.per_sample == 0:  # the newest plan
                    with _held(lock, alive) as ok:
                        if ok:
                            plan[:] = shared.plan
                            plan_start[0] = int(shared.words[_PLAN_START])
                    if not ok:  # it died holding the lock
                        fall_back(k, s)
                if retreat:
                    return retreat[0](s.pose.position, s.velocity)
                if sample < warm_samples:
                    return start(s.pose.position, s.velocity)
                i = min(max(sample + 1 - plan_start[0], 0), HORIZON - 1)
                return np.array([plan[i, 0], y_hold(s.pose.position[1], s.velocity[1]), plan[i, 2]])

            first_full = [None]  # when the first full history went out: the optimiser's work starts

            def publish(sample: int, history: np.ndarray) -> None:
                with _held(lock, alive) as ok:
                    if not ok:  # dead: the command falls back at its next look
                        return
                    shared.history[:] = history
                    shared.words[_SAMPLE] = sample
                    shared.words[_ITERS_ON_SAMPLE] = 0
                if sample == HISTORY - 1:
                    first_full[0] = time.perf_counter()
                if clock == "lockstep" and sample >= HISTORY - 1:
                    while not retreat and alive():  # a dead optimiser is the fallback's (command)
                        with _held(lock, alive) as ok:
                            if not ok or shared.words[_ITERS_ON_SAMPLE] >= iterations_per_sample:
                                return
                        time.sleep(2e-5)

            done = lambda: bool(retreat) and retreat[0].clear  # noqa: E731
            result = self._run("DeepMPC", material, command, publish, realtime=clock == "real", done=done)
            ended = time.perf_counter()
            if retreat:
                result.fault = (f"the optimisation process died at {self.fault_detected[0]:.3f} s; the knife was "
                                "held and lifted clear")  # fmt: skip
            with _held(lock, alive):  # one aligned word each: read whole even without the lock
                shared.words[_STOP] = 1.0
                iterations = shared.words[_ITERS_TOTAL]
            if clock == "real" and first_full[0] is not None:
                result.optimiser_hz = float(iterations / max(ended - first_full[0], 1e-9))
            return result
        finally:
            try:
                # The optimiser holds the lock for microseconds; if it cannot be had within a second, a Ctrl-C
                # inside `acquire` left it taken by this process (seen: both waiting on it). Freed either way.
                lock.acquire(timeout=1.0)
                shared.words[_STOP] = 1.0  # one aligned word: the optimiser reads it whole either way
                with contextlib.suppress(ValueError):
                    lock.release()
                if proc.pid is not None:  # started
                    proc.join(timeout=10)
                    if proc.is_alive():
                        proc.terminate()
            finally:  # even when a second Ctrl-C cuts the wait short
                shared.close(unlink=True)

    def _run(self, name: str, material: str, command, publish, realtime: bool = False, done=None) -> CutResult:
        backend = self.backend
        lab = backend.experimenter()  # a simulator's experimenter says how deep the item is cut
        progress = lab.cut_progress if isinstance(lab, CuttingExperimenter) else None
        state = backend.end_effector_state()
        z0 = float(state.pose.position[2])
        severed = False
        positions, forces = [state.pose.position.copy()], [np.zeros(3)]
        history = np.zeros((HISTORY, 6))
        history[-1, :3] = state.pose.position
        window, handover = np.zeros(3), None
        pacer = Pacer(self.period) if realtime else None
        handover_sample = int(round(self.handover_s * RATE_HZ))
        if publish is not None:
            publish(0, history)
        steps = int(round(self.max_seconds / self.period))
        with realtime_scheduling(self.rt_priority if realtime else 0) as policy:
            for k in range(steps):
                if pacer is not None:
                    pacer.wait(k)
                sent = backend.act(EndEffectorWrench(force=command(k, state)))
                window += sent.force
                state = backend.end_effector_state()
                if (k + 1) % self.per_sample == 0:
                    positions.append(state.pose.position.copy())
                    forces.append(window / self.per_sample)
                    window = np.zeros(3)
                    history = np.roll(history, -1, axis=0)
                    history[-1] = np.concatenate([positions[-1], forces[-1]])
                    if progress is not None and len(positions) - 1 == handover_sample:
                        handover = progress().cut_m
                    if progress is not None:  # judged by the item: a knife that slid off may lie on the board
                        if progress().severed:
                            severed = True
                            break
                    elif state.pose.position[2] <= BOARD_REACHED_M:
                        break
                    if done is not None and done():
                        break
                    if publish is not None:
                        publish(len(positions) - 1, history)
        position = np.array(positions)
        seconds = (len(position) - 1) / RATE_HZ
        if progress is not None:
            depth = progress().cut_m
        else:  # a robot without the experimenter's view: the knife's travel, through at the board
            depth, severed = z0 - float(position[-1, 2]), bool(position[-1, 2] <= BOARD_REACHED_M)
        return CutResult(
            controller=name,
            material=material,
            seconds=seconds,
            through=severed,
            depth_m=depth,
            rate_cm_s=100.0 * depth / seconds if seconds > 0 else 0.0,
            missed_deadlines=pacer.missed if pacer else 0,
            p99_period_error_ms=pacer.figures()["p99_period_error_ms"] if pacer else None,
            scheduling=policy if realtime else None,
            rate_after_handover_cm_s=None
            if handover is None or seconds <= self.handover_s
            else 100.0 * (depth - handover) / (seconds - self.handover_s),
            position=position,
            force=np.array(forces),
        )
