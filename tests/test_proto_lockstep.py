"""The lockstep protocol rules of proto/lockstep.py, both sides, without sockets: a simulated lossy,
duplicating datagram channel between the simulator's rules and the flight software's rules must
step every period exactly once, in order, with the answer of that period (docs/sitl-contracts.md)."""

from __future__ import annotations

import random

import pytest

from proto.lockstep import (
    AnswerVerdict,
    ControlPeriodError,
    FswLockstep,
    FswVerdict,
    ResendTimer,
    control_period_us,
    lockstep_answer_verdict,
    realtime_answer_verdict,
    tick_answer_time_us,
    tick_time_ms,
)

PERIOD_US = 10_000


def test_control_period_must_be_whole_microseconds() -> None:
    assert control_period_us(100.0, "--rate") == 10_000
    with pytest.raises(ControlPeriodError, match="--rate: 300 Hz"):
        control_period_us(300.0, "--rate")


def test_tick_rounding_to_milliseconds() -> None:
    assert tick_time_ms(12_345_678) == 12_345
    assert tick_answer_time_us(12_345_678) == 12_345_000
    assert lockstep_answer_verdict(12_345_000, 12_345_678, True, False) is AnswerVerdict.ANSWER
    assert lockstep_answer_verdict(12_345_000, 12_345_678, False, False) is AnswerVerdict.DUPLICATE


def test_fsw_sample_rules() -> None:
    link = FswLockstep(PERIOD_US)
    assert link.on_sample(0, 0) is FswVerdict.STEP
    link.stepped(0, 0)
    link.answered(0)
    assert link.on_sample(0, 0) is FswVerdict.RESEND            # a re-send of what was answered
    assert link.on_sample(1, 10_000) is FswVerdict.STEP
    link.stepped(10_000, 1)
    assert link.on_sample(0, 0) is FswVerdict.DUPLICATE         # older
    assert link.on_sample(5, 10_000) is FswVerdict.DUPLICATE    # new seq, old time
    assert link.on_sample(2**32 - 1, 20_000) is FswVerdict.STEP  # the rules do not trust seq alone


def test_fsw_tick_rules() -> None:
    link = FswLockstep(PERIOD_US)
    assert link.on_tick(30) == (FswVerdict.STEP, 30_000)
    link.stepped(30_000, None)
    link.answered(30_000)
    assert link.on_tick(30) == (FswVerdict.RESEND, 30_000)
    assert link.on_tick(40) == (FswVerdict.STEP, 40_000)


def test_simulator_answer_rules() -> None:
    assert lockstep_answer_verdict(10_000, None, False, False) is AnswerVerdict.DUPLICATE
    assert lockstep_answer_verdict(10_000, 10_000, False, True) is AnswerVerdict.DUPLICATE
    assert lockstep_answer_verdict(10_000, 10_000, False, False) is AnswerVerdict.ANSWER
    assert lockstep_answer_verdict(0, 10_000, False, False) is AnswerVerdict.DUPLICATE
    assert lockstep_answer_verdict(20_000, 10_000, False, False) is AnswerVerdict.UNEXPECTED
    assert realtime_answer_verdict(30_000, 20_000, 0) is AnswerVerdict.UNEXPECTED
    assert realtime_answer_verdict(10_000, 20_000, 15_000) is AnswerVerdict.DUPLICATE
    assert realtime_answer_verdict(20_000, 20_000, 15_000) is AnswerVerdict.ANSWER


def test_resend_timer_and_end_of_run() -> None:
    timer = ResendTimer.start(0.0, 0.1, final=True, end_timeout_s=2.0)
    assert not timer.resend_due(0.05)
    assert timer.resend_due(0.1) and not timer.resend_due(0.15) and timer.resend_due(0.21)
    assert not timer.gave_up(1.9) and timer.gave_up(2.0)
    assert ResendTimer.start(0.0, 0.1, final=False, end_timeout_s=2.0).gave_up(1e9) is False


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_lossy_duplicating_channel_steps_every_period_once_in_order(seed: int) -> None:
    """Both sides' rules over a channel that drops 30 % and duplicates 20 % of datagrams, with clock
    ticks for a stretch of withheld samples: each period is stepped once, in order, and the plant
    applies exactly the answer of its own period."""
    rng = random.Random(seed)
    n_periods, withheld = 300, range(100, 110)
    fsw = FswLockstep(PERIOD_US)
    stepped: list[int] = []
    applied: list[int] = []
    resent = 0
    seq = 0

    def channel(datagrams: list) -> list:
        out = []
        for d in datagrams:
            if rng.random() < 0.3:
                continue
            out.append(d)
            if rng.random() < 0.2:
                out.append(d)
        return out

    for k in range(n_periods):
        t_us = k * PERIOD_US
        is_tick = k in withheld
        sample = ("tick", tick_time_ms(t_us)) if is_tick else ("sample", seq, t_us)
        if not is_tick:
            seq += 1
        answered = False
        for _attempt in range(200):   # the simulator re-sends until answered
            answers = []
            for datagram in channel([sample]):
                if datagram[0] == "tick":
                    verdict, step_us = fsw.on_tick(datagram[1])
                    step_seq = None
                else:
                    verdict, step_us, step_seq = fsw.on_sample(datagram[1], datagram[2]), datagram[2], datagram[1]
                if verdict is FswVerdict.STEP:
                    stepped.append(step_us)
                    fsw.stepped(step_us, step_seq)
                    fsw.answered(step_us)
                    answers.append(step_us)
                elif verdict is FswVerdict.RESEND:
                    resent += 1
                    answers.append(fsw.last_answer_time_us)
            for answer_us in channel(answers):
                verdict = lockstep_answer_verdict(answer_us, t_us, is_tick, answered)
                if verdict is AnswerVerdict.ANSWER:
                    answered = True
                    applied.append(t_us)
                else:
                    assert verdict is AnswerVerdict.DUPLICATE
            if answered:
                break
        assert answered, f"period {k} never answered"
    expected = [k * PERIOD_US for k in range(n_periods)]
    assert stepped == expected
    assert applied == expected
    assert resent > 0
