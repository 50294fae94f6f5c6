"""The detector on a worker thread: the boxes depend on the image alone, so they are found
while the SLAM stage runs, and collected in the same tick."""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor

from msotq.mission.stage_clock import StageClock
from msotq.perception.detector import Detector


class DetectorWorker:
    """Runs `detector.detect` on one worker thread; its CPU is charged to the "detector" stage
    and kept out of the stages that run on the loop's thread meanwhile."""

    def __init__(self, detector: Detector, clock: StageClock) -> None:
        self.detector, self.clock = detector, clock
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="msotq-detector", initializer=self._note_clock)
        self._pool.submit(int).result()  # started, and its CPU clock known
        self._job: Future | None = None

    def submit(self, image) -> None:
        self.clock.track_worker(self._worker_cpu_clock)
        self._job = self._pool.submit(self._detect, image)

    def pending(self) -> bool:
        return self._job is not None

    def collect(self) -> list:
        with self.clock("detector"):  # on the loop's thread: the wait for the worker, if any
            dets, cpu_s = self._job.result()
        self._job = None
        self.clock.track_worker(None)
        self.clock.charge_cpu("detector", cpu_s)
        return dets

    def close(self) -> None:
        self._pool.shutdown(wait=True)

    def _note_clock(self) -> None:
        self._clock_id = time.pthread_getcpuclockid(threading.get_ident())

    def _worker_cpu_clock(self) -> float:
        return time.clock_gettime(self._clock_id)

    def _detect(self, image) -> tuple[list, float]:
        c0 = time.thread_time()
        dets = self.detector.detect(image)
        return dets, time.thread_time() - c0
