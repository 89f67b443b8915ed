"""transport = "replay": the whole daemon runs on a run's recorded raw traffic, the HAL decoding it as it did live."""
from __future__ import annotations

from pathlib import Path

from controller.replay_run import ReplayClock, WireResult, capture_backend, config_of
from hal.backend import Backend, BackendError, Command, Feedback
from hal.clock import VirtualClock
from rig.config import RigConfig
from runlog.raw_traffic import sibling_raw_traffic
from runlog.reader import read_log


class ReplayBackend(Backend):
    """The recorded run's own serial or CAN backend with its ports replaced by the recording.

    Every frame the host writes is compared byte for byte with the recorded one (the counts appear in
    link_stats()["replay"]); replies are released as they arrived live. The HAL waits on a virtual clock,
    so the replay does not depend on this machine's load. Run it with the recorded run's config (only
    boards.transport and boards.replay_log changed) and the same software: any difference in what the
    controller computes shows as frame mismatches.
    """

    def __init__(self, cfg: RigConfig, **options):
        if not cfg.boards.replay_log:
            raise BackendError("boards.transport = 'replay' needs boards.replay_log (a run log recorded with raw traffic)")
        log = read_log(Path(cfg.boards.replay_log))
        raw = sibling_raw_traffic(log)
        if raw is None:
            raise BackendError(f"boards.replay_log = {cfg.boards.replay_log!r}: no raw traffic beside it "
                               "(record the run with [logging] raw_traffic = true)")
        self.result = WireResult()
        self.inner = capture_backend(log, config_of(log), Path(raw), self.result, VirtualClock())
        self.recorded_ticks = log.column("tick")
        self.raw_path = raw

    def tick_clock(self) -> ReplayClock:
        """The loop follows the recorded tick numbers (ticks the live run skipped are skipped again), without waiting."""
        return ReplayClock(self.recorded_ticks.astype("int64"))

    def open(self) -> list[dict]:
        return self.inner.open()

    def exchange(self, cmd: Command) -> Feedback:
        return self.inner.exchange(cmd)

    def stop_now(self) -> None:
        self.inner.stop_now()

    def clear_faults(self) -> None:
        self.inner.clear_faults()

    def close(self) -> None:
        self.inner.close()

    def link_stats(self) -> dict:
        r = self.result
        return {**self.inner.link_stats(), "replay": {"raw_traffic": str(self.raw_path), "frames_recorded": r.frames_recorded,
                                                      "frames_written": r.frames_written, "frame_mismatches": r.frame_mismatches,
                                                      "first_mismatches": r.first[:5]}}
