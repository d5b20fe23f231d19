"""The real-time setup (``proto.realtime``), the sleep-then-spin ticker, garbage-collection control,
deferred telemetry, and, through the real processes, what the setup reports (issue 11, item 3).

No test asserts a timing figure (the machine is shared and noisy): the targets are the benchmark's
(``sitl.bench.realtime``). The unit tests never let the setup change the test process itself:
``os.sched_setscheduler``, ``mlockall`` and ``os.sched_setaffinity`` are replaced by fakes, and the
garbage collector is restored after each test.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import os
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

from fsw.scheduler import WallClockTicker
from fsw.telemetry import DEFERRED_MAX, FswTelemetry
from proto import realtime
from proto.generated import vfa_pb2
from proto.realtime import (
    GcControl,
    RealtimeRequest,
    RealtimeSetup,
    add_realtime_arguments,
    lock_memory,
    realtime_request,
    setup_realtime,
    sleep_until,
)


@pytest.fixture(autouse=True)
def _restore_gc():
    yield
    gc.unfreeze()
    gc.enable()


class _FakeLibc:
    def __init__(self, result: int, errno: int = 0) -> None:
        self.result, self.errno, self.calls = result, errno, []

    def mlockall(self, flags: int) -> int:
        self.calls.append(flags)
        ctypes.set_errno(self.errno)
        return self.result


@pytest.fixture
def no_privilege(monkeypatch):
    """A process without CAP_SYS_NICE, CAP_IPC_LOCK or an RLIMIT_RTPRIO: every request is refused."""
    calls: list[tuple[int, int, int]] = []

    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        calls.append((pid, policy, param.sched_priority))
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_getscheduler", lambda pid: os.SCHED_OTHER)
    monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(0))
    monkeypatch.setattr(realtime.resource, "getrlimit", lambda which: (0, 0))
    monkeypatch.setattr(realtime, "_libc", lambda: _FakeLibc(-1, errno=1))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    return calls


def test_a_refused_sched_fifo_falls_back_and_says_so(no_privilege) -> None:
    setup = setup_realtime(RealtimeRequest(priority=60, gc_control=False))
    assert no_privilege == [(0, os.SCHED_FIFO, 60)]
    assert setup.requested and setup.scheduler_policy == "SCHED_OTHER" and setup.scheduler_priority == 0
    fifo = [reason for reason in setup.fallback_reasons if "SCHED_FIFO" in reason]
    assert len(fifo) == 1 and "priority 60" in fifo[0] and "PermissionError" in fifo[0]
    assert "CAP_SYS_NICE" in fifo[0] and "default scheduler" in fifo[0]


def test_refused_memory_locking_falls_back_and_says_so(no_privilege) -> None:
    setup = setup_realtime(RealtimeRequest(gc_control=False))
    assert not setup.memory_locked
    mlock = [reason for reason in setup.fallback_reasons if "mlockall" in reason]
    assert len(mlock) == 1 and "errno 1" in mlock[0] and "CAP_IPC_LOCK" in mlock[0]
    # every request refused has its own reason: none is silent
    assert len(setup.fallback_reasons) == 2
    assert "fell back" in setup.describe()


def test_a_priority_above_rlimit_rtprio_takes_the_highest_allowed(monkeypatch) -> None:
    obtained: dict[str, int] = {}

    def set_if_allowed(pid: int, policy: int, param: os.sched_param) -> None:
        if param.sched_priority > 20:
            raise PermissionError(1, "Operation not permitted")
        obtained["priority"] = param.sched_priority

    monkeypatch.setattr(os, "sched_setscheduler", set_if_allowed)
    monkeypatch.setattr(os, "sched_getscheduler", lambda pid: os.SCHED_FIFO)
    monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(obtained.get("priority", 0)))
    monkeypatch.setattr(realtime.resource, "getrlimit", lambda which: (20, 20))
    monkeypatch.setattr(realtime, "_libc", lambda: _FakeLibc(0))
    setup = setup_realtime(RealtimeRequest(priority=80, gc_control=False))
    assert setup.scheduler_policy == "SCHED_FIFO" and setup.scheduler_priority == 20 and setup.memory_locked
    assert len(setup.fallback_reasons) == 1
    assert "priority 80 refused" in setup.fallback_reasons[0] and "priority 20" in setup.fallback_reasons[0]


def test_everything_granted_reports_no_fallback(monkeypatch) -> None:
    libc = _FakeLibc(0)
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, policy, param: None)
    monkeypatch.setattr(os, "sched_getscheduler", lambda pid: os.SCHED_FIFO)
    monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(50))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(realtime, "_libc", lambda: libc)
    gc_control = GcControl()
    setup = setup_realtime(RealtimeRequest(), gc_control)
    assert setup.fallback_reasons == []
    assert (setup.scheduler_policy, setup.scheduler_priority, setup.memory_locked) == ("SCHED_FIFO", 50, True)
    assert libc.calls == [realtime.MCL_CURRENT | realtime.MCL_FUTURE | realtime.MCL_ONFAULT]
    assert setup.cpu_affinity == [0, 1] and not setup.cpu_pinned   # 2 CPUs: none to spare, nothing pinned
    assert setup.gc_mode == "frozen" and gc_control.active and not gc.isenabled()


def test_mlockall_without_onfault_is_retried_without_it() -> None:
    calls: list[int] = []

    def mlockall(flags: int) -> int:
        calls.append(flags)
        return -1 if flags & realtime.MCL_ONFAULT else 0

    assert lock_memory(mlockall) is None
    assert calls == [7, 3]


def test_no_rt_asks_for_nothing_and_reports_it(monkeypatch) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", lambda *args: pytest.fail("--no-rt must not change the policy"))
    setup = setup_realtime(RealtimeRequest(enabled=False))
    assert not setup.requested and not setup.memory_locked and setup.gc_mode == "default"
    assert len(setup.fallback_reasons) == 1 and "--no-rt" in setup.fallback_reasons[0]
    assert gc.isenabled()


def test_cpu_pinning_only_with_cores_to_spare(monkeypatch) -> None:
    pinned: list[set[int]] = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: pinned.append(set(cpus)))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)))
    setup = RealtimeSetup(requested=True)
    realtime._set_affinity(2, setup)
    assert pinned == [{6}] and setup.cpu_affinity == [6] and setup.cpu_pinned and not setup.fallback_reasons

    def refuse(pid: int, cpus: set[int]) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    refused = RealtimeSetup(requested=True)
    realtime._set_affinity(1, refused)
    assert not refused.cpu_pinned and refused.cpu_affinity == list(range(8))
    assert len(refused.fallback_reasons) == 1 and "CPU 7" in refused.fallback_reasons[0]


def test_the_setup_fills_the_timing_and_status_messages() -> None:
    setup = RealtimeSetup(requested=True, scheduler_policy="SCHED_OTHER", cpu_affinity=[0, 1], gc_mode="frozen",
                          spin_us=300.0, fallback_reasons=["SCHED_FIFO priority 50 refused"])
    timing, status = vfa_pb2.Timing(), vfa_pb2.Status()
    setup.fill(timing.realtime)
    setup.fill(status.realtime)
    for message in (timing, status):
        decoded = type(message).FromString(message.SerializeToString()).realtime
        assert decoded.scheduler_policy == "SCHED_OTHER" and list(decoded.cpu_affinity) == [0, 1]
        assert list(decoded.fallback_reasons) == ["SCHED_FIFO priority 50 refused"] and decoded.spin_us == 300.0
    assert setup.to_dict()["fallback_reasons"] == ["SCHED_FIFO priority 50 refused"]


def test_bad_requests_and_flags_name_the_field_and_value() -> None:
    with pytest.raises(ValueError, match=r"--rt-priority: expected 1\.\.99, got 0"):
        RealtimeRequest(priority=0)
    with pytest.raises(ValueError, match="--spin-us"):
        RealtimeRequest(spin_us=-1.0)
    parser = argparse.ArgumentParser(exit_on_error=False)
    add_realtime_arguments(parser, "test")
    args = parser.parse_args(["--rt-priority", "70", "--spin-us", "150"])
    request = realtime_request(args, pin_cpu_from_end=2)
    assert (request.enabled, request.priority, request.spin_us, request.pin_cpu_from_end) == (True, 70, 150.0, 2)
    assert not realtime_request(parser.parse_args(["--no-rt"])).enabled
    with pytest.raises(argparse.ArgumentError, match="--rt-priority: expected 1..99, got '100'"):
        parser.parse_args(["--rt-priority", "100"])


def test_sleep_then_spin_wakes_at_or_after_the_deadline() -> None:
    for spin_s in (0.0, 0.0005, 0.002):
        deadline = time.monotonic() + 0.003
        lateness = sleep_until(deadline, spin_s)
        assert lateness >= 0 and time.monotonic() >= deadline
    past = time.monotonic() - 0.01
    assert sleep_until(past, 0.001) >= 0.01   # a deadline already past: no sleep, no spin, just how late


def test_the_ticker_spins_to_each_deadline_and_counts_missed_ones() -> None:
    ticker = WallClockTicker(time.monotonic() + 0.002, 0.005, spin_s=0.001)
    for _ in range(3):
        deadline = ticker.deadline_s
        assert ticker.wait() >= 0 and time.monotonic() >= deadline
        assert ticker.next_deadline_s == pytest.approx(deadline + 0.005)
        assert ticker.advance() == 0
    assert ticker.missed == 0
    ticker.wait()
    time.sleep(0.012)          # the tick's work runs past the next two deadlines
    skipped = ticker.advance()
    assert skipped >= 1 and ticker.skipped == skipped and ticker.missed == skipped + 1
    with pytest.raises(ValueError, match="spin"):
        WallClockTicker(0.0, 0.01, spin_s=0.02)


def test_gc_is_frozen_after_start_up_and_collected_only_in_the_slack() -> None:
    control = GcControl()
    control.start()
    assert control.active and not gc.isenabled() and gc.get_freeze_count() > 0
    junk = [[index] for index in range(gc.get_threshold()[0] + 10)]   # gen 0 over its threshold
    assert control.due_generation() is not None
    assert control.collect_in_slack(realtime.GC_MIN_SLACK_S / 2) is None      # not enough slack: wait
    assert control.collect_in_slack(1.0) is not None                          # slack: collect
    assert sum(control.collections) == 1 and control.forced == 0
    del junk
    many = [[index] for index in range(2 * realtime.GC_FORCE_FACTOR * gc.get_threshold()[0])]
    assert control.collect_in_slack(0.0) is not None and control.forced == 1   # far over: collected anyway
    del many
    control.stop()
    assert gc.isenabled() and control.collect_in_slack(1.0) is None
    assert control.summary()["collections"] == control.collections


class _FakePublisher:
    def __init__(self) -> None:
        self.published: list[Any] = []
        self.failed = 0

    def publish(self, message: Any) -> None:
        self.published.append(message)

    def close(self) -> None:
        pass


def test_deferred_telemetry_keeps_the_order_and_waits_for_the_slack() -> None:
    telemetry = FswTelemetry(None)
    telemetry.publishers = {name: _FakePublisher() for name in ("control", "adaptation", "timing", "event", "link",
                                                                "status")}
    telemetry.health(vfa_pb2.Timing(sim_time_us=1), vfa_pb2.LinkStats(sim_time_us=1), vfa_pb2.Status(sim_time_us=1))
    assert len(telemetry.publishers["timing"].published) == 1          # not deferred: published at once
    telemetry.defer()
    for step in (2, 3):
        telemetry.health(vfa_pb2.Timing(sim_time_us=step), vfa_pb2.LinkStats(sim_time_us=step),
                         vfa_pb2.Status(sim_time_us=step))
    assert len(telemetry.publishers["timing"].published) == 1
    assert telemetry.flush(until_s=time.monotonic() - 1.0) == 6       # no slack left: nothing published
    assert telemetry.flush() == 0
    assert [m.sim_time_us for m in telemetry.publishers["status"].published] == [1, 2, 3]
    for step in range(DEFERRED_MAX + 5):
        telemetry.link_and_status(vfa_pb2.LinkStats(sim_time_us=step), vfa_pb2.Status(sim_time_us=step))
    assert telemetry.deferred_dropped == 2 * (DEFERRED_MAX + 5) - DEFERRED_MAX and telemetry.failed > 0
    telemetry.close()   # flushes what is left
    assert telemetry.publishers["status"].published[-1].sim_time_us == DEFERRED_MAX + 4


# -- through the real processes --------------------------------------------------------------------

REALTIME_SCENARIO = textwrap.dedent("""
    [scenario]
    name = "realtime-setup"
    duration_s = 3.0
    controller = "rd2"
    [trim]
    eta_deg = 10.0
    [actuator]
    time_constant_s = 4.0
    [simulation]
    control_rate_hz = 100.0
    internal_step_s = 0.01
