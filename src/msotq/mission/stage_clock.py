"""Where the closed loop's compute goes: wall and CPU seconds per stage of the stack."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

STAGES = ("slam", "detector", "target", "occupancy", "planner", "mpc", "locomotion")
RECORD_STAGE = "record"  # `--record`'s writers: timed, but not part of the stack
# The motors' PD between the controller's ticks and the encoder and torque I/O: on the A1 its
# motor drivers' firmware, so timed with the simulator (`sim_cpu_s_per_sim_s`), not the stack.
MOTOR_STAGE = "motor_drivers"


class StageClock:
    """Wall and CPU (`process_time`, which counts ONNX threads) seconds per stage. A stage timed inside
    another is charged to itself alone: the outer stage's clock pauses meanwhile."""

    def __init__(self, stages: tuple[str, ...]) -> None:
        self.wall_s = {k: 0.0 for k in stages}
        self.cpu_s = {k: 0.0 for k in stages}
        self._open: list[list] = []  # [stage, wall mark, cpu mark], innermost last
        # A worker thread's CPU clock while it has work in flight: process time minus it is this
        # thread's stages'; the worker's own CPU is charged by whoever collects it (`charge_cpu`).
        self._worker_cpu = None
        self._worker_cpu_s = 0.0

    def track_worker(self, cpu_clock) -> None:
        """Subtract `cpu_clock()` (a thread's CPU seconds) from the stages while it runs; None
        when its work is collected (its clock stands still until the next job)."""
        if self._worker_cpu is not None:
            self._worker_cpu_s = self._worker_cpu()
        self._worker_cpu = cpu_clock
        if cpu_clock is not None:
            self._worker_cpu_s = cpu_clock()

    def charge_cpu(self, stage: str, cpu_s: float) -> None:
        self.cpu_s[stage] += cpu_s

    def cpu_now(self) -> float:
        """CPU seconds of this thread's stages so far (process time less the worker's)."""
        if self._worker_cpu is not None:
            self._worker_cpu_s = self._worker_cpu()
        return time.process_time() - self._worker_cpu_s

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        self._switch(stage)
        try:
            yield
        finally:
            self._switch(None)

    def _switch(self, entering: str | None) -> None:
        w, c = time.perf_counter(), self.cpu_now()
        if self._open:
            top = self._open[-1]
            self.wall_s[top[0]] += w - top[1]
            self.cpu_s[top[0]] += c - top[2]
        if entering is None:
            self._open.pop()
            if self._open:
                self._open[-1][1:] = [w, c]
        else:
            self._open.append([entering, w, c])


class TimedMotion:
    """Wraps the A1's motion source so the trot controller's ticks count as "locomotion", apart from
    physics; the rest of the A1 driver (motor PD, encoder reads, torque writes) goes to MOTOR_STAGE."""

    def __init__(self, inner, clock: StageClock) -> None:
        self.inner = inner
        self.clock = clock
        self.target_waits_for_a1 = getattr(inner, "target_waits_for_a1", False)
        self._controller_timer = lambda: clock("locomotion")

    def before_step(self, sim, t_s: float) -> None:
        driver = getattr(self.inner, "driver", None)
        if driver is None:  # the first tick makes the driver
            with self.clock("locomotion"):
                self.inner.before_step(sim, t_s)
            if getattr(self.inner, "driver", None) is not None:
                self.inner.driver.controller_timer = self._controller_timer
            return
        with self.clock(MOTOR_STAGE):
            self.inner.before_step(sim, t_s)

    def after_step(self, sim, t_s: float) -> None:
        self.inner.after_step(sim, t_s)