""")


@pytest.mark.sitl
@pytest.mark.parametrize("fsw_flags", [[], ["--no-rt"]], ids=["rt", "no-rt"])
def test_the_processes_report_the_scheduler_obtained_and_every_fallback(tmp_path: Path, small_gain_table_path: Path,
                                                                        fsw_flags: list[str]) -> None:
    from ground.command_client import query_status
    from proto.topics import FSW_EVENT_KEY, TIMING_KEY
    from sitl.bench.processes import ProcessPair

    scenario = tmp_path / "realtime.toml"
    scenario.write_text(REALTIME_SCENARIO)
    pair = ProcessPair(scenario, small_gain_table_path, tmp_path / "run", lockstep=False, fsw_args=fsw_flags)
    timings: list[vfa_pb2.Timing] = []
    events: list[vfa_pb2.Event] = []
    with pair, pair.observer() as session:
        subscribers = [
            session.declare_subscriber(TIMING_KEY, lambda s: timings.append(vfa_pb2.Timing.FromString(
                s.payload.to_bytes()))),
            session.declare_subscriber(FSW_EVENT_KEY, lambda s: events.append(vfa_pb2.Event.FromString(
                s.payload.to_bytes())))]
        pair.start_fsw()
        query_status(session, timeout_s=20.0)   # readiness: the flight software answers status
        pair.start_sim()
        codes = pair.wait(90.0)
        time.sleep(0.3)   # the last telemetry in flight
        for subscriber in subscribers:
            subscriber.undeclare()
    assert codes == (0, 0), f"exit codes {codes}\n{pair.stderr('sim')}\n{pair.stderr('fsw')}"
    sim, fsw = pair.summaries()
    for summary in (sim, fsw):
        setup = summary["realtime"]
        assert setup is not None and setup["scheduler_policy"] in ("SCHED_FIFO", "SCHED_OTHER")
        assert summary["peak_rss_mb"] > 0
        # obtained, or said why not: a SCHED_OTHER run always carries a reason naming SCHED_FIFO or --no-rt
        if setup["scheduler_policy"] != "SCHED_FIFO":
            assert any("SCHED_FIFO" in reason or "--no-rt" in reason for reason in setup["fallback_reasons"])
    assert fsw["missed_deadlines"] >= 0 and fsw["cpu_percent"] is not None
    reasons = fsw["realtime"]["fallback_reasons"]
    if fsw_flags == ["--no-rt"]:
        assert not fsw["realtime"]["requested"] and fsw["realtime"]["gc_mode"] == "default"
        assert any("--no-rt" in reason for reason in reasons)
    for reason in reasons:   # every fallback is on stderr and a realtime.fallback event too
        assert f"real time: fell back: {reason}" in pair.stderr("fsw")
    assert [e.text for e in events if e.code == "realtime.fallback"] == reasons
    assert [e for e in events if e.code == "realtime.setup"]
    with_setup = [timing for timing in timings if timing.realtime.scheduler_policy]
    assert with_setup, "no vfa/fsw/timing with the real-time setup was received"
    assert with_setup[-1].realtime.scheduler_policy == fsw["realtime"]["scheduler_policy"]
    assert list(with_setup[-1].realtime.fallback_reasons) == reasons


def test_refused_helper_threads_are_reported(monkeypatch) -> None:
    own = realtime.threading.get_native_id()
    monkeypatch.setattr(realtime.os, "listdir", lambda path: [str(own), "999999991", "999999992"])
    asked: list[tuple[int, int]] = []

    def refuse_others(tid: int, policy: int, param: os.sched_param) -> None:
        asked.append((tid, param.sched_priority))
        if tid == 999999992:
            raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse_others)
    setup = RealtimeSetup(requested=True, scheduler_policy="SCHED_FIFO")
    realtime._raise_helper_threads(setup)
    assert asked == [(999999991, realtime.HELPER_THREAD_PRIORITY), (999999992, realtime.HELPER_THREAD_PRIORITY)]
    assert setup.helper_threads_raised == 1
    assert len(setup.fallback_reasons) == 1 and "999999992" in setup.fallback_reasons[0]
    assert "PermissionError" in setup.fallback_reasons[0]
